"""A band particle that the fictitious floor encloses (a seed the band left behind, deep in
the floor's region) is absorbed into the grid at the next maintenance: its density solve has
almost only boundary neighbours (the floor does not move with its pressure), so left in the
band it shoots between the floor's particles and the time step collapses."""

import numpy as np

from embrun.hybrid.band import Maintenance
from embrun.scene import scene_from_dict
from embrun.solver import make_solver

R = 0.01
D = 2 * R
SURFACE = 0.48


def _pool():
    """A pool 24 diameters deep at rest: band 4 diameters, the floor under it."""
    return make_solver(scene_from_dict(
        {"domain": {"min": [0, 0, 0], "max": [0.32, 0.64, 0.32]},
         "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.32, 0.48, 0.32]}],
         "solver": {"type": "hybrid", "particle_radius": R}}, check_geometry=False), "cpu")


def test_enclosed_reads_the_share_of_band_neighbours_below_the_band():
    """Enclosed: more than a support inside the level set and band neighbours fewer than a
    quarter of band + fictitious ones; the band's inner edge (about half and half) and
    particles within a support of the surface are not."""
    geo = Maintenance(r=R, d=D, H=4 * R, W=4 * D, reach=4 * R)
    phi = -np.array([4.5, 4.5, 4.5, 1.5, 2.5]) * D
    band = np.array([0, 14, 5, 0, 7])
    fictitious = np.array([30, 15, 16, 30, 22])
    enclosed = geo.enclosed(lambda mask: phi[mask], band, fictitious)
    np.testing.assert_array_equal(enclosed, [True, False, True, False, True])


def test_a_band_particle_left_in_the_floor_is_absorbed():
    """A band particle put in place of a fictitious particle one diameter below the band's
    inner edge (shifted by 0.3 d off the lattice) is gone after one step, and the band stays
    at rest (max speed below 0.2 m/s over 10 steps; left in the band, the lone particle falls
    through the floor at free fall: the floor's particles hold it from no side)."""
    s = _pool()
    for _ in range(2):
        s.step(s.max_stable_dt())
    xf, vf = s.layer.host()
    target = np.array([0.16, SURFACE - 5.5 * D, 0.16])
    k = int(np.argmin(np.linalg.norm(xf - target, axis=1)))
    lone = xf[k] + np.array([0.3 * D, 0.0, 0.0], dtype=np.float32)
    s.layer.set(np.delete(xf, k, axis=0), np.delete(vf, k, axis=0))
    ids = s.particles.append(lone[None, :], np.zeros((1, 3), np.float32))
    s.rho_out = np.concatenate([s.rho_out, [s.rho0]]).astype(np.float32)
    speeds = []
    for step in range(10):
        s.step(s.max_stable_dt())
        speeds.append(s.max_speed())
        if step == 0:
            assert ids[0] not in s.particles.id.numpy()[: s.n]
    assert max(speeds) < 0.2, f"max band speed {max(speeds):.3f} m/s"
