"""Weakly compressible SPH (Becker & Teschner 2007) with Tait's equation of state.

p_i = max(k ((rho_i / rho0)^gamma - 1), 0), k = rho0 c^2 / gamma, with the speed of
sound c = 10 sqrt(2 g H_fluid) unless the scene gives the stiffness. Pressure
acceleration in the symmetric form -sum_j m_j (p_i/rho_i^2 + p_j/rho_j^2) grad W_ij,
boundary particles mirroring p_i (Akinci 2012). Monaghan's artificial viscosity alpha
(``artificial_viscosity``) joins the Laplacian viscosity as nu = alpha c h / 10. Symplectic
Euler; the time step obeys the acoustic limit cfl * 2r / c as well as the CFL condition.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from embrun.launch.flags import REASSOCIATE
from embrun.param_groups import flatten_groups
from embrun.sph.fluid_neighbours import FluidNeighbours, list_sum_pressure
from embrun.sph.kernel_params import NeighbourLists
from embrun.sph.particles import SPHSolverBase
from embrun.sph.steps import Span, SPHFields, SPHParams, launch_span

wp.set_module_options({"cpu_compiler_flags": REASSOCIATE})


@wp.kernel
def _tait_pressure(
    start: int,
    rho: wp.array(dtype=float),
    rho0: float,
    stiffness: float,
    gamma: float,
    p_over_rho2: wp.array(dtype=float),
):
    # Tait equation, clamped at zero (no tension)
    i = wp.tid() + start
    r = rho[i]
    p = wp.max(stiffness * (wp.pow(r / rho0, gamma) - 1.0), 0.0)
    p_over_rho2[i] = p / (r * r)


@wp.kernel
@flatten_groups
def _pressure_accel(
    start: int,
    gb: wp.array(dtype=wp.vec3),
    lists: NeighbourLists,
    p_over_rho2: wp.array(dtype=float),
    accel: wp.array(dtype=wp.vec3),
):
    # symmetric pressure acceleration -sum_j m_j (p_i/rho_i^2 + p_j/rho_j^2) grad W_ij
    i = wp.tid() + start
    accel[i] = accel[i] - list_sum_pressure(lists, p_over_rho2, gb, i)


def tait_pressure(span: Span, fields: SPHFields, params: SPHParams, stiffness: float, gamma: float,
                  p_over_rho2: wp.array, device: str) -> None:
    """p / rho^2 of the span's particles from their density (Tait)."""
    launch_span(_tait_pressure, span, [fields.rho, params.rho0, stiffness, gamma, p_over_rho2], device)


def pressure_accel(span: Span, nbrs: FluidNeighbours, fields: SPHFields, p_over_rho2: wp.array,
                   device: str) -> None:
    """accel -= grad p / rho over the span (symmetric form, mirrored boundary pressure)."""
    launch_span(_pressure_accel, span, [fields.gb, *nbrs.args, p_over_rho2, fields.accel], device)


class WCSPH(SPHSolverBase):
    def __init__(self, scene, device, timer=None) -> None:
        super().__init__(scene, device, timer)
        cfg = scene.solver
        self.gamma = float(cfg.exponent)
        g = float(np.linalg.norm(scene.gravity))
        if cfg.stiffness is not None:
            self.stiffness = float(cfg.stiffness)
            self.sound_speed = math.sqrt(self.stiffness * self.gamma / self.rho0)
        else:
            self.sound_speed = 10.0 * math.sqrt(2.0 * max(g, 1e-6) * self.fluid_extent)
            self.stiffness = self.rho0 * self.sound_speed**2 / self.gamma
        # Monaghan's artificial viscosity as a Laplacian viscosity (3D: 2 (d + 2) = 10)
        self.nu += float(cfg.artificial_viscosity) * self.sound_speed * 0.5 * self.H / 10.0
        self.params.nu = self.nu
        self.p_over_rho2 = wp.zeros(self.n, dtype=float, device=device)

    def acoustic_dt(self) -> float:
        return self.scene.solver.cfl * self.spacing / self.sound_speed

    def step(self, dt: float) -> None:
        with self.timer.phase("neighbour search"):
            self.find_neighbours()
        with self.timer.phase("density"):
            self.add_boundary()
            tait_pressure(self.span, self.fields, self.params, self.stiffness, self.gamma, self.p_over_rho2,
                          self.device)
        with self.timer.phase("non-pressure forces"):
            self.compute_non_pressure()
            self.add_wall_pressure()
            self.add_surface_forces()
        with self.timer.phase("pressure forces"):
            pressure_accel(self.span, self.nbrs, self.fields, self.p_over_rho2, self.device)
        with self.timer.phase("integration"):
            self.kick(dt)
            self.drift(dt)
        self.time += dt
        avg, mx = self.density_excess_stats()
        self.step_stats = {"density_error": avg, "max_density_error": mx}

    def pressure_array(self) -> np.ndarray:
        rho = self.rho.numpy()[: self.n]
        return self.p_over_rho2.numpy()[: self.n] * rho * rho
