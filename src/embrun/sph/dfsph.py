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

from embrun.launch import launch
from embrun.launch.flags import REASSOCIATE
from embrun.neighbors import GridInfo
from embrun.solver import register
from embrun.sph.boundary import BOUNDARY_PRESSURE_WEIGHT
from embrun.sph.fluid_neighbours import list_sum_divergence, list_sum_pressure
from embrun.sph.forces import non_pressure
from embrun.sph.particles import SPHSolverBase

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
def predicted_error(
    vf: wp.array(dtype=float),
    rho: wp.array(dtype=float),
    gb: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    index: wp.array(dtype=wp.int32),
    gx: wp.array(dtype=float),
    gy: wp.array(dtype=float),
    gz: wp.array(dtype=float),
    cap: int,
    i: int,
    dt: float,
    rho0: float,
    with_density: int,
) -> float:
    """Predicted relative density error of particle i after dt: dt (Drho/Dt) / rho0 from the
    continuity equation, plus rho_i / rho0 - 1 for the constant-density solve (with_density 1)."""
    d = dt * list_sum_divergence(count, index, gx, gy, gz, cap, vf, gb, i) / rho0
    if with_density != 0:
        d += rho[i] / rho0 - 1.0
    return d


# The solve kernels share their leading parameters (after ``start``): vf (the flat float view
# of the velocities), rho, gb, the lists (count, index, gx, gy, gz, cap), total (fluid +
# boundary neighbour count), dt, rho0, with_density (1: constant-density solve, 0:
# divergence-free solve) and min_nb (particles with fewer neighbours are left out).
# DFSPH._solve builds that argument list once.


@wp.kernel
def _stiffness_update(
    start: int,
    vf: wp.array(dtype=float),
    rho: wp.array(dtype=float),
    gb: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    index: wp.array(dtype=wp.int32),
    gx: wp.array(dtype=float),
    gy: wp.array(dtype=float),
    gz: wp.array(dtype=float),
    cap: int,
    total: wp.array(dtype=wp.int32),
    dt: float,
    rho0: float,
    with_density: int,
    min_nb: int,
    factor: wp.array(dtype=float),
    omega: float,
    kappa: wp.array(dtype=float),
    dkappa: wp.array(dtype=float),
    err: wp.array(dtype=float),
    with_non_pressure: int,
    xf: wp.array(dtype=float),
    bgrid: GridInfo,
    xb: wp.array(dtype=wp.vec3),
    psi: wp.array(dtype=float),
    nb: int,
    H: float,
    kind: int,
    nu: float,
    nu_b: float,
    gravity: wp.vec3,
    accel: wp.array(dtype=wp.vec3),
):
    # DFSPH Jacobi step: kappa_i += max(d_i, 0) rho0 factor_i / dt^2; the increment goes to
    # dkappa, max(d_i, 0) to err.
    i = wp.tid() + start
    k_old = kappa[i]
    k_new = k_old
    e = wp.float32(0.0)
    if total[i] >= min_nb:
        d = wp.max(predicted_error(vf, rho, gb, count, index, gx, gy, gz, cap, i, dt, rho0, with_density), 0.0)
        w = wp.float32(1.0)
        if total[i] > count[i]:  # relaxed next to solids (see DFSPH.omega)
            w = omega
        k_new = k_old + w * d * rho0 * factor[i] / (dt * dt)
        e = d
    kappa[i] = k_new
    dkappa[i] = k_new - k_old
    err[i] = e
    # with_non_pressure 1: a divergence-solve check that may be the last one also computes the
    # non-pressure acceleration of the same velocities. If the solve stops here, that is the
    # acceleration the step needs next, and its pass over the lists runs while they are in cache.
    if with_non_pressure != 0:
        accel[i] = non_pressure(i, xf, vf, rho, count, index, gx, gy, gz, cap, bgrid, xb, psi, nb, H, kind, rho0, nu,
                                nu_b, gravity)


