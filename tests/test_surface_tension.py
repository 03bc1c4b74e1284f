"""Surface tension and adhesion (Akinci, Akinci & Teschner 2013; embrun.sph.surface_tension):
the cohesion and adhesion kernels against NumPy references, the accelerations' contracts on a
cube at rest (no net force, corners pulled in), and the physics: a liquid cube in zero gravity
pulls itself into a sphere and keeps its volume, while without surface tension it stays a cube;
a drop thrown off a floor stays on it with adhesion and leaves without."""

import math

import numpy as np
import pytest
import warp as wp

from embrun.geometry.sampling import sample_fluids
from embrun.io.sequence import Frame
from embrun.post.surface import SurfaceParams, reconstruct_frame
from embrun.scene import scene_from_dict
from embrun.solver import make_solver
from embrun.sph.kernels import adhesion_kernel, adhesion_numpy, cohesion_kernel, cohesion_numpy
from embrun.sph.steps import Span
from embrun.sph.surface_tension import add_surface_tension

RADIUS = 0.01
SIDE = 10  # particles per side of the cube
#: gamma of the relaxation test: strong enough to round the cube within a second
GAMMA = 0.5
#: kinematic viscosity (m^2/s) that damps the drop's oscillation; its explicit limit
#: 0.125 (H / 2)^2 / nu = 0.01 s stays above max_dt (at the limit itself the particles jitter)
VISCOSITY = 0.005
#: simulated time of the relaxation runs (200 steps at max_dt)
SECONDS = 1.0


def _reference_cohesion(r: np.ndarray, h: float) -> np.ndarray:
    """Akinci 2013's C(r), written out piece by piece (float64)."""
    out = np.zeros_like(r)
    outer = (2.0 * r > h) & (r <= h)
    inner = (r > 0) & (2.0 * r <= h)
    out[outer] = (h - r[outer]) ** 3 * r[outer] ** 3
    out[inner] = 2.0 * (h - r[inner]) ** 3 * r[inner] ** 3 - h**6 / 64.0
    out[r == 0] = -(h**6) / 64.0
    return 32.0 / (math.pi * h**9) * out


@wp.kernel
def _eval_kernels(r: wp.array(dtype=float), H: float, cohesion: wp.array(dtype=float),
                  adhesion: wp.array(dtype=float)):
    i = wp.tid()
    cohesion[i] = cohesion_kernel(r[i], H)
    adhesion[i] = adhesion_kernel(r[i], H)


def _warp_kernels(r: np.ndarray, H: float) -> tuple[np.ndarray, np.ndarray]:
    """(C(r), A(r)) of the Warp functions."""
    out = [wp.zeros(len(r), dtype=float, device="cpu") for _ in range(2)]
    wp.launch(_eval_kernels, len(r), [wp.array(r.astype(np.float32), dtype=float, device="cpu"), H, *out],
              device="cpu")
    return out[0].numpy(), out[1].numpy()


