"""Divergence-free SPH (Bender & Koschier 2015, 2017).

Per step: neighbour search; density and the alpha factors; the divergence-free
solve (Drho/Dt = 0) on the current velocities; non-pressure forces (surface tension
among them, :mod:`embrun.sph.surface_tension`) and the predicted velocity; the
constant-density solve (rho* = rho0); positions.

Both solves are Jacobi iterations on a stiffness kappa_i (= p_i / rho_i^2) with

    kappa_i += d_i rho0 / (dt^2 (|sum_j m_j grad W_ij + sum_b psi_b grad W_ib|^2
                                 + sum_j m_i m_j |grad W_ij|^2))
    v_i     -= dt (dkappa_i gb_i + sum_j m_j (dkappa_i + dkappa_j) grad W_ij)

where d_i is the predicted relative density error (dt Drho/Dt / rho0, plus
rho_i / rho0 - 1 for the constant-density solve). The accumulated kappa is kept
non-negative (no tension: a projected Jacobi step) and carried to the next step
as the warm start (Bender & Koschier 2017, Sec. 4.3). Boundary particles mirror
the fluid particle's pressure (Akinci 2012).

The solves are steps over given state (:func:`alpha_factor`, :func:`dfsph_solve`; see
:mod:`embrun.sph.steps`), which the :class:`DFSPH` solver runs over all its particles.
Over a :class:`~embrun.sph.steps.Span` they iterate the span's particles only; the
others take part in the sums with their velocities held fixed and no stiffness of their
own (their dkappa is zero and their kappa never pushes): what the hybrid solver's
fictitious particles need.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from embrun.launch.flags import REASSOCIATE
from embrun.param_groups import flatten_groups
from embrun.sph.boundary import BOUNDARY_PRESSURE_WEIGHT, Boundary
from embrun.sph.fluid_neighbours import FluidNeighbours, list_sum_divergence, list_sum_pressure
from embrun.sph.forces import non_pressure
from embrun.sph.kernel_params import NeighbourLists, SolveState, Viscosity
from embrun.sph.particles import SPHSolverBase
from embrun.sph.steps import Span, SPHFields, SPHParams, launch_span, span_mean, viscosity_args

wp.set_module_options({"cpu_compiler_flags": REASSOCIATE})

#: below this many neighbours the divergence estimate is unreliable (free surface); skip them
_MIN_DIVERGENCE_NEIGHBOURS = 20


@wp.kernel
def _alpha_factor(
    start: int,
    grad_sum: wp.array(dtype=wp.vec3),
    gb: wp.array(dtype=wp.vec3),
    grad_sq: wp.array(dtype=float),
    factor: wp.array(dtype=float),
):
    # DFSPH factor alpha_i / rho_i: 1 / (|sum m grad W|^2 + sum m_i m_j |grad W|^2), the boundary
    # part of the first sum weighted as in the pressure force (mirrored boundary pressure)
    i = wp.tid() + start
    g = grad_sum[i] + gb[i]
    den = wp.dot(g, grad_sum[i] + BOUNDARY_PRESSURE_WEIGHT * gb[i]) + grad_sq[i]
    f = wp.float32(0.0)
    if den > 1.0e-12:
        f = 1.0 / den
    factor[i] = f


@wp.func
@flatten_groups
def predicted_error(
    vf: wp.array(dtype=float),
    rho: wp.array(dtype=float),
    gb: wp.array(dtype=wp.vec3),
    lists: NeighbourLists,
    i: int,
    dt: float,
    rho0: float,
    with_density: int,
) -> float:
    """Predicted relative density error of particle i after dt: dt (Drho/Dt) / rho0 from the
    continuity equation, plus rho_i / rho0 - 1 for the constant-density solve (with_density 1)."""
    d = dt * list_sum_divergence(lists, vf, gb, i) / rho0
    if with_density != 0:
        d += rho[i] / rho0 - 1.0
    return d


@wp.kernel
@flatten_groups
def _stiffness_update(
    start: int,
    s: SolveState,
    factor: wp.array(dtype=float),
    omega: float,
    kappa: wp.array(dtype=float),
    dkappa: wp.array(dtype=float),
    err: wp.array(dtype=float),
    with_non_pressure: int,
    xf: wp.array(dtype=float),
    visc: Viscosity,
    accel: wp.array(dtype=wp.vec3),
):
    # DFSPH Jacobi step: kappa_i += max(d_i, 0) rho0 factor_i / dt^2; the increment goes to
    # dkappa, max(d_i, 0) to err.
    i = wp.tid() + start
    k_old = kappa[i]
    k_new = k_old
    e = wp.float32(0.0)
    if s.total[i] >= s.min_nb:
        d = wp.max(predicted_error(s.vf, s.rho, s.gb, s.lists, i, s.dt, s.rho0, s.with_density), 0.0)
        w = wp.float32(1.0)
        if s.total[i] > s.lists.count[i]:  # relaxed next to solids (see SolveSettings.omega)
            w = omega
        k_new = k_old + w * d * s.rho0 * factor[i] / (s.dt * s.dt)
        e = d
    kappa[i] = k_new
    dkappa[i] = k_new - k_old
    err[i] = e
    # with_non_pressure 1: a divergence-solve check that may be the last one also computes the
    # non-pressure acceleration of the same velocities. If the solve stops here, that is the
    # acceleration the step needs next, and its pass over the lists runs while they are in cache.
    if with_non_pressure != 0:
        accel[i] = non_pressure(i, xf, s.vf, s.rho, s.lists, s.rho0, visc)


@wp.kernel
@flatten_groups
def _warm_start(start: int, s: SolveState, decay: float, kappa: wp.array(dtype=float)):
    # DFSPH warm start (Bender & Koschier 2017, Sec. 4.3): a damped share of last step's
    # stiffness where the particle is predicted to compress, none elsewhere
    i = wp.tid() + start
    k = wp.float32(0.0)
    if s.total[i] >= s.min_nb and kappa[i] > 0.0:
        if predicted_error(s.vf, s.rho, s.gb, s.lists, i, s.dt, s.rho0, s.with_density) > 0.0:
            k = decay * kappa[i]
    kappa[i] = k


@wp.kernel
def _warm_start_divergence(
    start: int,
    v: wp.array(dtype=wp.vec3),
    gb: wp.array(dtype=wp.vec3),
    divergence: wp.array(dtype=float),
    total: wp.array(dtype=wp.int32),
    min_nb: int,
    decay: float,
    kappa: wp.array(dtype=float),
):
    # _warm_start of the divergence-free solve, its predicted error dt Drho/Dt / rho0 taken from
    # the fluid divergence sum of the list build (plus the boundary part): no pass of its own.
    # Only the sign matters, and dt / rho0 > 0.
    i = wp.tid() + start
    k = wp.float32(0.0)
    if total[i] >= min_nb and kappa[i] > 0.0 and divergence[i] + wp.dot(gb[i], v[i]) > 0.0:
        k = decay * kappa[i]
    kappa[i] = k


@wp.kernel
@flatten_groups
def _apply_stiffness(
    start: int,
    v: wp.array(dtype=wp.vec3),
    gb: wp.array(dtype=wp.vec3),
    lists: NeighbourLists,
    dkappa: wp.array(dtype=float),
    dt: float,
):
    # pressure acceleration -grad p / rho, symmetric form with kappa = p / rho^2
    i = wp.tid() + start
    v[i] = v[i] - dt * list_sum_pressure(lists, dkappa, gb, i)


@dataclass(frozen=True)
class SolveSettings:
    """One DFSPH solve: which, its tolerance and iteration bounds, warm start and relaxation."""

    #: 1: constant-density solve (rho* = rho0); 0: divergence-free solve (Drho/Dt = 0)
    with_density: int
    #: mean predicted error (relative density) at which the solve stops
    tol: float
    #: particles with fewer fluid + boundary neighbours are left out (free surface)
    min_nb: int
    min_iterations: int
    max_iterations: int
    #: this share of last step's stiffness starts the solve (0: none)
    warm: float
    #: Jacobi relaxation of the stiffness update of particles next to solids. With the
    #: mirrored boundary pressure the plain (1.0) iteration injects energy there; 0.5 keeps a
    #: tank at rest (tested). Particles away from solids take the plain iteration.
    omega: float = 0.5


@dataclass
class SolveResult:
    iterations: int
    #: mean predicted error over the span at the last check
    error: float


@dataclass
class DFSPHScratch:
    """The solves' per-particle arrays: alpha factor and stiffness increment."""

    factor: wp.array
    dkappa: wp.array

    @classmethod
    def allocate(cls, n: int, device: str) -> DFSPHScratch:
        return cls(wp.zeros(n, dtype=float, device=device), wp.zeros(n, dtype=float, device=device))


