"""The walls' hydrostatic pressure (``solver.wall_pressure``, sph/wall_pressure.py): with
mirrored wall pressure (Akinci 2012) the liquid next to a side wall carries only part of its
weight, sinks along the walls and rises in the middle, so a resting tank keeps circulating;
with the hydrostatic pressure continued into the walls it settles."""

import numpy as np
import pytest

from embrun.scene import scene_from_dict
from embrun.solver import make_solver

R = 0.01


def _pool(wall_pressure: str):
    """A pool 8 x 16 x 8 diameters (1,024 particles) filling the box's width, at rest."""
    return scene_from_dict({
        "domain": {"min": [0, 0, 0], "max": [0.16, 0.42, 0.16]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.16, 0.32, 0.16]}],
        "solver": {"type": "dfsph", "particle_radius": R, "wall_pressure": wall_pressure},
    }, check_geometry=False)


def _settle(wall_pressure: str):
    """Median speed over 0.5 .. 1 s, and the mean vertical velocity of the particles within a
    diameter of a side wall and of the rest at the end."""
    s = make_solver(_pool(wall_pressure), "cpu")
    medians = []
    while s.time < 1.0:
        s.step(s.max_stable_dt())
        if s.time > 0.5:
            medians.append(float(np.median(np.linalg.norm(s.particles.v.numpy()[: s.n], axis=1))))
    x, v = s.particles.x.numpy()[: s.n], s.particles.v.numpy()[: s.n]
    wall = (np.minimum(x[:, [0, 2]], 0.16 - x[:, [0, 2]]) < 2 * R).any(axis=1)
    return float(np.mean(medians)), float(v[wall, 1].mean()), float(v[~wall, 1].mean())


@pytest.fixture(scope="module")
def settled():
    return {w: _settle(w) for w in ("mirrored", "hydrostatic")}


def test_hydrostatic_walls_let_a_tank_rest(settled):
    """With the hydrostatic wall pressure the median speed over 0.5-1 s stays under 0.05 m/s
    and under a third of the mirrored pressure's (measured: 0.03-0.04 against 0.15 m/s)."""
    hydro, mirrored = settled["hydrostatic"][0], settled["mirrored"][0]
    print(f"median speed: hydrostatic {hydro:.3f}, mirrored {mirrored:.3f} m/s")
    assert hydro < 0.05
    assert hydro < mirrored / 3


def test_mirrored_walls_drive_a_circulation(settled):
    """The defect the hydrostatic pressure removes, measured: with mirrored pressure the
    liquid at the side walls sinks (mean vertical velocity below -0.05 m/s) while the rest
    rises; with the hydrostatic pressure the wall liquid sinks at under a third of that."""
    _, wall_m, rest_m = settled["mirrored"]
    _, wall_h, _ = settled["hydrostatic"]
    print(f"wall liquid vy: mirrored {wall_m:.3f} (rest {rest_m:+.3f}), hydrostatic {wall_h:.3f} m/s")
    assert wall_m < -0.05 and rest_m > 0
    assert abs(wall_h) < abs(wall_m) / 3