@wp.kernel
def _warm_start(
    start: int,
    vf: wp.array(dtype=float),
    rho: wp.array(dtype=float),
    gb: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    index: wp.array(dtype=wp.int32),
    gx: wp.array(dtype=float),
    gy: wp.array(dtype=float),
    gz: wp.array(dtype=float),
    cap: int,
    total: wp.array(dtype=wp.int32),
    dt: float,
    rho0: float,
    with_density: int,
    min_nb: int,
    decay: float,
    kappa: wp.array(dtype=float),
):
    # DFSPH warm start (Bender & Koschier 2017, Sec. 4.3): a damped share of last step's
    # stiffness where the particle is predicted to compress, none elsewhere
    i = wp.tid() + start
    k = wp.float32(0.0)
    if total[i] >= min_nb and kappa[i] > 0.0:
        if predicted_error(vf, rho, gb, count, index, gx, gy, gz, cap, i, dt, rho0, with_density) > 0.0:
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
def _apply_stiffness(
    start: int,
    v: wp.array(dtype=wp.vec3),
    gb: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    index: wp.array(dtype=wp.int32),
    gx: wp.array(dtype=float),
    gy: wp.array(dtype=float),
    gz: wp.array(dtype=float),
    cap: int,
    dkappa: wp.array(dtype=float),
    dt: float,
):
    # pressure acceleration -grad p / rho, symmetric form with kappa = p / rho^2
    i = wp.tid() + start
    v[i] = v[i] - dt * list_sum_pressure(count, index, gx, gy, gz, cap, dkappa, gb, i)


@register
class DFSPH(SPHSolverBase):
    name = "dfsph"

    def __init__(self, scene, device, timer=None) -> None:
        super().__init__(scene, device, timer)
        n = self.n
        # the stiffnesses are the next step's warm start: they follow the particles' sort
        self.kappa = self.particles.register("kappa", float)
        self.kappa_v = self.particles.register("kappa_v", float)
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
        launch(
            _apply_stiffness,
            self.n,
            [self.v, self.gb, *nb.args, dkappa, float(dt)],
            self.device,
            gather=True,
        )

    def _solve(self, kappa: wp.array, dt: float, with_density: int, tol: float, min_nb: int,
               min_iterations: int, warm: float, with_non_pressure: bool = False,
               divergence: wp.array | None = None) -> int:
        """Warm start with ``warm`` x last step's kappa, then iterate until the mean error <= tol.
        ``with_non_pressure``: every check that may end the solve also computes the non-pressure
        acceleration of the final velocities into self.accel (one pass over the lists fewer).
        ``divergence``: the fluid velocity divergence of the current velocities, from the list
        build, for the warm start's prediction (divergence-free solve only)."""
        cfg = self.scene.solver
        nb = self.nbrs
        state = [self.vf, self.rho, self.gb, *nb.args, nb.total, float(dt), self.rho0, with_density, min_nb]
        if warm > 0.0:
            if divergence is not None and with_density == 0:
                launch(_warm_start_divergence, self.n,
                              [self.v, self.gb, divergence, nb.total, min_nb, warm, kappa], self.device, gather=True)
            else:
                launch(_warm_start, self.n, [*state, warm, kappa], self.device, gather=True)
            self._apply(kappa, dt)
        else:
            kappa.zero_()
        iterations = 0
        inputs = [*state, self.factor, self.omega, kappa, self.dkappa, self.scratch]
        non_pressure_inputs = [self.xf, *self.viscosity_args(), self.accel]
        while True:
            last_chance = with_non_pressure and iterations >= min(min_iterations, cfg.max_iterations)
            launch(
                _stiffness_update, self.n, [*inputs, int(last_chance), *non_pressure_inputs], self.device, gather=True
            )
            self.last_error = self.mean(self.scratch)
            converged = self.last_error <= tol and iterations >= min_iterations
            if converged or iterations >= cfg.max_iterations:
                break
            self._apply(self.dkappa, dt)
            iterations += 1
        # the last update of kappa was not applied to the velocities: undo it
        launch(_undo_increment, self.n, [kappa, self.dkappa], self.device, gather=True)
        return iterations

    def step(self, dt: float) -> None:
        cfg = self.scene.solver
        stats: dict[str, float] = {}
        with self.timer.phase("neighbour search"):
            self.find_neighbours(with_divergence=cfg.divergence_solve)
        with self.timer.phase("density & alpha"):
            self.add_boundary()
            launch(
                _alpha_factor,
                self.n,
                [self.nbrs.grad_sum, self.gb, self.nbrs.grad_sq, self.factor],
                self.device,
                gather=True,
            )
        if cfg.divergence_solve:
            with self.timer.phase("divergence solve"):
                # at least one iteration, as SPlisHSPlasH
                stats["divergence_iterations"] = self._solve(
                    self.kappa_v, dt, 0, cfg.max_divergence_error, _MIN_DIVERGENCE_NEIGHBOURS, 1,
                    self.warm_divergence, with_non_pressure=True, divergence=self.nbrs.divergence
                )
                stats["divergence_error"] = self.last_error
        with self.timer.phase("non-pressure forces"):
            if not cfg.divergence_solve:  # else the divergence solve's last check computed it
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
