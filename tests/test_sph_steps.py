"""The SPH steps over given state (embrun.sph.steps, embrun.sph.dfsph): over all particles
they give the solver's step bitwise; over a span of particles the DFSPH density solve converges
on the span, leaves the others' velocities alone and lowers the span's density error."""


import numpy as np
import warp as wp

from embrun.scene import scene_from_dict
from embrun.solver import make_solver
from embrun.sph.dfsph import DFSPHScratch, SolveSettings, alpha_factor, dfsph_solve
from embrun.sph.kernels import w_numpy
from embrun.sph.steps import Span, SPHFields, add_boundary, drift_step, find_neighbours, kick_step

RADIUS = 0.01


def _block(kind: str = "dfsph"):
    """A 12^3-particle block floating in the middle of a closed box (walls out of reach)."""
    scene = scene_from_dict(
        {
            "domain": {"min": [0, 0, 0], "max": [0.44, 0.44, 0.44]},
            "fluids": [{"shape": "box", "min": [0.1, 0.1, 0.1], "max": [0.34, 0.34, 0.34]}],
            "material": {"viscosity": 0.01},
            "solver": {"type": kind, "particle_radius": RADIUS},
        },
        check_geometry=False,
    )
    return make_solver(scene, "cpu")


def _particles(s):
    """The particle set the steps take: the solver's own (its kappa and kappa_v registered)."""
    return s.particles


def test_full_range_steps_equal_the_solver_step_bitwise():
    """The DFSPH step composed from the free step functions, with their own scratch arrays,
    over all particles: positions, velocities and both stiffness fields equal the solver's."""
    a, b = _block(), _block()
    p, fields, scratch = _particles(b), SPHFields.allocate(b.n, "cpu"), DFSPHScratch.allocate(b.n, "cpu")
    span = Span.all(b.n)
    dt = 2.0e-3
    for _ in range(3):
        a.step(dt)
        find_neighbours(p, b.grid, b.nbrs, b.params, fields, with_divergence=True)
        add_boundary(p, b.boundary, b.nbrs, fields)
        alpha_factor(span, b.nbrs, fields, scratch, "cpu")
        solve = (p, span, b.nbrs, b.boundary, b.params, fields, scratch)
        dfsph_solve(*solve, b.kappa_v, dt, a.divergence_settings(), "cpu", with_non_pressure=True,
                    divergence=b.nbrs.divergence)
        kick_step(p, span, fields, dt, "cpu")
        dfsph_solve(*solve, b.kappa, dt, a.density_settings(), "cpu")
        drift_step(p, span, dt, b.lo, b.hi, "cpu")
    for name in ("x", "v", "kappa", "kappa_v"):
        np.testing.assert_array_equal(getattr(a, name).numpy(), getattr(b, name).numpy(), err_msg=name)
    np.testing.assert_array_equal(a.rho.numpy(), fields.rho.numpy())


def _density(x: np.ndarray, mass: float, H: float) -> np.ndarray:
    """Density summation over all particle pairs (NumPy, float64)."""
    r = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    return mass * w_numpy(r, H, "cubic").sum(axis=1)


def test_density_solve_on_a_span_holds_the_others_fixed():
    """A block compressed by 1 % per axis (~3 % too dense inside), at rest. The constant-density solve
    over the middle third of the particles (a slab between two held slabs, in cell order):
    converges to the tolerance on the span, keeps every held particle's velocity (bitwise) and
    stiffness (zero), and after the drift the span's mean density excess is under a quarter of
    what it was (not zero: the solve's prediction is linear in the displacement)."""
    s = _block()
    x0 = s.x.numpy()
    centre = x0.mean(axis=0)
    s.x.assign((centre + 0.99 * (x0 - centre)).astype(np.float32))
    s.find_neighbours()
    s.add_boundary()
    span = Span(s.n // 3, s.n // 3)
    p, scratch = _particles(s), DFSPHScratch.allocate(s.n, "cpu")
    alpha_factor(span, s.nbrs, s.fields, scratch, "cpu")
    v_before = s.v.numpy().copy()
    x_before = s.x.numpy().copy()
    excess_before = np.maximum(s.rho.numpy() / s.rho0 - 1.0, 0.0)[span.start:span.stop].mean()
    assert excess_before > 0.015

    tol, dt = 5.0e-4, 2.0e-3
    settings = SolveSettings(with_density=1, tol=tol, min_nb=0, min_iterations=2, max_iterations=200, warm=0.5)
    result = dfsph_solve(p, span, s.nbrs, s.boundary, s.params, s.fields, scratch, s.kappa, dt, settings, "cpu")

    assert result.error <= tol and result.iterations < settings.max_iterations
    v = s.v.numpy()
    held = np.r_[0:span.start, span.stop:s.n]
    np.testing.assert_array_equal(v[held], v_before[held])
    assert np.abs(v[span.start:span.stop]).max() > 0.0
    np.testing.assert_array_equal(s.kappa.numpy()[held], 0.0)
    drift_step(p, span, dt, s.lo, s.hi, "cpu")
    x = s.x.numpy()
    np.testing.assert_array_equal(x[held], x_before[held])
    excess_after = np.maximum(_density(x.astype(np.float64), s.particle_mass, s.H) / s.rho0 - 1.0, 0.0)
    assert excess_after[span.start:span.stop].mean() < 0.25 * excess_before


def test_span_launch_touches_only_its_particles():
    """kick over a span that starts past 0 changes exactly the span's velocities."""
    s = _block()
    s.accel.assign(np.tile(np.float32([1.0, 2.0, 3.0]), (s.n, 1)))
    span = Span(10, 25)
    kick_step(_particles(s), span, s.fields, 0.5, "cpu")
    v = s.v.numpy()
    want = np.zeros((s.n, 3), np.float32)
    want[10:35] = [0.5, 1.0, 1.5]
    np.testing.assert_array_equal(v, want)
    wp.synchronize()
