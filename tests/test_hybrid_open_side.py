"""A band particle whose one-sided neighbourhood faces the grid's liquid (a seed at the band's
bottom with no fictitious floor under it yet) is no surface particle: taken for one, the
lattice under it counts as less than W deep and is seeded in turn, a chain of seeds that runs
into the grid's liquid."""

import numpy as np

import embrun.hybrid.solver as hybrid_solver
from embrun.hybrid.band import OVERRUN, Maintenance, open_to_grid_liquid
from embrun.scene import scene_from_dict
from embrun.solver import make_solver

R = 0.01
D = 2 * R
H = 4 * R
SURFACE = 0.48


def test_open_side_reads_the_level_set_against_the_gradient():
    """Neighbours above (gradient +y) and liquid below: faces the grid's liquid; neighbours
    below (a top-layer particle) with air above, or liquid only half a support below the open
    side's point, or no gradient at all: not."""
    x = np.zeros((4, 3))
    gradient = np.array([[0.0, 2.0, 0.0], [0.0, -2.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 0.0]])
    depth_below = [0.0, 0.0, 0.6 * H, 0.0]  # the level set's zero sits this far below the particle

    def phi(points):
        return points[:, 1] + np.array(depth_below)[: len(points)]

    np.testing.assert_array_equal(open_to_grid_liquid(x, gradient, phi, H), [True, False, False, False])


def _pool():
    """A pool 24 diameters deep at rest: band 4 diameters, the floor under it."""
    return make_solver(scene_from_dict(
        {"domain": {"min": [0, 0, 0], "max": [0.32, 0.64, 0.32]},
         "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.32, 0.48, 0.32]}],
         "solver": {"type": "hybrid", "particle_radius": R}}, check_geometry=False), "cpu")


def _run_with_a_hole_in_the_floor(steps: int = 4):
    """The resting pool with the floor taken away under a 10 x 10 diameter patch and the
    band's particles over it made new seeds: the band's bottom there is seeds with only the
    grid's liquid under them. Returns (band particles before, deepest
    band y before, per step: (band particles, deepest band y, seeded))."""
    s = _pool()
    for _ in range(2):
        s.step(s.max_stable_dt())
    xf, vf = s.layer.host()
    hole = (np.abs(xf[:, 0] - 0.16) < 5 * D) & (np.abs(xf[:, 2] - 0.16) < 5 * D)
    s.layer.set(xf[~hole], vf[~hole])
    # the band's particles over the patch as this step's seeds
    x = s.particles.x.numpy()[: s.n]
    over = (np.abs(x[:, 0] - 0.16) < 5 * D) & (np.abs(x[:, 2] - 0.16) < 5 * D)
    seeded = s.particles.seeded.numpy()
    seeded[: s.n][over] = s.steps
    s.particles.seeded.assign(seeded)
    y = s.particles.x.numpy()[: s.n, 1]
    before = (s.n, float(y.min()))
    history = []
    for _ in range(steps):
        s.step(s.max_stable_dt())
        history.append((s.n, float(s.particles.x.numpy()[: s.n, 1].min()), s.step_stats["seeded"]))
    return before, history


def test_a_band_bottom_over_the_grids_liquid_seeds_nothing_below_it():
    """With a hole in the floor, the band particles over it are not surface particles: no
    seed goes below the band's bottom (its deepest particle stays within a diameter) and the
    band keeps its size within 1 %."""
    (n0, y0), history = _run_with_a_hole_in_the_floor()
    for n, y, seeded in history:
        assert y > y0 - D, f"band reached {(y0 - y) / D:.1f} d below its bottom ({seeded:.0f} seeded)"
        assert abs(n / n0 - 1.0) < 0.01, f"band {n0} -> {n}"


def test_mutation_without_the_open_side_test_the_band_grows_down(monkeypatch):
    """The mutation check of the test above: with the open-side test off, the band's bottom
    over the hole counts as surface and the lattice under it is seeded."""
    monkeypatch.setattr(hybrid_solver, "open_to_grid_liquid", lambda x, *_: np.zeros(len(x), dtype=bool))
    (n0, y0), history = _run_with_a_hole_in_the_floor()
    assert min(y for _, y, _ in history) < y0 - D or max(n for n, _, _ in history) > 1.01 * n0


def _run_with_a_lone_floor_particle(steps: int = 2) -> bool:
    """The resting pool with a fictitious particle put 10 diameters below the band's bottom
    (in the grid's liquid, no band particle within reach): whether it is still there after
    ``steps`` steps."""
    s = _pool()
    s.step(s.max_stable_dt())
    xf, vf = s.layer.host()
    bottom = float(s.particles.x.numpy()[: s.n, 1].min())
    lone = np.array([[0.16 + 0.1 * D, bottom - 10 * D, 0.16]], dtype=np.float32)
    s.layer.set(np.concatenate([xf, lone]), np.concatenate([vf, np.zeros((1, 3), np.float32)]))
    for _ in range(steps):
        s.step(s.max_stable_dt())
    xf, _ = s.layer.host()
    return bool(np.any(np.linalg.norm(xf - lone, axis=1) < 0.5 * D))


def test_a_floor_particle_out_of_the_bands_reach_is_dropped():
    """A fictitious particle with no band particle within the pair reach + d takes part in no
    band particle's sums: it is dropped (kept, the floor grows wherever the level set stays
    liquid and holds the level set liquid in turn)."""
    assert not _run_with_a_lone_floor_particle()


def test_mutation_a_floor_test_blind_beyond_the_overrun_keeps_it(monkeypatch):
    """The mutation check of the test above: with the band distance read no farther than the
    overrun distance (the bound then always passes) the lone floor particle stays."""
    monkeypatch.setattr(Maintenance, "kept_reach", lambda self: 1.001 * OVERRUN * self.d)
    assert _run_with_a_lone_floor_particle()
