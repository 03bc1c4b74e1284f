"""The liquid level set on cell centres, from the particles, and the cell flags (the solids'
level set comes from :mod:`embrun.grid.solids`).

Liquid: Zhu & Bridson (2005) "Animating sand as a fluid": phi(x) = |x - xbar| - r
with xbar the kernel-weighted mean of the particles within R, k(s) = max(0, 1 - s^2)^3.
With R = 2 spacings and r = 0.6 spacings a flat lattice surface lands on phi = 0
where the particles' volume ends, and phi is about -r inside. Cells holding a
particle always get phi < 0 (liquid; see :func:`zhu_bridson_phi`). The sums are
gathered in the particle-to-grid pass (:mod:`embrun.grid.transfer`), which leaves out
the particles deep in the liquid: phi is exact on the cells without particles and their
neighbours, and only negative (<= -0.01 h) on the cells whose neighbours all hold some.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.grid.mac import AIR, FLUID, SOLID, MACGrid
from embrun.launch import launch

#: Zhu-Bridson kernel radius and surface offset, in particle spacings
KERNEL_RADIUS = 2.0
SURFACE_OFFSET = 0.6
#: liquid level set of a cell holding particles is at most -OCCUPIED_DEPTH * h (just liquid:
#: the level-set volume stays that of the kernel; the pressure solve's ghost-fluid surface
#: stays at least half a cell from such a cell's centre, see embrun.grid.pressure.THETA_MIN)
OCCUPIED_DEPTH = wp.constant(0.01)


@wp.func
def zhu_bridson_weight(s2: float) -> float:
    """k(s) = max(0, 1 - s^2)^3 of the squared normalised distance s^2."""
    a = wp.max(1.0 - s2, 0.0)
    return a * a * a


@wp.func
def zhu_bridson_phi(p: wp.vec3, weighted_x: wp.vec3, wsum: float, offset: float, h: float) -> float:
    """phi(p) = |p - xbar| - r from the kernel sums at p, clamped to h (h without particles).

    The caller makes every cell that holds a particle liquid whatever the kernel says:
    where the particles in the kernel are unevenly spread (next to walls, where the kernel
    is cut off, and wherever FLIP bunches them) |x - xbar| exceeds r and phi turns positive
    inside the liquid. Such a cell would be AIR, a pressure-free hole inside the liquid
    that sucks the liquid around it in (a sink), so that particles piled up in it.
    """
    val = h
    if wsum > 0.0:
        val = wp.min(wp.length(p - weighted_x / wsum) - offset, h)
    return val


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


def mark(grid: MACGrid) -> None:
    """Cell flags from the liquid and solid level sets (every cell)."""
    launch(mark_cells, grid.num_cells, [grid.phi, grid.solid_phi, grid.flags], grid.device, gather=True)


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
