"""The scene sections of the SPH solvers (WCSPH, DFSPH): pydantic models, no Warp.

Registered in :mod:`embrun.solvers`; the solvers are :mod:`embrun.sph.wcsph` and
:mod:`embrun.sph.dfsph`.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import Field, model_validator

from embrun.schema import PositiveFloat, SolverSettings


class SPHSettings(SolverSettings):
    has_surface_tension: ClassVar[bool] = True
    particle_radius: PositiveFloat = 0.01
    kernel: Literal["cubic", "wendland", "poly6", "spiky"] = "cubic"
    #: kernel support = support_factor x particle radius (SPlisHSPlasH uses 4)
    support_factor: Annotated[float, Field(gt=2, le=8)] = 4.0
    #: CFL factor lambda: dt = lambda * particle diameter / max speed
    cfl: Annotated[float, Field(gt=0, le=1)] = 0.4
    max_dt: PositiveFloat = 0.005
    min_dt: PositiveFloat = 1e-6
    #: the pressure a wall's particles take in the pressure force: "mirrored" p_b = p_i
    #: (Akinci 2012), or "hydrostatic" p_b = p_i + rho0 g.(x_b - x_i) along the wall, which
    #: keeps the hydrostatic pressure gradient next to side walls and lets a resting tank
    #: settle (see sph/wall_pressure.py; not yet the default: the results of every test and
    #: benchmark were measured with mirrored walls)
    wall_pressure: Literal["mirrored", "hydrostatic"] = "mirrored"

    @model_validator(mode="after")
    def _dt_order(self) -> SPHSettings:
        if self.min_dt > self.max_dt:
            raise ValueError(f"min_dt {self.min_dt} must not exceed max_dt {self.max_dt}")
        return self

    def spacing(self, domain) -> float:
        return 2.0 * self.particle_radius

    def output_radius(self, domain) -> float:
        return self.particle_radius


class WCSPHSolver(SPHSettings):
    type: Literal["wcsph"] = "wcsph"
    #: Tait stiffness k in Pa; None derives it from a speed of sound of 10x the
    #: largest expected speed (sqrt(2 g H))
    stiffness: PositiveFloat | None = None
    exponent: Annotated[float, Field(ge=1, le=10)] = 7.0
    #: Monaghan's artificial viscosity alpha, added to the Laplacian viscosity as
    #: nu = alpha c h / (2 (d + 2)) with the speed of sound c and h = H / 2: without it the
    #: explicit pressure's noise builds up (a resting tank at water's viscosity reached 5 m/s)
    artificial_viscosity: Annotated[float, Field(ge=0, le=1)] = 0.08


class DFSPHSettings(SPHSettings):
    """The DFSPH solves' tolerances and iteration bounds (shared by ``dfsph`` and the
    hybrid solver's particle band)."""

    #: average density error tolerance of the constant-density solve (0.05 %)
    max_density_error: PositiveFloat = 0.0005
    #: divergence error tolerance of the divergence-free solve (0.1 %), per second
    max_divergence_error: PositiveFloat = 0.001
    min_iterations: Annotated[int, Field(ge=0)] = 2
    max_iterations: Annotated[int, Field(ge=1)] = 100
    divergence_solve: bool = True


class DFSPHSolver(DFSPHSettings):
    type: Literal["dfsph"] = "dfsph"
