"""Level sets on cell centres: the liquid from particles, the solids from the scene.

Liquid: Zhu & Bridson (2005) "Animating sand as a fluid": phi(x) = |x - xbar| - r
with xbar the kernel-weighted mean of the particles within R, k(s) = max(0, 1 - s^2)^3.
With R = 2 spacings and r = 0.6 spacings a flat lattice surface lands on phi = 0
where the particles' volume ends, and phi is about -r inside. Cells holding a
particle always get phi < 0 (liquid; see :func:`liquid_phi`).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.backend import launch_gather
from embrun.grid.mac import AIR, FLUID, SOLID, Grid, MACGrid, cell_center, inside, unflat
from embrun.neighbors import GridInfo, cell_index

#: Zhu-Bridson kernel radius and surface offset, in particle spacings
KERNEL_RADIUS = 2.0
SURFACE_OFFSET = 0.6
#: liquid level set of a cell holding particles is at most -OCCUPIED_DEPTH * h
OCCUPIED_DEPTH = wp.constant(0.01)


@wp.kernel
def liquid_phi(
    start: int,
    x: wp.array(dtype=wp.vec3),
    cells: GridInfo,
    g: Grid,
    radius: float,
    offset: float,
    phi: wp.array(dtype=float),
):
    """Zhu-Bridson level set at cell t, gathering particles of the 27 cells around it.

    A cell that holds a particle is liquid whatever the kernel says: where the particles
    in the kernel are unevenly spread (next to walls, where the kernel is cut off, and
    wherever FLIP bunches them) |x - xbar| exceeds r and phi turns positive inside the
    liquid. Such a cell would be AIR, a pressure-free hole inside the liquid that sucks
    the liquid around it in (a sink), so that particles piled up in it without bound.
    """
    t = wp.tid() + start
    c = unflat(t, g.dims)
    p = cell_center(g, c)
    wsum = wp.float32(0.0)
    xbar = wp.vec3(0.0)
    for dk in range(-1, 2):
        for dj in range(-1, 2):
            for di in range(-1, 2):
                cc = c + wp.vec3i(di, dj, dk)
                if inside(cc, g.dims):
                    ci = cell_index(cc, cells)
                    for q in range(cells.cell_start[ci], cells.cell_end[ci]):
                        s2 = wp.length_sq(x[q] - p) / (radius * radius)
                        if s2 < 1.0:
                            w = (1.0 - s2) * (1.0 - s2) * (1.0 - s2)
                            wsum += w
                            xbar += w * x[q]
    val = g.h
    if wsum > 0.0:
        val = wp.min(wp.length(p - xbar / wsum) - offset, g.h)
    if cells.cell_end[t] > cells.cell_start[t]:
        val = wp.min(val, -OCCUPIED_DEPTH * g.h)
    phi[t] = val


@wp.kernel
def mark_cells(
    start: int, phi: wp.array(dtype=float), solid_phi: wp.array(dtype=float), flags: wp.array(dtype=wp.int32)
):
    t = wp.tid() + start
    if solid_phi[t] < 0.0:
        flags[t] = SOLID
    elif phi[t] < 0.0:
        flags[t] = FLUID
    else:
        flags[t] = AIR


def solid_level_set(scene, grid: MACGrid) -> None:
    """Fill ``grid.solid_phi`` with the scene's obstacles and (with walls) the domain walls."""
    from embrun.geometry.sdf import combined_solid_sdf

    sdf = combined_solid_sdf(scene, grid.origin, grid.h, grid.dims, grid.device)  # [i, j, k]
    a = np.asarray(sdf.numpy(), dtype=np.float32).transpose(2, 1, 0).ravel()  # x fastest
    grid.solid_phi.assign(np.ascontiguousarray(a))


def build_liquid(grid: MACGrid, x: wp.array, cells, spacing: float) -> None:
    """Liquid level set from the binned particles, then the cell flags."""
    launch_gather(
        liquid_phi,
        grid.num_cells,
        [x, cells.info, grid.info, KERNEL_RADIUS * spacing, SURFACE_OFFSET * spacing, grid.phi],
        grid.device,
    )
    launch_gather(mark_cells, grid.num_cells, [grid.phi, grid.solid_phi, grid.flags], grid.device)


def _refine(a: np.ndarray, axis: int) -> np.ndarray:
    """Linear interpolation of cell-centred values to the two half-cell centres of each cell."""
    lo = np.concatenate([a.take([0], axis), a.take(range(a.shape[axis] - 1), axis)], axis)
    hi = np.concatenate([a.take(range(1, a.shape[axis]), axis), a.take([-1], axis)], axis)
    return np.stack([0.75 * a + 0.25 * lo, 0.75 * a + 0.25 * hi], axis + 1).reshape(
        a.shape[:axis] + (2 * a.shape[axis],) + a.shape[axis + 1 :]
    )


def liquid_volume(grid: MACGrid) -> float:
    """Volume (m^3) where the trilinear liquid level set is negative, on 2^3 samples per cell."""
    nx, ny, nz = grid.dims
    phi = grid.phi.numpy().astype(np.float64).reshape(nz, ny, nx)
    solid = (grid.solid_phi.numpy() < 0).reshape(nz, ny, nx)
    for axis in range(3):
        phi = _refine(phi, axis)
        solid = np.repeat(solid, 2, axis)
    return float(np.count_nonzero((phi < 0) & ~solid) * (0.5 * grid.h) ** 3)
