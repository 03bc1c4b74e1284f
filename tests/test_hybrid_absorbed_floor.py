"""A band particle absorbed below the band (deeper than W + H) becomes a fictitious floor
particle in its place: the grid's liquid takes its place under the band. Removed without a
replacement, it left a gap between the band and the floor (which fills only W .. W + H deep,
where the band is) that the band above fell into, its liquid then overlapping the grid's: the
liquid volume fell (the wave tank's crest at a wall, from ~2.8 s on)."""

import numpy as np

from embrun.hybrid.solver import HybridLiquid
from embrun.scene import scene_from_dict
from embrun.solver import make_solver

R = 0.01
D = 2 * R
SIDE, SURFACE = 0.32, 0.48
#: layers put on top of the resting band: the band's bottom layer then lies 6.5 d deep, more
#: than W + H = 6 d, and is absorbed in the next step
LAYERS = 3


def _thickened_pool():
    """The resting pool of 16 x 16 x 24 diameters after two steps, with LAYERS layers of band
    particles at rest put on the rest lattice over its surface (the surface rose faster than
    the floor)."""
    s = make_solver(scene_from_dict(
        {"domain": {"min": [0, 0, 0], "max": [SIDE, 0.64, SIDE]},
         "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [SIDE, SURFACE, SIDE]}],
         "solver": {"type": "hybrid", "particle_radius": R}}, check_geometry=False), "cpu")
    for _ in range(2):
        s.step(s.max_stable_dt())
    c = (np.arange(int(round(SIDE / D))) + 0.5) * D
    x, z = np.meshgrid(c, c, indexing="ij")
    top = np.concatenate([np.stack([x.ravel(), np.full(x.size, SURFACE + (k + 0.5) * D), z.ravel()], axis=1)
                          for k in range(LAYERS)])
    s._ensure_capacity(s.n + len(top))
    s.particles.append(top.astype(np.float32), np.zeros_like(top, np.float32),
                       seeded=np.zeros(len(top), np.int32))
    s.rho_out = np.concatenate([s.rho_out, np.full(len(top), s.rho0, np.float32)])
    return s


def _run(steps: int = 15):
    """(band particles absorbed in the first step, per step: (volume / start - 1, the band's
    bottom in the middle of the pool, m))."""
    s = _thickened_pool()
    v0 = s.liquid_volume()
    history = []
    absorbed = 0
    for k in range(steps):
        s.step(s.max_stable_dt())
        if k == 0:
            absorbed = int(s.step_stats["absorbed"])
        x = s.particles.x.numpy()[: s.n]
        middle = (np.abs(x[:, 0] - 0.5 * SIDE) < 4 * D) & (np.abs(x[:, 2] - 0.5 * SIDE) < 4 * D)
        history.append((s.liquid_volume() / v0 - 1.0, float(x[middle, 1].min())))
    return absorbed, history


def _assert_band_stays_and_volume_kept(absorbed: int, history) -> None:
    assert absorbed >= 200, f"only {absorbed} band particles absorbed: the set-up did not thicken the band"
    bottom0 = history[0][1]
    for k, (error, bottom) in enumerate(history):
        assert abs(error) < 0.005, f"step {k}: volume off by {100 * error:+.2f} %"
        assert bottom > bottom0 - 0.25 * D, f"step {k}: the band's bottom fell {(bottom0 - bottom) / D:.2f} d"


def test_absorbed_band_particles_leave_the_floor_in_their_place():
    """The band's bottom layer, absorbed when the surface rose by three diameters at once,
    leaves no gap: over 15 steps the band's bottom in the middle of the pool sinks less than a
    quarter diameter and the liquid volume (band + grid) stays within 0.5 % of its value before
    (without the floor in its place the band falls a diameter in free fall: -3.5 %)."""
    absorbed, history = _run()
    _assert_band_stays_and_volume_kept(absorbed, history)


def test_mutation_absorbed_particles_not_joining_the_floor_lose_volume(monkeypatch):
    """The mutation check of the test above: absorbed particles removed without joining the
    floor, the band falls into the gap and the test's assertions fail."""
    original = HybridLiquid._sample_fictitious

    def without_joining(self, x, near, band, dt=0.0, joining=None):
        return original(self, x, near, band, dt)

    monkeypatch.setattr(HybridLiquid, "_sample_fictitious", without_joining)
    absorbed, history = _run()
    try:
        _assert_band_stays_and_volume_kept(absorbed, history)
    except AssertionError:
        return
    raise AssertionError("the band stayed and kept its volume without the absorbed particles joining the floor")
