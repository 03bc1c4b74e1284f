"""The scene section of the hybrid narrow-band solver: a pydantic model, no Warp.

Registered in :mod:`embrun.solvers`; the solver is :mod:`embrun.hybrid.solver`. Lengths
given in particle diameters (``band_width``) or as a factor of it (``coarse_factor``).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from embrun.schema import PositiveFloat
from embrun.sph.config import DFSPHSettings


def fills(extent, cell: float) -> bool:
    """Whether cells of ``cell`` fill every side of ``extent`` a whole number of times."""
    return all(abs(e / cell - round(e / cell)) < 1e-6 * e / cell for e in extent)


class HybridSolver(DFSPHSettings):
    type: Literal["hybrid"] = "hybrid"
    #: the band's width W in particle diameters: particles within W of the surface are SPH
    #: particles; at least the kernel support plus one diameter
    band_width: PositiveFloat = 4.0
    #: the coarse grid's cell size in particle diameters (at least 2)
    coarse_factor: Annotated[float, Field(ge=2, le=16)] = 4.0
    #: pressure tolerance of the coarse grid's projection (relative residual)
    grid_tolerance: PositiveFloat = 1e-4
    #: correct the total liquid volume (band + grid) back to its start value through the grid's
    #: projection (embrun.hybrid.volume); off by default: the feedback changes the bulk's motion
    #: (a drop's crown) more than it gains over the drift of a few seconds
    volume_correction: bool = False
    #: share of the grid's velocity blended into band particles below the band (W .. W + H
    #: deep, growing with depth); 0 leaves them their own: the coarse grid's velocity is a
    #: mean over cells of coarse_factor diameters, and blending it in damped a drop's crown
    velocity_blend: Annotated[float, Field(ge=0, le=1)] = 0.0
    #: write the fictitious particles too (with a ``kind`` attribute: band / fictitious)
    write_fictitious: bool = False
    divergence_solve: bool = False
    #: band maintenance (absorbing, seeding, the fictitious floor's drop and fill) runs once
    #: the band's fastest particle may have moved this many diameters since the last one
    #: (0: every step); the velocity blend and the floor's velocities follow the grid every step
    maintenance_travel: Annotated[float, Field(ge=0)] = 0.0
    #: how the band's motion reaches the coarse grid: "velocity" (P2G of the band particles'
    #: velocities with the floor's), or "floor_reaction" (the horizontal faces as "velocity"; the
    #: vertical faces take the fictitious floor's velocities alone plus the band's vertical
    #: pressure push on the floor as momentum, and the band-covered faces no gravity, the band's
    #: weight coming through the push: the band meets the bulk's inertia, so a drop no longer
    #: drags the grid's column down with it). Experimental
    band_to_grid: Literal["velocity", "floor_reaction"] = "velocity"

    @model_validator(mode="after")
    def _band_holds_support(self) -> HybridSolver:
        support = 0.5 * self.support_factor  # in diameters
        if self.band_width < support + 1.0:
            raise ValueError(
                f"band_width {self.band_width:g} diameters is narrower than the kernel support "
                f"({support:g} diameters) plus one diameter: give at least {support + 1.0:g}")
        if self.divergence_solve:
            raise ValueError("divergence_solve: the hybrid band runs the constant-density solve only")
        return self

    def band_depth(self) -> float:
        """W in metres."""
        return self.band_width * 2.0 * self.particle_radius

    def fitting_coarse_factors(self, extent) -> list[float]:
        """The coarse factors in 2 .. 16 whose cells fill every side of a domain of ``extent``
        (m, per axis) a whole number of times, finest first."""
        d = 2.0 * self.particle_radius
        shortest = float(min(extent))
        cells = (shortest / k for k in range(1, int(shortest / (2.0 * d)) + 1))
        return sorted(c / d for c in cells if 2.0 <= c / d <= 16.0 and fills(extent, c))

    def coarse_cell(self) -> float:
        """The coarse grid's cell size in metres."""
        return self.coarse_factor * 2.0 * self.particle_radius
