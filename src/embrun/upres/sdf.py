"""A frame's liquid as a signed distance field on a given grid (negative inside).

1. Zhu & Bridson (2005), as the FLIP level set (:mod:`embrun.grid.levelset`, its kernel and
   constants): phi(x) = |x - xbar| - r, xbar the kernel-weighted mean of the particles
   within R = 2 spacings, r = 0.6 spacings, the spacing being the particle diameter. Gathered
   per cell over the particles sorted by cell (:class:`embrun.neighbors.CellGrid`); a
   cell holding a particle is liquid whatever the kernel says (next to walls the kernel is
   cut off and xbar moves inwards), and phi is clamped to one cell outside.
2. Redistancing: that phi is a distance only next to its zero crossing (deep inside it
   stays about -r). The cells with a 6-neighbour of the other sign keep their value; every
   other cell gets the distance to them by Jacobi iterations of the Godunov upwind
   discretisation of the eikonal equation |grad phi| = 1, its sign kept (gather kernels,
   ping-pong buffers: deterministic), out to ``reach`` cells: |phi| is clamped there (a
   sweep moves the distance one cell on, so the sweeps needed grow with the reach, not
   with the grid).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.grid.levelset import (
    KERNEL_RADIUS,
    OCCUPIED_DEPTH,
    SURFACE_OFFSET,
    zhu_bridson_phi,
    zhu_bridson_weight,
)
from embrun.launch import launch
from embrun.neighbors import CellGrid, GridInfo, cell_coord, support_row_range
from embrun.upres.grid import CellGrid3, cell_of, flat_index, sample_field

#: |phi| of the cells to redistance before their first update, in cells
FAR = 1.0e6
#: how far from the interface phi is a distance (beyond: clamped), in cells
REACH = 16.0


@wp.kernel
def _zhu_bridson_cells(start: int, cells: GridInfo, pos: wp.array(dtype=wp.vec3), origin: wp.vec3, h: float,
                       dims: wp.vec3i, radius: float, offset: float, phi: wp.array(dtype=float)):
    # Zhu-Bridson liquid level set at one cell centre, gathered over the particles within R
    t = wp.tid() + start
    c3 = cell_of(t, dims)
    x = origin + h * (wp.vec3(float(c3[0]), float(c3[1]), float(c3[2])) + wp.vec3(0.5))
    c = cell_coord(x, cells)
    inv_r2 = 1.0 / (radius * radius)
    wsum = wp.float32(0.0)
    wx = wp.vec3(0.0)
    occupied = wp.int32(0)
    for row in range(9):
        slots = support_row_range(x, c, row, cells, radius)
        k = slots[0]
        while k < slots[1]:
            p = pos[k]
            d = p - x
            w = zhu_bridson_weight(wp.dot(d, d) * inv_r2)
            wsum += w
            wx += w * p
            if wp.max(wp.abs(d[0]), wp.max(wp.abs(d[1]), wp.abs(d[2]))) <= 0.5 * h:
                occupied = 1
            k += 1
    # clamped to one cell (as the FLIP level set): a cell the kernel misses is just outside
    val = zhu_bridson_phi(x, wx, wsum, offset, h)
    if occupied != 0:  # a cell holding a particle is liquid, as in the FLIP level set
        val = wp.min(val, -OCCUPIED_DEPTH * h)
    phi[t] = val


@wp.func
def _side_min(phi: wp.array(dtype=float), c: wp.vec3i, axis: int, dims: wp.vec3i) -> float:
    """The smaller |phi| of the two neighbours of cell c along ``axis`` (inside the grid)."""
    m = float(FAR * 1.0e3)
    e = wp.vec3i(wp.where(axis == 0, 1, 0), wp.where(axis == 1, 1, 0), wp.where(axis == 2, 1, 0))
    if c[axis] > 0:
        lo = c - e
        m = wp.min(m, wp.abs(phi[flat_index(lo[0], lo[1], lo[2], dims)]))
    if c[axis] < dims[axis] - 1:
        hi = c + e
        m = wp.min(m, wp.abs(phi[flat_index(hi[0], hi[1], hi[2], dims)]))
    return m


@wp.func
def godunov_distance(a: float, b: float, c: float) -> float:
    """The solution d (in cells) of the Godunov upwind eikonal update from the smallest
    neighbour distances a <= b <= c along the three axes."""
    d = a + 1.0
    if d > b:
        s = a + b
        d = 0.5 * (s + wp.sqrt(wp.max(2.0 - (a - b) * (a - b), 0.0)))
        if d > c:
            s3 = a + b + c
            q = s3 * s3 - 3.0 * (a * a + b * b + c * c - 1.0)
            d = (s3 + wp.sqrt(wp.max(q, 0.0))) / 3.0
    return d


@wp.kernel
def _eikonal_jacobi(start: int, phi: wp.array(dtype=float), fixed: wp.array(dtype=wp.int8), dims: wp.vec3i,
                    h: float, out: wp.array(dtype=float)):
    # Godunov upwind update of |grad phi| = 1 (one Jacobi sweep), sign kept
    t = wp.tid() + start
    v = phi[t]
    if fixed[t] != 0:
        out[t] = v
        return
    c = cell_of(t, dims)
    a = _side_min(phi, c, 0, dims) / h
    b = _side_min(phi, c, 1, dims) / h
    e = _side_min(phi, c, 2, dims) / h
    lo = wp.min(a, wp.min(b, e))
    hi = wp.max(a, wp.max(b, e))
    mid = a + b + e - lo - hi
    d = wp.min(godunov_distance(lo, mid, hi) * h, wp.abs(v))
    out[t] = wp.where(v < 0.0, -d, d)


def interface_cells(phi: np.ndarray) -> np.ndarray:
    """Cells (of a (nz, ny, nx) field) with a 6-neighbour on the other side of phi = 0."""
    inside = phi < 0
    mark = np.zeros_like(inside)
    for axis in range(3):
        n = inside.shape[axis]
        a = inside.take(range(n - 1), axis)
        b = inside.take(range(1, n), axis)
        cross = a != b
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, n - 1), slice(1, n)
        mark[tuple(lo)] |= cross
        mark[tuple(hi)] |= cross
    return mark


def redistance(phi: np.ndarray, grid: CellGrid3, reach: float = REACH, device: str = "cpu") -> np.ndarray:
    """phi (any shape of ``grid.num_cells``) made a signed distance away from its zero
    crossing, clamped to ``reach`` cells (module notes); a float32 field of the same shape."""
    shape = phi.shape
    field = np.asarray(phi, dtype=np.float32).reshape(grid.shape)
    fixed = interface_cells(field)
    cap = float(reach) * grid.h
    start = np.where(fixed, field, np.where(field < 0, -FAR * grid.h, FAR * grid.h)).astype(np.float32)
    if not fixed.any():
        return np.clip(start, -cap, cap).reshape(shape)
    a = wp.array(start.ravel(), dtype=float, device=device)
    b = wp.empty_like(a)
    f = wp.array(fixed.ravel().astype(np.int8), dtype=wp.int8, device=device)
    dims = wp.vec3i(*grid.dims)
    # a distance d is reached after at most sqrt(3) d sweeps (a path along the axes)
    sweeps = int(np.ceil(np.sqrt(3.0) * reach)) + 1
    done = 0
    while done < sweeps:
        # a fixed number of sweeps between checks: the result does not depend on when it stops
        for _ in range(4):
            launch(_eikonal_jacobi, grid.num_cells, [a, f, dims, float(grid.h), b], device, gather=True)
            a, b = b, a
        done += 4
        if np.array_equal(a.numpy(), b.numpy()):
            break
    return np.clip(a.numpy(), -cap, cap).reshape(shape)


def mirrored(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, reach: float) -> np.ndarray:
    """``points`` with their mirror images across each wall of the box lo..hi that they are
    within ``reach`` of (across two or three walls at edges and corners)."""
    out = np.asarray(points, dtype=np.float64)
    for axis in range(3):
        images = [out]
        for wall in (lo[axis], hi[axis]):
            near = out[np.abs(out[:, axis] - wall) < reach]
            image = near.copy()
            image[:, axis] = 2.0 * wall - near[:, axis]
            images.append(image)
        out = np.concatenate(images)
    return out


def surface_points(phi: np.ndarray, grid: CellGrid3) -> np.ndarray:
    """The liquid's surface sampled where phi = 0 crosses the segments between neighbouring
    cell centres (linear between them), (N, 3) float64: a sampling of the surface at the
    grid's resolution, whatever the particles' spacing."""
    c = grid.centres()
    points = []
    for axis in range(3):
        n = phi.shape[axis]
        a, b = phi.take(range(n - 1), axis), phi.take(range(1, n), axis)
        ca, cb = c.take(range(n - 1), axis), c.take(range(1, n), axis)
        cross = (a < 0) != (b < 0)
        t = (a[cross] / (a[cross] - b[cross]))[:, None]
        points.append(ca[cross] + t * (cb[cross] - ca[cross]))
    return np.concatenate(points).astype(np.float64)


def liquid_sdf(positions: np.ndarray, particle_radius: float, grid: CellGrid3, reach: float = REACH,
               walls: tuple[np.ndarray, np.ndarray] | None = None, device: str = "cpu") -> np.ndarray:
    """The liquid's signed distance (m) on ``grid``'s cell centres, (nz, ny, nx) float32,
    clamped to ``reach`` cells, from particles of radius ``particle_radius`` (module notes).
    ``walls`` (lo, hi): the run's domain; the particles near its walls are mirrored across
    them, so that liquid against a wall has no surface there (the kernel is not cut off).
    No particles: +reach everywhere."""
    spacing = 2.0 * float(particle_radius)
    radius = KERNEL_RADIUS * spacing
    n = len(positions)
    if n == 0:
        return np.full(grid.shape, reach * grid.h, dtype=np.float32)
    pts = np.asarray(positions)
    if walls is not None:
        pts = mirrored(pts, np.asarray(walls[0], dtype=np.float64), np.asarray(walls[1], dtype=np.float64), radius)
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    n = len(pts)
    lo, hi = pts.min(0) - radius, pts.max(0) + radius
    cells = CellGrid(lo, hi, radius, n, device)
    src = wp.array(pts, dtype=wp.vec3, device=device)
    cells.build(src, n)
    sorted_pos = wp.empty_like(src)
    cells.reorder(src, into=[sorted_pos])
    phi = wp.empty(grid.num_cells, dtype=float, device=device)
    launch(_zhu_bridson_cells, grid.num_cells,
           [cells.info, sorted_pos, wp.vec3(*grid.origin), float(grid.h), wp.vec3i(*grid.dims), float(radius),
            float(SURFACE_OFFSET * spacing), phi], device, gather=True)
    return redistance(phi.numpy().reshape(grid.shape), grid, reach, device)


def distance_outside(points: np.ndarray, phi: np.ndarray, grid: CellGrid3, device: str = "cpu") -> np.ndarray:
    """How far each point lies outside the liquid of the SDF ``phi`` on ``grid`` (m; 0 inside
    it): phi sampled trilinearly there, negative values set to 0. Unlike a distance to the
    nearest particle it has no sampling floor: a point inside the liquid is at 0 however
    sparse the particles that made it."""
    return np.maximum(sample_field(phi, grid, points, device).astype(np.float64), 0.0)
