"""Particle-density correction of a FLIP step (position-based, as in Kugelstadt et al. 2019,
"Implicit density projection for volume conserving liquids").

Solve A Phi = h^2 (n / n0 - 1) with the pressure operator (n the particles in a cell, n0
the seeding count; at the free surface only the over-full share), in a few loose MGPCG
iterations per step: -grad Phi on the liquid faces is a particle shift that takes over-full
cells back to n0. The shift is sampled once at the particle's start and added to its
advected position (:func:`embrun.grid.advect.transfer_and_advect_particles`), at most
MAX_CELLS cells: as a velocity Phi / dt along the RK2 path instead, over-full cells kept
losing particles to the reseeding's cap.

:class:`DensityCorrection` holds the potential and the shift's face arrays for one grid
layout; the grid, the particles' cell binning and the pressure solver are given to each call.
"""

from __future__ import annotations

import warp as wp

from embrun.grid.mac import MACGrid
from embrun.grid.pressure import PressureSolver

#: CG tolerance and iterations per step
TOLERANCE = 0.1
ITERATIONS = 4
#: largest density shift of a particle in one step, in cells
MAX_CELLS = 0.5


class DensityCorrection:
    """The density potential Phi (cells) and the shift -grad Phi (faces) on grids of
    ``grid``'s layout."""

    def __init__(self, grid: MACGrid) -> None:
        self.layout = grid.layout
        dev = grid.device
        #: the potential Phi of the last :meth:`solve`
        self.potential = wp.zeros(grid.num_cells, dtype=float, device=dev)
        #: the shift's face arrays (see :meth:`shift`)
        self.faces = [wp.zeros(n, dtype=float, device=dev) for n in grid.face_counts]

    def solve(self, grid: MACGrid, cells, pressure: PressureSolver, particles_per_cell: int) -> int:
        """Phi of the particles binned in ``cells`` (a CellGrid on the grid's cells), with the
        operator ``pressure`` last built from ``grid`` (its :attr:`~PressureSolver.pressure`
        is overwritten); returns the CG iterations (0: no correction this step)."""
        grid.check_layout(self.layout, "DensityCorrection")
        iterations, _ = pressure.density_potential(grid, cells.cell_start, cells.cell_end, particles_per_cell,
                                                   TOLERANCE, ITERATIONS)
        wp.copy(self.potential, pressure.pressure)
        return iterations

    def shift(self, grid: MACGrid, pressure: PressureSolver, nodes, iterations: int):
        """The particle shift -grad Phi on the liquid faces of ``nodes`` (ghost fluid at the
        surface, as the projection) and its largest length in metres: (faces, max_shift),
        max_shift 0 (the faces unread) after a solve of ``iterations`` 0."""
        if iterations <= 0:
            return self.faces, 0.0
        for a in range(3):
            self.faces[a].zero_()
        pressure.subtract_gradient(grid, self.potential, 1.0, self.faces, nodes)
        return self.faces, MAX_CELLS * grid.h
