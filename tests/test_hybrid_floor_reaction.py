"""The band's push on the fictitious floor (``solver.band_to_grid = "floor_reaction"``): the
reaction of the DFSPH boundary pressure the floor gives the band, which the coarse grid's
vertical faces then receive as momentum instead of the band particles' velocities."""

import numpy as np

from embrun.scene import scene_from_dict
from embrun.solver import make_solver

R = 0.01
D = 2 * R


def _pool(band_to_grid: str):
    """A pool 24 diameters deep at rest: band 4 diameters, the floor under it."""
    return make_solver(scene_from_dict(
        {"domain": {"min": [0, 0, 0], "max": [0.32, 0.64, 0.32]},
         "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.32, 0.48, 0.32]}],
         "solver": {"type": "hybrid", "particle_radius": R, "band_to_grid": band_to_grid}},
        check_geometry=False), "cpu")


def test_the_floor_carries_the_resting_band_s_weight():
    """At rest the band stands on the floor and the walls: the floor's momentum change over a
    step, sum m_f dv_f, is downward, between half and 1.25 x the band's weight x dt (the walls
    carry part of it; the band's solve settles a little above rest density, the floor carries
    about 1.04 x), with no horizontal part beyond 5 % of it; and the pool stays at rest with
    the floor's push on the grid (max speed under 0.2 m/s over 10 steps). A push of the wrong
    sign or without the pressure weight fails the bounds."""
    s = _pool("floor_reaction")
    speeds = []
    for _ in range(10):
        dt = s.max_stable_dt()
        s.step(dt)
        speeds.append(s.max_speed())
    push = s.layer.mass.numpy()[: s.layer.n, None] * s.floor_push
    total = push.sum(axis=0)
    weight = s.particle_mass * s.n * 9.81 * dt
    assert 0.5 * weight < -total[1] < 1.25 * weight, f"floor push {-total[1]:.3e} vs band weight x dt {weight:.3e}"
    assert np.all(np.abs(total[[0, 2]]) < 0.05 * weight), f"horizontal push {total}"
    assert max(speeds) < 0.2, f"max band speed {max(speeds):.3f} m/s"


def test_the_velocity_coupling_pushes_nothing():
    """The default coupling (the band's velocities onto the grid) computes no floor push."""
    s = _pool("velocity")
    s.step(s.max_stable_dt())
    assert s.floor_push.shape == (0, 3)


def test_the_grid_gains_the_momentum_given():
    """CoarseGrid.add_momentum: the vertical momentum of the grid's faces (each a cell of liquid,
    density dx^3) grows by exactly the sum given at interior points, the other axes untouched."""
    from embrun.hybrid.coupling import CoarseGrid

    g = CoarseGrid(np.zeros(3), np.full(3, 0.5), 0.1)
    rng = np.random.default_rng(3)
    points = rng.uniform(0.12, 0.38, (50, 3))
    momentum = rng.normal(0.0, 1.0, 50)
    g.add_momentum(points, momentum, 1000.0, 1)
    assert np.isclose(g.u[1].sum() * 1000.0 * 0.1**3, momentum.sum(), rtol=1e-9)
    assert not g.u[0].any() and not g.u[2].any()