def alpha_factor(span: Span, nbrs: FluidNeighbours, fields: SPHFields, scratch: DFSPHScratch, device: str) -> None:
    """DFSPH factor alpha_i / rho_i of the span's particles, from the list build's sums and gb."""
    launch_span(_alpha_factor, span, [nbrs.grad_sum, fields.gb, nbrs.grad_sq, scratch.factor], device)


def dfsph_solve(particles, span: Span, nbrs: FluidNeighbours, boundary: Boundary, params: SPHParams,
                fields: SPHFields, scratch: DFSPHScratch, kappa: wp.array, dt: float, settings: SolveSettings,
                device: str, with_non_pressure: bool = False, divergence: wp.array | None = None) -> SolveResult:
    """Warm start with ``settings.warm`` x last step's kappa, then Jacobi iterations on the
    span's velocities until the span's mean error <= tol (at least min_iterations, at most
    max_iterations). ``with_non_pressure``: every check that may end the solve also computes
    the non-pressure acceleration of the final velocities into fields.accel (one pass over
    the lists fewer). ``divergence``: the fluid velocity divergence of the current
    velocities, from the list build, for the warm start's prediction (divergence-free solve
    only). Needs ``alpha_factor`` of this step in scratch.factor; leaves the per-particle
    error of the last check in fields.err."""
    cfg = settings
    dkappa = scratch.dkappa
    partial = not span.covers(particles.n)
    if partial:  # particles outside the span: no stiffness increment, no push
        dkappa.zero_()
    state = SolveState.pack(vf=particles.vf, rho=fields.rho, gb=fields.gb, lists=nbrs.args, total=nbrs.total,
                            dt=float(dt), rho0=params.rho0, with_density=cfg.with_density, min_nb=cfg.min_nb)
    if cfg.warm > 0.0:
        if divergence is not None and cfg.with_density == 0:
            launch_span(_warm_start_divergence, span,
                        [particles.v, fields.gb, divergence, nbrs.total, cfg.min_nb, cfg.warm, kappa], device)
        else:
            launch_span(_warm_start, span, [*state, cfg.warm, kappa], device)
        push = kappa
        if partial:  # push with the span's kappa alone
            wp.copy(dkappa, kappa, dest_offset=span.start, src_offset=span.start, count=span.count)
            push = dkappa
        launch_span(_apply_stiffness, span, [particles.v, fields.gb, *nbrs.args, push, float(dt)], device)
    elif partial:
        kappa[span.start:span.stop].zero_()
    else:
        kappa.zero_()
    iterations = 0
    inputs = [*state, scratch.factor, cfg.omega, kappa, dkappa, fields.err]
    non_pressure_inputs = [particles.xf, *viscosity_args(boundary, params), fields.accel]
    while True:
        last_chance = with_non_pressure and iterations >= min(cfg.min_iterations, cfg.max_iterations)
        launch_span(_stiffness_update, span, [*inputs, int(last_chance), *non_pressure_inputs], device)
        error = span_mean(fields.err, span, fields.sum_out, device)
        converged = error <= cfg.tol and iterations >= cfg.min_iterations
        if converged or iterations >= cfg.max_iterations:
            break
        launch_span(_apply_stiffness, span, [particles.v, fields.gb, *nbrs.args, dkappa, float(dt)], device)
        iterations += 1
    # the last update of kappa was not applied to the velocities: undo it
    launch_span(_undo_increment, span, [kappa, dkappa], device)
    return SolveResult(iterations, error)


