"""The wave simulation of splash upsampling (embrun.splash.waves, issue 17): a droplet's impulse on
a flat pool makes a ring that runs at the set speed, whose energy decays at the set damping, and
that leaves the pool ahead of it flat; the scheme is stable at any step, exact for no source,
deterministic; bad parameters are refused by name; meshes are displaced where they face up over
calm cells."""

from __future__ import annotations

import math

import numpy as np
import pytest

from embrun.errors import SceneError
from embrun.launch import cpu_threads, set_cpu_threads
from embrun.splash.surface_waves import displace_mesh
from embrun.splash.waves import (
    MAX_COURANT,
    HeightFieldWaves,
    capillary_gravity_speed,
    droplet_wave_defaults,
    viscous_damping,
)

DROP = droplet_wave_defaults(0.008)  # water, 8 mm droplets: c ~ 0.25 m/s, 4 mm cells


def _pool(half: float = 0.3, damping: float = 0.0, **kw) -> HeightFieldWaves:
    """A square pool (-half, half)^2 of the droplet defaults' cells and speed."""
    return HeightFieldWaves((-half, -half), (half, half), DROP.cell, DROP.wave_speed, damping, **kw)


def _radii(w: HeightFieldWaves) -> np.ndarray:
    xs, zs = w.cell_centres()
    x, z = np.meshgrid(xs, zs, indexing="ij")
    return np.hypot(x, z)


def _ring_radius(w: HeightFieldWaves) -> float:
    """The radius of the maximum of the azimuthally averaged |h| (bins half a cell wide)."""
    r = _radii(w).ravel()
    width = 0.5 * w.cell
    b = (r / width).astype(np.int64)
    prof = np.bincount(b, np.abs(w.height).ravel()) / np.maximum(np.bincount(b), 1)
    return (np.argmax(prof) + 0.5) * width


def _drop(w: HeightFieldWaves, impulse: float = -1e-6) -> None:
    w.add_sources(np.zeros((1, 2)), np.array([impulse]))


def test_ring_radius_grows_at_the_wave_speed():
    """A droplet's impulse at the pool's centre: the radius of the ring's maximum |h| grows at c
    within 5 % (least-squares slope over the ring's run to the walls)."""
    w = _pool()
    _drop(w)
    frame = 1.0 / 60.0
    t, r = [], []
    while w.time < 0.22 / w.wave_speed:
        w.step(frame)
        if w.time > 0.05 / w.wave_speed:  # the ring has left the source's footprint
            t.append(w.time)
            r.append(_ring_radius(w))
    speed = np.polyfit(t, r, 1)[0]
    assert speed == pytest.approx(w.wave_speed, rel=0.05)


def test_energy_decays_at_the_damping():
    """For d2h/dt2 = c^2 lap h - gamma dh/dt, dE/dt = -gamma sum v^2 dA, and the kinetic energy is
    half the total on average once the ring runs: E ~ exp(-gamma t). The fitted rate of log E
    over several periods (after the impulse, all kinetic, has spread) is gamma within 10 %."""
    gamma = 4.0 * DROP.wave_speed / 0.3  # ~ 4 decays while the ring crosses the pool
    w = _pool(damping=gamma)
    _drop(w)
    t, log_e = [], []
    while w.time < 1.5 / w.wave_speed * 0.3:
        w.step(1.0 / 120.0)
        if w.time > 0.1 / w.wave_speed:
            t.append(w.time)
            log_e.append(math.log(w.energy()))
    rate = -np.polyfit(t, log_e, 1)[0]
    assert rate == pytest.approx(gamma, rel=0.10)


