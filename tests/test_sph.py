"""SPH solvers: contracts (mass, domain, determinism, bitwise resume), the boundary's rest
state, hydrostatics, and the Martin & Moyce dam break (src/embrun/validation/data/dam_break_front.csv)."""

import numpy as np
import pytest

from embrun.scene import scene_from_dict
from embrun.solver import make_solver
from embrun.validation import martin_moyce


def _tank(kind: str, viscosity: float = 0.01, **solver):
    return scene_from_dict(
        {
            "domain": {"min": [0, 0, 0], "max": [0.1, 0.25, 0.1]},
            "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.1, 0.2, 0.1]}],
            "material": {"viscosity": viscosity},
            "solver": {"type": kind, "particle_radius": 0.005, **solver},
        },
        check_geometry=False,
    )


def _run(solver, steps: int):
    for _ in range(steps):
        solver.step(solver.max_stable_dt())


def _run_until(solver, t_end: float, t: float = 0.0, each=None) -> float:
    while t < t_end:
        dt = solver.max_stable_dt()
        solver.step(dt)
        t += dt
        if each is not None:
            each(t)
    return t


@pytest.mark.parametrize("kind", ["dfsph", "wcsph"])
def test_mass_conserved_and_inside_domain(kind):
    s = make_solver(_tank(kind), "cpu")
    m0 = s.state()["mass"].astype(np.float64).sum()
    n0 = s.num_particles()
    _run(s, 20)
    st = s.state()
    assert s.num_particles() == n0 == len(st["position"])
    assert st["mass"].astype(np.float64).sum() == pytest.approx(m0, rel=1e-12)
    np.testing.assert_array_equal(st["id"], np.arange(n0))
    p = st["position"]
    assert np.isfinite(p).all()
    assert (p >= 0.0).all() and (p[:, 0] <= 0.1).all() and (p[:, 1] <= 0.25).all()


@pytest.mark.parametrize("kind", ["dfsph", "wcsph"])
def test_deterministic_and_bitwise_resume(kind):
    a = make_solver(_tank(kind), "cpu")
    b = make_solver(_tank(kind), "cpu")
    _run(a, 6)
    _run(b, 6)
    ck = a.checkpoint()
    _run(a, 6)
    _run(b, 6)
    np.testing.assert_array_equal(a.state()["position"], b.state()["position"])
    c = make_solver(_tank(kind), "cpu")
    c.restore(ck)
    _run(c, 6)
    np.testing.assert_array_equal(a.state()["position"], c.state()["position"])
    np.testing.assert_array_equal(a.state()["velocity"], c.state()["velocity"])


def test_walls_complete_the_neighbourhood():
    """At walls, edges and corners the boundary shell gives rest density and a balanced
    kernel-gradient sum, as in the bulk (a single surface layer cannot do both)."""
    s = make_solver(_tank("dfsph"), "cpu")
    s.find_neighbours()
    s.add_boundary()
    ids = s.pid.numpy()
    inv = np.empty(s.n, dtype=np.int64)
    inv[ids] = np.arange(s.n)
    rho = s.rho.numpy()[inv]
    grad = (s.gb.numpy() + s.nbrs.grad_sum.numpy())[inv]
    y = s.state()["position"][:, 1]
    full = y < 0.2 - s.H  # support not cut by the free surface
    np.testing.assert_allclose(rho[full], 1000.0, rtol=1e-3)
    one_side = np.abs(s.nbrs.grad_sum.numpy()).max()
    assert np.abs(grad[full]).max() < 1e-3 * one_side


def test_dfsph_hydrostatic_tank():
    """A tank at rest: density error within tolerance, pressure linear in depth with slope
    rho0 g, no volume drift and particles that stay put once settled."""
    s = make_solver(_tank("dfsph"), "cpu")
    x0 = s.state()["position"].copy()
    t = _run_until(s, 0.3)
    x1 = s.state()["position"].copy()
    pressures, errors, speeds = [], [], []

    def record(_t):
        st = s.state()
        pressures.append(st["pressure"])
        errors.append(s.step_stats["density_error"])
        speeds.append(np.linalg.norm(st["velocity"], axis=1))

    _run_until(s, 0.6, t, record)
    st = s.state()
    assert np.mean(errors) <= 0.0005 * 1.01
    y, p = st["position"][:, 1], np.mean(pressures, axis=0)
    bulk = (y > 0.02) & (y < 0.16)
    slope, icpt = np.polyfit(y[bulk], p[bulk], 1)
    assert slope == pytest.approx(-1000 * 9.81, rel=0.10)  # measured: 1.035 rho0 g
    resid = p[bulk] - (slope * y[bulk] + icpt)
    assert 1 - resid.var() / p[bulk].var() > 0.9  # linear in depth (measured R^2 0.96)
    assert abs(y.mean() - x0[:, 1].mean()) < 0.01 * 0.2  # no volume drift (measured 0.24 mm)
    moved = np.linalg.norm(st["position"] - x1, axis=1)
    assert np.median(moved) < 0.5 * s.r and moved.max() < 2.5 * s.r  # measured 0.46 r, 1.9 r
    # residual motion over 0.3-0.6 s, against sqrt(g h) = 1.4 m/s: the median speed averages
    # 0.019 m/s, the 99th percentile 0.05 m/s (measured; one instant swings 2x either way)
    assert np.mean([np.median(v) for v in speeds]) < 0.03
    assert np.mean([np.percentile(v, 99) for v in speeds]) < 0.08


