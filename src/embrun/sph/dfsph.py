"""Divergence-free SPH (Bender & Koschier 2015, 2017).

Per step: neighbour search; density and the alpha factors; the divergence-free
solve (Drho/Dt = 0) on the current velocities; non-pressure forces and the
predicted velocity; the constant-density solve (rho* = rho0); positions.

Both solves are Jacobi iterations on a stiffness kappa_i (= p_i / rho_i^2) with

    kappa_i += d_i rho0 / (dt^2 (|sum_j m_j grad W_ij + sum_b psi_b grad W_ib|^2
                                 + sum_j m_i m_j |grad W_ij|^2))
    v_i     -= dt (dkappa_i gb_i + sum_j m_j (dkappa_i + dkappa_j) grad W_ij)

where d_i is the predicted relative density error (dt Drho/Dt / rho0, plus
rho_i / rho0 - 1 for the constant-density solve). The accumulated kappa is kept
non-negative (no tension: a projected Jacobi step) and carried to the next step
as the warm start (Bender & Koschier 2017, Sec. 4.3). Boundary particles mirror
the fluid particle's pressure (Akinci 2012).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.backend import launch_gather
from embrun.solver import register
from embrun.sph.boundary import BOUNDARY_PRESSURE_WEIGHT
from embrun.sph.fluid_neighbours import NeighbourList, mass_grad, neighbour
from embrun.sph.particles import SPHSolverBase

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


@wp.struct
class SolveState:
    """What the Jacobi kernels of one solve read: velocities, densities, neighbours, step."""

    v: wp.array(dtype=wp.vec3)
    rho: wp.array(dtype=float)
    gb: wp.array(dtype=wp.vec3)
    nl: NeighbourList
    total_count: wp.array(dtype=wp.int32)
    dt: float
    rho0: float
    with_density: int  # 1: constant-density solve, 0: divergence-free solve
    min_neighbours: int  # particles with fewer (fluid + boundary) neighbours are left out


@wp.func
def predicted_error(st: SolveState, i: int) -> float:
    """Predicted relative density error of particle i after dt: dt (Drho/Dt) / rho0 from the
    continuity equation (boundary at rest), plus rho_i / rho0 - 1 for the density solve."""
    vi = st.v[i]
    s = wp.dot(st.gb[i], vi)
    for k in range(st.nl.count[i]):
        s += wp.dot(mass_grad(st.nl, i, k), vi - st.v[neighbour(st.nl, i, k)])
    d = st.dt * s / st.rho0
    if st.with_density != 0:
        d += st.rho[i] / st.rho0 - 1.0
    return d


@wp.kernel
def _stiffness_update(
    start: int,
    st: SolveState,
    factor: wp.array(dtype=float),
    omega: float,
    kappa: wp.array(dtype=float),
    dkappa: wp.array(dtype=float),
    err: wp.array(dtype=float),
):
    # DFSPH Jacobi step: kappa_i += max(d_i, 0) rho0 factor_i / dt^2
    i = wp.tid() + start
    d = predicted_error(st, i)
    k_old = kappa[i]
    k_new = k_old
    e = wp.float32(0.0)
    if st.total_count[i] >= st.min_neighbours:
        w = wp.float32(1.0)
        if st.total_count[i] > st.nl.count[i]:  # relaxed next to solids (see DFSPH.omega)
            w = omega
        k_new = k_old + w * wp.max(d, 0.0) * st.rho0 * factor[i] / (st.dt * st.dt)
        e = wp.max(d, 0.0)
    kappa[i] = k_new
    dkappa[i] = k_new - k_old
    err[i] = e


@wp.kernel
def _warm_start(start: int, st: SolveState, decay: float, kappa: wp.array(dtype=float)):
    # DFSPH warm start (Bender & Koschier 2017, Sec. 4.3): a damped share of last step's
    # stiffness where the particle is predicted to compress, none elsewhere
    i = wp.tid() + start
    k = wp.float32(0.0)
    if st.total_count[i] >= st.min_neighbours and predicted_error(st, i) > 0.0:
        k = decay * kappa[i]
    kappa[i] = k


@wp.kernel
def _apply_stiffness(
    start: int,
    v: wp.array(dtype=wp.vec3),
    gb: wp.array(dtype=wp.vec3),
    nl: NeighbourList,
    dkappa: wp.array(dtype=float),
    dt: float,
):
    # pressure acceleration -grad p / rho, symmetric form with kappa = p / rho^2
    i = wp.tid() + start
    ki = dkappa[i]
    a = BOUNDARY_PRESSURE_WEIGHT * ki * gb[i]
    for k in range(nl.count[i]):
        a += (ki + dkappa[neighbour(nl, i, k)]) * mass_grad(nl, i, k)
    v[i] = v[i] - dt * a


@register
class DFSPH(SPHSolverBase):
    name = "dfsph"

    def __init__(self, scene, device, timer=None) -> None:
        super().__init__(scene, device, timer)
        n = self.n
        self.kappa = wp.zeros(n, dtype=float, device=device)
        self.kappa_v = wp.zeros(n, dtype=float, device=device)
        self.carried["kappa"] = self.kappa
        self.carried["kappa_v"] = self.kappa_v
        self.factor = wp.zeros(n, dtype=float, device=device)
        self.dkappa = wp.zeros(n, dtype=float, device=device)
        #: Jacobi relaxation of the stiffness update of particles next to solids. With the
        #: mirrored boundary pressure the plain (1.0) iteration injects energy there; 0.5 keeps a
        #: tank at rest (tested). Particles away from solids take the plain iteration.
        self.omega = 0.5
        #: warm starts: this share of last step's stiffness starts each solve (0 disables it)
        self.warm = 0.5
        self.warm_divergence = 0.5

    def _apply(self, dkappa: wp.array, dt: float) -> None:
        nb = self.nbrs
        launch_gather(
            _apply_stiffness,
            self.n,
            [self.v, self.gb, nb.view, dkappa, float(dt)],
            self.device,
        )

    def _solve(self, kappa: wp.array, dt: float, with_density: int, tol: float, min_nb: int,
               min_iterations: int, warm: float) -> int:
        """Warm start with ``warm`` x last step's kappa, then iterate until the mean error <= tol."""
        cfg = self.scene.solver
        nb = self.nbrs
        st = SolveState()
        st.v, st.rho, st.gb, st.nl, st.total_count = self.v, self.rho, self.gb, nb.view, nb.total
        st.dt, st.rho0, st.with_density, st.min_neighbours = float(dt), self.rho0, with_density, min_nb
        if warm > 0.0:
            launch_gather(_warm_start, self.n, [st, warm, kappa], self.device)
            self._apply(kappa, dt)
        else:
            kappa.zero_()
        iterations = 0
        inputs = [st, self.factor, self.omega, kappa, self.dkappa, self.scratch]
        while True:
            launch_gather(_stiffness_update, self.n, inputs, self.device)
            self.last_error = self.mean(self.scratch)
            converged = self.last_error <= tol and iterations >= min_iterations
            if converged or iterations >= cfg.max_iterations:
                break
            self._apply(self.dkappa, dt)
            iterations += 1
        # the last update of kappa was not applied to the velocities: undo it
        launch_gather(_undo_increment, self.n, [kappa, self.dkappa], self.device)
        return iterations

    def step(self, dt: float) -> None:
        cfg = self.scene.solver
        stats: dict[str, float] = {}
        with self.timer.phase("neighbour search"):
            self.find_neighbours()
        with self.timer.phase("density & alpha"):
            self.add_boundary()
            launch_gather(
                _alpha_factor,
                self.n,
                [self.nbrs.grad_sum, self.gb, self.nbrs.grad_sq, self.factor],
                self.device,
            )
        if cfg.divergence_solve:
            with self.timer.phase("divergence solve"):
                # at least one iteration, as SPlisHSPlasH
                stats["divergence_iterations"] = self._solve(
                    self.kappa_v, dt, 0, cfg.max_divergence_error, _MIN_DIVERGENCE_NEIGHBOURS, 1,
                    self.warm_divergence
                )
                stats["divergence_error"] = self.last_error
        with self.timer.phase("non-pressure forces"):
            self.compute_non_pressure()
            self.kick(dt)
        with self.timer.phase("pressure solve"):
            stats["pressure_iterations"] = self._solve(self.kappa, dt, 1, cfg.max_density_error, 0,
                                                      cfg.min_iterations, self.warm)
            stats["density_error"] = self.last_error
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
