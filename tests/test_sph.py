"""SPH solvers: contracts (mass, domain, determinism, bitwise resume) and hydrostatics."""

import numpy as np
import pytest

from embrun.scene import scene_from_dict
from embrun.solver import make_solver


def _tank(kind: str, **solver):
    return scene_from_dict(
        {
            "domain": {"min": [0, 0, 0], "max": [0.1, 0.25, 0.1]},
            "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.1, 0.2, 0.1]}],
            "material": {"viscosity": 1e-6},
            "solver": {"type": kind, "particle_radius": 0.005, **solver},
        },
        check_geometry=False,
    )


def _run(solver, steps: int):
    for _ in range(steps):
        solver.step(solver.max_stable_dt())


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


def test_initial_rest_density_with_boundary():
    s = make_solver(_tank("dfsph"), "cpu")
    s.find_neighbours()
    s.add_boundary()
    rho = s.state()["density"]
    y = s.state()["position"][:, 1]
    below_surface = y < 0.2 - s.H  # particles whose support is full of fluid or wall
    assert np.abs(rho[below_surface] / 1000.0 - 1.0).max() < 0.02


@pytest.mark.xfail(strict=True, reason="DFSPH tank does not settle yet (bulk velocity ~0.1 m/s)")
def test_dfsph_hydrostatic_tank():
    s = make_solver(_tank("dfsph", particle_radius=0.005), "cpu")
    x0 = s.state()["position"].copy()
    t = 0.0
    while t < 0.5:
        dt = s.max_stable_dt()
        s.step(dt)
        t += dt
    st = s.state()
    assert s.step_stats["density_error"] <= 0.0005
    y, p = st["position"][:, 1], st["pressure"]
    m = (y > 0.02) & (y < 0.17)
    slope = np.polyfit(y[m], p[m], 1)[0]
    assert slope == pytest.approx(-1000 * 9.81, rel=0.1)
    assert np.linalg.norm(st["position"] - x0, axis=1).max() < 0.5 * s.r