def test_pool_ahead_of_the_ring_stays_flat():
    """Before the front arrives the pool is flat: farther than c t + the source radius + 5 cells
    (the grid's dispersion smooths the front over a few cells), |h| stays below 1e-3 of the
    ring's peak at every frame until the ring nears the walls."""
    w = _pool()
    _drop(w)
    r = _radii(w)
    while w.time < 0.25 / w.wave_speed:
        w.step(1.0 / 60.0)
        h = np.abs(w.height)
        ahead = r > w.wave_speed * w.time + w.source_radius + 5 * w.cell
        assert ahead.any()
        assert h[ahead].max() <= 1e-3 * h.max()


def test_zero_source_leaves_the_pool_exactly_flat():
    """Zero impulses (and none at all) change nothing: h and dh/dt stay exactly 0."""
    w = _pool(damping=1.0, border="absorb")
    w.add_sources(np.array([[0.0, 0.0], [0.1, -0.05]]), np.zeros(2))
    w.add_sources(np.zeros((0, 2)), np.zeros(0))
    for _ in range(5):
        w.step(0.1)
    assert not np.any(w.height) and not np.any(w.velocity)
    assert w.energy() == 0.0


@pytest.mark.parametrize("damping, border", [(0.0, "reflect"), (0.5, "reflect"), (0.0, "absorb")])
def test_large_steps_are_sub_stepped_stably(damping, border):
    """A step of many wave crossings of a cell is split into sub-steps within the stability limit;
    the discrete energy never grows (to rounding) from step to step, without damping it stays,
    and the field stays finite and bounded."""
    w = _pool(damping=damping, border=border)
    dt = 0.5
    assert w.wave_speed * dt / w.substeps(dt) / w.cell <= w.courant <= MAX_COURANT
    _drop(w)
    energies = [w.energy()]
    for _ in range(8):
        w.step(dt)
        energies.append(w.energy())
    e = np.array(energies)
    assert np.all(np.isfinite(w.height))
    assert np.all(e[1:] <= e[:-1] * (1 + 1e-12))
    if damping == 0.0 and border == "reflect":
        assert e[-1] == pytest.approx(e[0], rel=1e-9)
    else:
        assert e[-1] < 0.5 * e[0]


def test_steps_of_varying_length_keep_the_energy():
    """Steps of random lengths (sub-steps changing every step): the velocity is moved to each new
    half step, so without damping the energy stays within 5 % of the start over 200 steps
    (about 19 % without that resynchronisation)."""
    w = _pool()
    _drop(w)
    e0 = w.energy()
    rng = np.random.default_rng(1)
    for dt in rng.uniform(0.001, 0.05, 200):
        w.step(float(dt))
        assert w.energy() == pytest.approx(e0, rel=0.05)


def test_deterministic_and_the_same_on_any_thread_count():
    """The same sources and steps give bitwise the same field, run twice, and on one CPU thread
    or with the launches free to split over two (gather kernels)."""
    def run():
        w = _pool(damping=0.3)
        w.set_active(_radii(w) < 0.25)
        w.add_sources(np.array([[0.01, -0.02], [-0.1, 0.07]]), np.array([-1e-6, -3e-7]))
        for _ in range(10):
            w.step(1.0 / 30.0)
        return w.height, w.velocity

    before = cpu_threads()
    try:
        set_cpu_threads(1)
        a = run()
        set_cpu_threads(2)
        b = run()
        c = run()
    finally:
        set_cpu_threads(before)
    for x, y, z in zip(a, b, c, strict=True):
        assert np.array_equal(x, y) and np.array_equal(y, z)


def test_state_and_restore_go_on_bitwise():
    """A field restored from state() mid-run (onto a new object) ends bitwise where the
    uninterrupted run does; a state of another grid is refused."""
    def start():
        return HeightFieldWaves.for_droplets((-0.2, -0.2), (0.2, 0.2), 0.008)

    a = start()
    a.set_active(_radii(a) < 0.15)
    _drop(a)
    for _ in range(4):
        a.step(1.0 / 30.0)
    saved = a.state()
    for _ in range(4):
        a.step(1.0 / 30.0)
    b = start()
    b.restore(saved)
    for _ in range(4):
        b.step(1.0 / 30.0)
    assert np.array_equal(a.height, b.height) and np.array_equal(a.velocity, b.velocity)
    assert a.energy() == b.energy() and a.time == b.time
    with pytest.raises(SceneError, match="^state"):
        _pool().restore(saved)


