"""FLIP's steps over the state they are given, as warp.sim's integrators and SPlisHSPlasH's
time-step classes: a solver composes them on its own particles and grid, nothing is copied.

State, passed to every step:
  - the particles: a :class:`embrun.particles.ParticleSet` with ``c`` (APIC affine
    matrices) registered; the steps read ``x, v, c, id`` and ``n`` (how many are live), and
    :func:`sort_by_cell` sorts it with its ``reorder``
  - the grid: a :class:`embrun.grid.mac.MACGrid` (face velocities now and after P2G, cell
    flags, liquid and solid level sets, solid velocities)
  - the particles binned by cell (a :class:`embrun.neighbors.CellGrid` on the grid's cells)
  - the work lists: the band (a NodeList of the nodes near particles) and the fluid nodes (an
    ActiveList of the nodes owning a face next to a fluid cell), both made by :func:`rasterize`
  - the solids (:class:`embrun.grid.solids.Solids`) and dt
Scratch, made once per grid layout and refused on another (``MACGrid.check_layout``):
:class:`~embrun.grid.transfer.ParticleToGrid`, :class:`~embrun.grid.extrapolate.Extrapolator`,
:class:`~embrun.grid.pressure.PressureSolver` (which also keeps the last pressure, the next
solve's warm start) and :class:`~embrun.grid.density.DensityCorrection`; made once per grid:
:class:`SolidBoundary` and the lists' own :class:`~embrun.grid.active.Band` and
:class:`~embrun.grid.active.FluidNodes` (a list indexes one grid's nodes).

One FLIP step (:meth:`embrun.grid.flip.FLIPLiquid.step`) in this order:
  1. ``solids.update(t)``; :func:`rasterize` (sort by cell, band, P2G with the liquid level
     set, cell flags, fluid nodes); ``extrapolator.run(grid, wet, from_flags=False,
     layers=P2G_LAYERS)`` (faces of fluid cells that got no weight); ``grid.save_old()``
  2. ``pressure.build(grid)``; ``density.solve(grid, cells, pressure, n0)``
  3. reseeding (:class:`embrun.grid.reseed.Reseeder`)
  4. ``grid.apply_forces(gravity, dt, wall_viscosity, wet)``; ``pressure.project(grid, wet,
     warm, build=False)``
  5. ``extrapolator.run(grid, band, valid_nodes=wet)``; ``solid_boundary.enforce(grid,
     solids, band)``
  6. ``density.shift(grid, pressure, wet, iterations)``; ``solids.update(t + dt)``;
     :func:`embrun.grid.advect.transfer_and_advect_particles`
"""

from __future__ import annotations

from embrun.grid import levelset
from embrun.grid.active import Band, FluidNodes, SolidNodes
from embrun.grid.mac import MACGrid
from embrun.grid.transfer import ParticleToGrid


def sort_by_cell(particles, cells) -> None:
    """Bin the particles in ``cells`` (row order) and sort them by cell: every carried
    attribute goes into its back buffer, which then becomes the front (no copy back; APIC's
    affine matrices are carried only with APIC, outside it they stay zero)."""
    cells.build(particles.x, particles.n)
    particles.reorder(cells)


def rasterize(particles, grid: MACGrid, cells, band: Band, fluid_nodes: FluidNodes, p2g: ParticleToGrid,
              extrapolator, apic: bool, spacing: float):
    """The particles onto the grid: sorted and binned in ``cells``, the band of nodes near
    them, P2G with the liquid level set in one pass (the weighted faces marked in the
    ``extrapolator``'s valid flags), the cell flags from the level sets, and the fluid
    nodes. ``spacing`` is the particles' seeding distance (the level set's kernel radius and
    surface offset scale with it). Returns the work lists (band, fluid nodes)."""
    sort_by_cell(particles, cells)
    nodes = band.build(cells)
    # off the band the grid is empty: zero velocities, no valid faces, no liquid
    p2g.run(particles, grid, cells, nodes, apic, levelset.KERNEL_RADIUS * spacing, levelset.SURFACE_OFFSET * spacing,
            extrapolator.valid, extrapolator.node_valid)
    levelset.mark(grid)
    return nodes, fluid_nodes.build(nodes)


class SolidBoundary:
    """Free slip on the solid faces after the extrapolation: the solid's normal velocity
    (:meth:`MACGrid.enforce_solid`). With static solids on all the nodes owning a solid face,
    listed from the grid's flags at the first call (their solids never change; off the band
    those faces hold the zero velocity P2G left and get the static solid's zero again, which
    costs less than finding the band's solid faces each step); with moving ones on the whole
    band. One per grid."""

    def __init__(self) -> None:
        self.solid_nodes: SolidNodes | None = None

    def enforce(self, grid: MACGrid, solids, band) -> None:
        """Free slip on the solid faces of ``grid`` (``solids`` its Solids, ``band`` the band)."""
        if solids.moving:
            grid.enforce_solid(band)
            return
        if self.solid_nodes is None:
            self.solid_nodes = SolidNodes(grid)
            self.solid_nodes.build()
        elif self.solid_nodes.grid is not grid:
            raise ValueError("SolidBoundary: the static solid faces were listed on another grid")
        grid.enforce_solid(self.solid_nodes.nodes)
