"""The scene section of the FLIP solver: a pydantic model, no Warp.

Registered in :mod:`embrun.solvers`; the solver is :mod:`embrun.grid.flip`.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import Field, model_validator

from embrun.schema import PositiveFloat, SolverSettings, longest_axis


class FLIPSolver(SolverSettings):
    type: Literal["flip"] = "flip"
    #: the grid's solids follow the obstacles' rigid motion
    moving_obstacles: ClassVar[bool] = True

    #: grid cell size in metres; or give ``resolution`` (cells along the longest axis)
    cell_size: PositiveFloat | None = None
    resolution: Annotated[int, Field(ge=4, le=1024)] | None = None
    transfer: Literal["pic", "flip", "blend", "apic"] = "blend"
    flip_ratio: Annotated[float, Field(ge=0, le=1)] = 0.97
    particles_per_cell: Annotated[int, Field(ge=1, le=64)] = 8
    #: CFL number in cells per step
    cfl: PositiveFloat = 1.5
    max_dt: PositiveFloat = 0.01
    pressure_tolerance: PositiveFloat = 1e-3
    preconditioner: Literal["multigrid", "jacobi"] = "multigrid"
    max_cg_iterations: Annotated[int, Field(ge=1)] = 500
    reseed: bool = True

    @model_validator(mode="after")
    def _one_resolution(self) -> FLIPSolver:
        if (self.cell_size is None) == (self.resolution is None):
            raise ValueError("give exactly one of cell_size or resolution")
        return self

    def cell_size_in(self, domain) -> float:
        """The cell size in metres: ``cell_size``, or the longest domain axis / ``resolution``."""
        if self.cell_size is not None:
            return float(self.cell_size)
        return float(longest_axis(domain) / self.resolution)

    def particle_spacing(self, domain) -> float:
        """Distance between seeded particles: particles_per_cell of them fill a cell."""
        return self.cell_size_in(domain) / self.particles_per_cell ** (1.0 / 3.0)

    def spacing(self, domain) -> float:
        return self.cell_size_in(domain)

    def output_radius(self, domain) -> float:
        return 0.5 * self.particle_spacing(domain)