def test_cohesion_kernel_matches_the_reference():
    """C(r) of the Warp kernel and its NumPy twin against the paper's piecewise form (to float32
    rounding of the largest value), zero at and beyond the support H, continuous at H / 2,
    -1 / (2 pi H^3) at r = 0 (the paper's -H^6 / 64 piece: a repulsive core, not zero), and its
    sign change where 2 (1 - q)^3 q^3 = 1 / 64 (q = r / H, about 0.273): attractive outside."""
    H = 4.0 * RADIUS
    r = np.linspace(0.0, 1.25 * H, 1001)
    ref = _reference_cohesion(r, H)
    scale = np.abs(ref).max()
    np.testing.assert_allclose(_warp_kernels(r, H)[0], ref, rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(cohesion_numpy(r, H), ref, rtol=1e-12, atol=1e-12 * scale)
    assert np.all(cohesion_numpy(r[r >= H], H) == 0.0)
    assert cohesion_numpy(0.0, H) == pytest.approx(-1.0 / (2.0 * math.pi * H**3), rel=1e-12)
    half = cohesion_numpy(np.array([0.5 * H * (1 - 1e-9), 0.5 * H * (1 + 1e-9)]), H)
    assert half[0] == pytest.approx(half[1], rel=1e-6)
    q0 = (1.0 - math.sqrt(1.0 - 4.0 * 2.0 ** (-7.0 / 3.0))) / 2.0  # (1 - q) q = 2^(-7/3)
    assert cohesion_numpy(0.99 * q0 * H, H) < 0.0 < cohesion_numpy(1.01 * q0 * H, H)


def test_adhesion_kernel_matches_the_reference():
    """A(r) of the Warp kernel and its NumPy twin against the paper's form
    0.007 / H^3.25 (-4 r^2 / H + 6 r - 2 H)^(1/4) on (H/2, H), zero elsewhere (to float32
    rounding), largest at 3 H / 4 with 0.007 / H^3.25 (H / 4)^(1/4)."""
    H = 4.0 * RADIUS
    r = np.linspace(0.0, 1.25 * H, 1001)
    inside = (r > 0.5 * H) & (r < H)
    ref = np.zeros_like(r)
    ref[inside] = 0.007 / H**3.25 * (-4.0 * r[inside] ** 2 / H + 6.0 * r[inside] - 2.0 * H) ** 0.25
    peak = 0.007 / H**3.25 * (0.25 * H) ** 0.25
    np.testing.assert_allclose(_warp_kernels(r, H)[1], ref, rtol=0, atol=1e-5 * peak)
    np.testing.assert_allclose(adhesion_numpy(r, H), ref, rtol=1e-12, atol=1e-12 * peak)
    assert np.all(adhesion_numpy(r[~inside], H) == 0.0)
    assert adhesion_numpy(0.75 * H, H) == pytest.approx(peak, rel=1e-12) == ref.max()


def _cube(gamma: float, kind: str = "dfsph", **solver):
    """A SIDE^3 particle cube at rest in the middle of an open 1 m domain (no walls), no gravity."""
    half = SIDE * RADIUS
    scene = scene_from_dict(
        {
            "domain": {"min": [0, 0, 0], "max": [1, 1, 1], "walls": False},
            "gravity": [0, 0, 0],
            "fluids": [{"shape": "box", "min": [0.5 - half] * 3, "max": [0.5 + half] * 3}],
            "material": {"viscosity": VISCOSITY, "surface_tension": gamma},
            "solver": {"type": kind, "particle_radius": RADIUS, **solver},
        },
        check_geometry=False,
    )
    return make_solver(scene, "cpu")


def test_accelerations_pull_the_corners_in_and_sum_to_zero():
    """One evaluation on the cube at rest: the mass-weighted sum of the surface tension
    accelerations (the net force) is zero to float32 rounding (the pair terms are antisymmetric),
    every corner particle is pulled towards the centre, and the bulk feels far less than the
    corners (the normals vanish there and the cohesion balances)."""
    s = _cube(GAMMA)
    s.find_neighbours()
    s.add_boundary()
    s.fields.accel.zero_()
    add_surface_tension(s.particles, s.span, s.nbrs, s.params, s.fields, GAMMA, s.normals, "cpu")
    a = s.accel.numpy()[: s.n].astype(np.float64)
    x = s.x.numpy()[: s.n].astype(np.float64)
    m = s.mass.numpy()[: s.n].astype(np.float64)
    d = x - x.mean(axis=0)
    scale = np.abs(a).max()
    assert np.abs((m[:, None] * a).sum(axis=0)).max() < 1e-4 * scale * m.sum()
    corner = np.all(np.abs(d) > (SIDE - 1.5) * RADIUS, axis=1)
    assert corner.sum() == 8
    assert np.all(np.einsum("ij,ij->i", a[corner], d[corner]) < 0.0)
    bulk = np.all(np.abs(d) < (SIDE - 2 * 4) * RADIUS + 1e-9, axis=1)  # farther than H from every face
    assert bulk.sum() > 0
    assert np.linalg.norm(a[bulk], axis=1).max() < 0.01 * np.linalg.norm(a[corner], axis=1).min()


def test_on_a_span_only_the_span_changes():
    """Over a span (the middle third, as a hybrid solver's band would run it) the step changes
    the span's accelerations only, and to the same values, bitwise, as over all particles (the
    normals are of all particles either way)."""
    s = _cube(GAMMA)
    s.find_neighbours()
    s.add_boundary()
    span = Span(s.n // 3, s.n // 3)
    results = []
    for sp in (s.span, span):
        s.fields.accel.fill_(wp.vec3(1.0, 2.0, 3.0))
        add_surface_tension(s.particles, sp, s.nbrs, s.params, s.fields, GAMMA, s.normals, "cpu")
        results.append(s.accel.numpy()[: s.n].copy())
    full, part = results
    inside = np.zeros(s.n, dtype=bool)
    inside[span.start:span.stop] = True
    np.testing.assert_array_equal(part[inside], full[inside])
    assert np.all(part[~inside] == np.float32([1.0, 2.0, 3.0]))


def test_wcsph_applies_it():
    """WCSPH composes the same step: one step of the cube with and without surface tension
    (explicit stiffness: zero gravity gives no speed of sound) moves the corners differently,
    inwards with it."""
    on, off = _cube(GAMMA, "wcsph", stiffness=1e4), _cube(0.0, "wcsph", stiffness=1e4)
    for s in (on, off):
        s.step(1e-3)
    von, voff = (s.state()["velocity"].astype(np.float64) for s in (on, off))
    x = on.state()["position"].astype(np.float64)
    d = x - x.mean(axis=0)
    corner = np.all(np.abs(d) > (SIDE - 1.5) * RADIUS, axis=1)
    assert np.all(np.einsum("ij,ij->i", von[corner] - voff[corner], d[corner]) < 0.0)


def sphericity(positions: np.ndarray, radius: float) -> float:
    """pi^(1/3) (6 V)^(2/3) / A of the particles' splashsurf surface (embrun's own surface
    post-process, default parameters): 1 for a sphere, 0.806 for a sharp cube."""
    mesh = reconstruct_frame(Frame(0, 0.0, {"position": positions.astype(np.float32)}), radius, SurfaceParams())
    v = mesh.vertices.astype(np.float64)
    a, b, c = (v[mesh.triangles[:, k]] for k in range(3))
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1).sum() / 2.0
    return math.pi ** (1.0 / 3.0) * (6.0 * volume) ** (2.0 / 3.0) / area


def _relax(gamma: float, seconds: float):
    """Run the cube for ``seconds`` at the solver's own time step; the largest mean compression
    of the steps' constant-density solves beside it."""
    s = _cube(gamma)
    worst = 0.0
    while s.time < seconds - 1e-9:
        s.step(min(s.max_stable_dt(), seconds - s.time))
        worst = max(worst, s.step_stats["density_error"])
    return s, worst


@pytest.fixture(scope="module")
def relaxed():
    return _relax(GAMMA, SECONDS)


def test_cube_relaxes_to_a_sphere(relaxed):
    """DFSPH, gamma 0.5, 1 s (200 steps at max_dt): the cube (sphericity 0.86 as meshed:
    splashsurf rounds its edges by about a particle) becomes a sphere, sphericity > 0.95 from
    the surface mesh's volume and area. The mesh is the measure because the moments cannot tell:
    a cube's principal radii of gyration are equal too."""
    s, _ = relaxed
    x = s.state()["position"]
    assert sphericity(sample_fluids(s.scene, s.spacing)[0], RADIUS) < 0.9
    assert sphericity(x, RADIUS) > 0.95


def test_sphere_keeps_its_volume(relaxed):
    """The drop keeps its volume: every step's mean compression is within the DFSPH tolerance,
    the particles inside (farther than one support from the surface) are within 0.5 % of rest
    density (none compressed by the pull of the surface), all particles remain, and none lies
    farther from the centre than the radius of the sphere of their rest volume plus two
    diameters (none escapes)."""
    s, worst = relaxed
    assert s.n == SIDE**3
    assert worst <= s.scene.solver.max_density_error
    x = s.x.numpy()[: s.n].astype(np.float64)
    rho = s.rho.numpy()[: s.n].astype(np.float64)
    dist = np.linalg.norm(x - x.mean(axis=0), axis=1)
    R = (3.0 * s.n * s.spacing**3 / (4.0 * math.pi)) ** (1.0 / 3.0)
    inside = dist < R - s.H
    assert inside.sum() > 0.1 * s.n
    assert abs(rho[inside].mean() / s.rho0 - 1.0) < 0.005
    assert dist.max() < R + 2.0 * s.spacing


def test_without_surface_tension_the_cube_stays_a_cube():
    """The same run with surface_tension 0: the cube stays a cube (sphericity < 0.9), so the
    sphere above is the surface tension's doing."""
    s, _ = _relax(0.0, SECONDS)
    assert sphericity(s.state()["position"], RADIUS) < 0.9


def _thrown_off_the_floor(beta: float):
    """An 8^3 drop (surface tension on) resting on the floor of a closed box, no gravity, thrown
    upwards at 0.1 m/s; after 0.5 s: the set-up's particles' heights and the support."""
    scene = scene_from_dict(
        {
            "domain": {"min": [0, 0, 0], "max": [0.4, 0.4, 0.4]},
            "gravity": [0, 0, 0],
            "fluids": [{"shape": "box", "min": [0.12, 0.0, 0.12], "max": [0.28, 0.16, 0.28], "velocity": [0, 0.1, 0]}],
            "material": {"viscosity": VISCOSITY, "surface_tension": GAMMA, "adhesion": beta},
            "solver": {"type": "dfsph", "particle_radius": RADIUS},
        },
        check_geometry=False,
    )
    s = make_solver(scene, "cpu")
    y0 = s.x.numpy()[: s.n, 1].astype(np.float64)
    while s.time < 0.5 - 1e-9:
        s.step(min(s.max_stable_dt(), 0.5 - s.time))
    return y0, s.x.numpy()[: s.n, 1].astype(np.float64), s.H


def test_adhesion_holds_a_drop_on_the_floor():
    """Without adhesion the thrown drop leaves the floor (no particle within one support of it,
    its centre up by more than 2 particle diameters); with adhesion 5 it stays on it (a fifth of
    its particles within one support of the floor, its centre no higher than at the start) and no
    particle is pulled into the wall (none within a fifth of a radius of it, where a too strong
    adhesion, 20, drags particles onto the domain's clamp)."""
    y0, free, H = _thrown_off_the_floor(0.0)
    assert free.min() > H and free.mean() > y0.mean() + 4 * RADIUS
    _, held, _ = _thrown_off_the_floor(5.0)
    assert (held < H).sum() > 0.2 * len(held)
    assert held.mean() <= y0.mean()
    assert held.min() > 0.2 * RADIUS
