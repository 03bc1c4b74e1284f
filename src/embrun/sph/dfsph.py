"""Divergence-free SPH (Bender & Koschier 2015, 2017).

Per step: neighbour search; density and the alpha factors; the divergence-free
solve (Drho/Dt = 0) on the current velocities; non-pressure forces and the
predicted velocity; the constant-density solve (rho* = rho0); positions. The solves
are steps over given state (:mod:`embrun.sph.dfsph_solve`); this solver runs them
over all its particles.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.solver import register
from embrun.sph.dfsph_solve import DFSPHScratch, SolveSettings, alpha_factor, dfsph_solve
from embrun.sph.particles import SPHSolverBase

#: below this many neighbours the divergence estimate is unreliable (free surface); skip them
_MIN_DIVERGENCE_NEIGHBOURS = 20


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