class DFSPH(SPHSolverBase):
    def __init__(self, scene, device, timer=None) -> None:
        super().__init__(scene, device, timer)
        n = self.n
        # the stiffnesses are the next step's warm start: they follow the particles' sort
        self.kappa = self.particles.register("kappa", float)
        self.kappa_v = self.particles.register("kappa_v", float)
        self.solve_scratch = DFSPHScratch.allocate(n, device)
        self.factor = self.solve_scratch.factor
        #: Jacobi relaxation of the stiffness update of particles next to solids (see
        #: SolveSettings.omega)
        self.omega = 0.5
        #: warm starts: this share of last step's stiffness starts each solve (0 disables it)
        self.warm = 0.5
        self.warm_divergence = 0.5

    def divergence_settings(self) -> SolveSettings:
        """The divergence-free solve: at least one iteration, as SPlisHSPlasH."""
        cfg = self.scene.solver
        return SolveSettings(0, cfg.max_divergence_error, _MIN_DIVERGENCE_NEIGHBOURS, 1, cfg.max_iterations,
                             self.warm_divergence, self.omega)

    def density_settings(self) -> SolveSettings:
        cfg = self.scene.solver
        return SolveSettings(1, cfg.max_density_error, 0, cfg.min_iterations, cfg.max_iterations, self.warm,
                             self.omega)

    def step(self, dt: float) -> None:
        cfg = self.scene.solver
        span = self.span
        stats: dict[str, float] = {}
        with self.timer.phase("neighbour search"):
            self.find_neighbours(with_divergence=cfg.divergence_solve)
        with self.timer.phase("density & alpha"):
            self.add_boundary()
            alpha_factor(span, self.nbrs, self.fields, self.solve_scratch, self.device)
        solve = (self, span, self.nbrs, self.boundary, self.params, self.fields, self.solve_scratch)
        if cfg.divergence_solve:
            with self.timer.phase("divergence solve"):
                result = dfsph_solve(*solve, self.kappa_v, dt, self.divergence_settings(), self.device,
                                     with_non_pressure=True, divergence=self.nbrs.divergence)
                stats["divergence_iterations"] = result.iterations
                stats["divergence_error"] = result.error
        with self.timer.phase("non-pressure forces"):
            if not cfg.divergence_solve:  # else the divergence solve's last check computed it
                self.compute_non_pressure()
            self.add_wall_pressure()
            self.add_surface_forces()
            self.kick(dt)
        with self.timer.phase("pressure solve"):
            result = dfsph_solve(*solve, self.kappa, dt, self.density_settings(), self.device)
            stats["pressure_iterations"] = result.iterations
            stats["density_error"] = result.error
            stats["max_density_error"] = float(np.max(self.scratch.numpy()[: self.n]))
        with self.timer.phase("integration"):
            self.drift(dt)
        self.time += dt
        self.step_stats = stats

    def pressure_array(self) -> np.ndarray:
        rho = self.rho.numpy()[: self.n]
        return self.kappa.numpy()[: self.n] * rho * rho


@wp.kernel
def _undo_increment(start: int, kappa: wp.array(dtype=float), dkappa: wp.array(dtype=float)):
    i = wp.tid() + start
    kappa[i] = kappa[i] - dkappa[i]