def test_wcsph_tank_density_and_rest():
    s = make_solver(_tank("wcsph"), "cpu")
    _run_until(s, 0.15)
    st = s.state()
    assert s.step_stats["density_error"] < 0.01  # Tait with c = 10 v_max: ~1 % compression
    assert np.linalg.norm(st["velocity"], axis=1).max() < 0.1


def _wcsph_rest_speeds(alpha: float) -> tuple[float, float]:
    """Median and max speed after 1 s of a resting WCSPH pool (8 x 16 x 8 diameters at water's
    viscosity, 1e-3 m^2/s) with artificial viscosity ``alpha``."""
    s = make_solver(scene_from_dict({
        "domain": {"min": [0, 0, 0], "max": [0.16, 0.42, 0.16]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.16, 0.32, 0.16]}],
        "solver": {"type": "wcsph", "particle_radius": 0.01, "artificial_viscosity": alpha},
    }, check_geometry=False), "cpu")
    _run_until(s, 1.0)
    v = np.linalg.norm(s.state()["velocity"], axis=1)
    return float(np.median(v)), float(v.max())


def test_wcsph_tank_stays_at_rest_with_artificial_viscosity():
    """WCSPH's explicit pressure needs Monaghan's artificial viscosity: with the default alpha
    a resting pool keeps a median speed under 0.1 m/s and a max under 1 m/s over 1 s (measured
    0.05 and 0.5); without it the same pool gains energy to a max above 2 m/s (measured 5.8)."""
    median, top = _wcsph_rest_speeds(0.08)
    assert median < 0.1 and top < 1.0, (median, top)
    _, top_without = _wcsph_rest_speeds(0.0)
    assert top_without > 2.0, top_without


@pytest.mark.parametrize("kind", ["dfsph", "wcsph"])
def test_dam_break_front_matches_martin_moyce(kind):
    """Column of width a and height 2a (Martin & Moyce 1952, n^2 = 2) in a slab 4 particles
    deep; walls with a small viscosity (their tank was no-slip). The front (99th percentile x
    of the particles within 4 r of the floor) within 10 % of the measured one for 0 < T < 3.
    Measured here: DFSPH at most 5.8 % (2.8 % to 5.8 %), WCSPH at most 5.6 % (4.2 % without
    its artificial viscosity)."""
    a, r = 0.1, 0.0035
    scene = scene_from_dict({
        "domain": {"min": [0, 0, 0], "max": [5 * a, 2.4 * a, 8 * r]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [a, 2 * a, 8 * r]}],
        "material": {"viscosity": 0.001, "boundary_viscosity": 0.0002},
        "solver": {"type": kind, "particle_radius": r},
    }, check_geometry=False)
    s = make_solver(scene, "cpu")
    scale = np.sqrt(2 * 9.81 / a)
    T, Z = [0.0], [1.0]

    def front(t):
        x = s.x.numpy()[: s.n]
        T.append(t * scale)
        Z.append(np.percentile(x[x[:, 1] < 4 * r][:, 0], 99) / a)

    _run_until(s, 3.0 / scale, each=front)
    ref = martin_moyce()
    ref = ref[ref[:, 0] < 3.0]
    sim = np.interp(ref[:, 0], T, Z)
    rel = np.abs(sim - ref[:, 1]) / ref[:, 1]
    assert rel.max() <= 0.10, f"front errors {np.round(100 * rel, 1)} %"


def test_dfsph_free_fall_gets_gravity_and_viscosity():
    """A block in free fall gains g t, and viscosity damps a shear wave inside it, with and
    without the divergence solve (which computes the non-pressure acceleration in its last
    check). The wave cos(k y) has no shear at the free surfaces; it decays as exp(-nu k^2 t),
    a little slower in SPH where the surface thins the neighbourhoods (never below half nu)."""
    nu, k = 0.002, 2 * np.pi / 0.1
    decays = []
    for divergence_solve in (True, False):
        scene = scene_from_dict(
            {
                "domain": {"min": [0, 0, 0], "max": [0.2, 0.6, 0.2]},
                "fluids": [{"shape": "box", "min": [0.05, 0.4, 0.05], "max": [0.15, 0.5, 0.15]}],
                "material": {"viscosity": nu},
                "solver": {"type": "dfsph", "particle_radius": 0.005, "divergence_solve": divergence_solve},
            },
            check_geometry=False,
        )
        s = make_solver(scene, "cpu")
        x = s.x.numpy()[: s.n]
        shear = np.zeros_like(x)
        shear[:, 0] = 0.2 * np.cos(k * (x[:, 1] - 0.4))
        s.v.assign(shear)
        t = _run_until(s, 0.05)
        v = s.state()["velocity"].astype(np.float64)
        assert v[:, 1].mean() == pytest.approx(-9.81 * t, rel=0.01)
        decays.append(np.abs(v[:, 0] - v[:, 0].mean()).mean() / np.abs(shear[:, 0]).mean())
        assert np.exp(-nu * k**2 * t) < decays[-1] < np.exp(-0.5 * nu * k**2 * t)
    assert decays[0] == pytest.approx(decays[1], rel=0.01)