def test_source_integral_is_the_impulse_over_the_depth():
    """Each source changes sum(dh/dt) dA by impulse / source_depth exactly, also next to the wall
    and the border of the active region; one that reaches no active cell is dropped and
    counted."""
    w = _pool()
    mask = np.ones(w.shape, dtype=bool)
    mask[:, : w.nz // 2] = False
    w.set_active(mask)
    w.add_sources(np.array([[0.295, 0.01], [0.0, 0.0]]), np.array([-2e-6, -1e-6]))
    total = w.velocity.sum() * w.cell**2
    assert total == pytest.approx(-3e-6 / w.source_depth, rel=1e-12)
    assert not np.any(w.velocity[~mask])
    w.add_sources(np.array([[0.0, -0.2], [1e300, 0.0]]), np.array([-5e-7, 1e-7]))
    assert w.dropped_impulse == pytest.approx(6e-7)
    assert w.velocity.sum() * w.cell**2 == pytest.approx(-3e-6 / w.source_depth, rel=1e-12)


def test_inactive_cells_carry_no_waves_and_relax():
    """Waves stay in the active region (the inactive half stays exactly flat), and cells turned
    inactive lose their velocity and relax to 0 as exp(-t / relax_time)."""
    w = _pool()
    mask = np.ones(w.shape, dtype=bool)
    mask[w.nx // 2 + 5 :, :] = False
    w.set_active(mask)
    _drop(w)
    for _ in range(30):
        w.step(1.0 / 60.0)
    assert not np.any(w.height[~mask])
    h0 = w.height
    w.set_active(np.zeros(w.shape, dtype=bool))
    w.step(0.1)
    assert not np.any(w.velocity)
    np.testing.assert_allclose(w.height, h0 * math.exp(-0.1 / w.relax_time), rtol=1e-12, atol=0)


def test_absorbing_border_lets_the_ring_leave():
    """With border='absorb' the ring leaves the pool: after it has crossed the pool twice, less
    than a tenth of the energy the reflecting pool keeps is left."""
    e = {}
    for border in ("reflect", "absorb"):
        w = _pool(border=border)
        _drop(w)
        w.step(2.0 * 0.6 / w.wave_speed)
        e[border] = w.energy()
    assert e["absorb"] < 0.1 * e["reflect"]


def test_sample_is_bilinear_and_zero_outside():
    """sample() returns the cell values at cell centres, interpolates a linear field exactly, and
    is 0 outside the grid."""
    w = _pool()
    _drop(w)
    w.step(0.3)
    xs, zs = w.cell_centres()
    x, z = np.meshgrid(xs, zs, indexing="ij")
    np.testing.assert_array_equal(w.sample(np.stack([x.ravel(), z.ravel()], 1)), w.height.ravel())
    lin = 2.0 * x - 3.0 * z
    pts = np.array([[0.0123, -0.0456], [0.1, 0.2]])
    np.testing.assert_allclose(w.sample_field(lin, pts), 2.0 * pts[:, 0] - 3.0 * pts[:, 1], rtol=1e-12)
    assert np.all(w.sample(np.array([[0.31, 0.0], [0.0, -0.4]])) == 0.0)


def test_displace_mesh_moves_upward_faces_over_calm_cells():
    """Vertices facing up over active cells move along their normals by h; sideways-facing ones
    and those over inactive cells stay."""
    w = _pool()
    mask = np.ones(w.shape, dtype=bool)
    mask[:, : w.nz // 2 - 3] = False
    w.set_active(mask)
    w.add_sources(np.array([[0.0, 0.05]]), np.array([-1e-6]))
    w.step(0.2)
    pts = np.array([[0.02, 0.1, 0.05], [0.02, 0.1, 0.05], [0.0, 0.1, -0.2]], dtype=np.float32)
    normals = np.array([[0.0, 2.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=np.float32)
    out = displace_mesh(pts, normals, w)
    assert out.dtype == np.float32
    h = w.sample(np.array([[0.02, 0.05]]))[0]
    assert h != 0.0
    assert out[0, 1] == pytest.approx(0.1 + h, abs=1e-7)
    np.testing.assert_array_equal(out[1:], pts[1:])
    np.testing.assert_array_equal(out[0, [0, 2]], pts[0, [0, 2]])


def test_physical_defaults():
    """Capillary-gravity phase speed at the minimum wavelength 2 pi sqrt(sigma / (rho g)) is
    (4 g sigma / rho)^(1/4); deep-water gravity waves c = sqrt(g / k); damping 4 nu k^2."""
    lam = 2 * math.pi * math.sqrt(0.0728 / (1000 * 9.81))
    assert capillary_gravity_speed(lam) == pytest.approx((4 * 9.81 * 0.0728 / 1000) ** 0.25, rel=1e-12)
    assert capillary_gravity_speed(10.0, surface_tension=0.0) == pytest.approx(math.sqrt(9.81 * 10 / (2 * math.pi)))
    assert viscous_damping(0.01, 1e-6) == pytest.approx(4e-6 * (2 * math.pi / 0.01) ** 2)
    assert DROP.wavelength == pytest.approx(0.032) and DROP.cell == pytest.approx(0.004)


@pytest.mark.parametrize(
    "kwargs, param",
    [
        ({"wave_speed": 0.0}, "wave_speed"),
        ({"wave_speed": -1.0}, "wave_speed"),
        ({"wave_speed": math.nan}, "wave_speed"),
        ({"wave_speed": math.inf}, "wave_speed"),
        ({"damping": -0.1}, "damping"),
        ({"damping": math.nan}, "damping"),
        ({"cell": 0.0}, "cell"),
        ({"cell": -0.01}, "cell"),
        ({"cell": math.inf}, "cell"),
        ({"lo": (0.0, math.nan)}, "lo"),
        ({"hi": (math.inf, 1.0)}, "hi"),
        ({"hi": (1.0, -1.0)}, "hi"),
        ({"courant": 0.8}, "courant"),
        ({"border": "open"}, "border"),
        ({"up_axis": 3}, "up_axis"),
        ({"source_radius": 0.0}, "source_radius"),
        ({"source_radius": 1.0}, "source_radius"),
        ({"cell": 1e-5}, "cell"),
    ],
)
def test_bad_parameters_are_refused_by_name(kwargs, param):
    """Non-positive, negative or non-finite parameters raise SceneError naming the parameter."""
    args = {"lo": (0.0, 0.0), "hi": (1.0, 1.0), "cell": 0.01, "wave_speed": 1.0, "damping": 0.0, **kwargs}
    with pytest.raises(SceneError) as e:
        HeightFieldWaves(**args)
    assert e.value.param == param and str(e.value).startswith(param)


def test_bad_step_and_sources_are_refused_by_name():
    """A negative or non-finite dt, and malformed or non-finite sources, raise SceneError by name."""
    w = HeightFieldWaves((0, 0), (0.1, 0.1), 0.01, 1.0, 0.0)
    for dt in (-1.0, math.nan):
        with pytest.raises(SceneError, match="^dt"):
            w.step(dt)
    with pytest.raises(SceneError, match="^xz"):
        w.add_sources(np.zeros((2, 3)), np.zeros(2))
    with pytest.raises(SceneError, match="^impulse"):
        w.add_sources(np.zeros((2, 2)), np.array([0.0, math.inf]))
    with pytest.raises(SceneError, match="^mask"):
        w.set_active(np.ones((3, 3), dtype=bool))
