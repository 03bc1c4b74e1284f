"""Band maintenance of the hybrid solver less often than every step (solver.maintenance_travel):
it runs once the band's fastest particle may have moved the given distance since the last one
(every step at 0), the floor's velocities follow the grid in between, and a checkpoint taken
between two maintenances resumes bitwise."""

import numpy as np

from embrun.scene import scene_from_dict
from embrun.solver import make_solver

R = 0.01
D = 2 * R


def _pool(travel: float):
    return make_solver(scene_from_dict(
        {"domain": {"min": [0, 0, 0], "max": [0.32, 0.64, 0.32]},
         "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.32, 0.48, 0.32]}],
         "solver": {"type": "hybrid", "particle_radius": R, "maintenance_travel": travel}},
        check_geometry=False), "cpu")


def _steps(s, n: int) -> list[tuple[float, float]]:
    """(maintained, largest band speed x dt) of ``n`` steps."""
    out = []
    for _ in range(n):
        dt = s.max_stable_dt()
        s.step(dt)
        out.append((s.step_stats["maintained"], s.max_speed() * dt))
    return out


def test_maintenance_runs_once_the_band_may_have_moved_the_travel():
    """At travel 0 every step maintains. At 0.05 d a step maintains exactly when its travel
    bound (summed largest speed x dt since the last maintenance) reaches 0.05 d; in between the
    bound covers every band particle's displacement, and the floor's velocities still follow
    the grid every step."""
    every = _steps(_pool(0.0), 4)
    assert all(m == 1.0 for m, _ in every)
    s = _pool(0.05)
    s.step(s.max_stable_dt())
    seen = []
    x0 = s.particles.x.numpy()[: s.n].copy()
    for _ in range(12):
        v_before = s.layer.host()[1]
        s.step(s.max_stable_dt())
        travel, due = s.step_stats["travel"], s.step_stats["maintained"] == 1.0
        assert due == (travel >= 0.05 * D)
        x = s.particles.x.numpy()[: s.n]
        if len(x) == len(x0):
            assert np.max(np.linalg.norm(x - x0, axis=1)) <= travel * (1 + 1e-5) + 1e-7
        if due:
            x0 = x.copy()
        elif len(v_before) == s.layer.n:
            assert not np.array_equal(v_before, s.layer.host()[1])  # the floor follows the grid
        seen.append(due)
    assert any(seen) and not all(seen)


def test_resume_between_maintenances_is_bitwise():
    a = _pool(0.05)
    _steps(a, 3)
    ck = a.checkpoint()
    assert ck["maintenance_travel"][0] > 0.0
    _steps(a, 4)
    c = _pool(0.05)
    c.restore(ck)
    _steps(c, 4)
    np.testing.assert_array_equal(a.state()["position"], c.state()["position"])
    np.testing.assert_array_equal(a.state()["velocity"], c.state()["velocity"])
    np.testing.assert_array_equal(a.layer.host()[1], c.layer.host()[1])
