"""Chamfer distance between point sets, by nearest neighbours on a uniform grid hash: the
measure of the splash benchmark (upsampled splash against a finer run's) and of the
correspondence (displaced low-resolution particles against the high-resolution liquid).

The target points are sorted into cubic cells (:class:`embrun.neighbors.CellGrid`); each
query point searches the shells of cells around its own, nearest first, and stops once no
unsearched cell can hold a nearer point (a gather kernel: exact and deterministic).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.neighbors import CellGrid, GridInfo, cell_coord, cell_index


@wp.kernel
def _nearest(start: int, queries: wp.array(dtype=wp.vec3), cells: GridInfo, points: wp.array(dtype=wp.vec3),
             max_ring: int, out: wp.array(dtype=float), nearest: wp.array(dtype=int)):
    # nearest target point by shells of cells around the query's cell
    i = wp.tid() + start
    x = queries[i]
    c = cell_coord(x, cells)
    cell = 1.0 / cells.inv_cell_size
    best = wp.float32(1.0e30)
    slot = wp.int32(-1)
    ring = wp.int32(0)
    while ring <= max_ring:
        # every point outside the shells searched so far is at least (ring - 1) cells away
        reach = float(ring - 1) * cell
        if ring > 0 and best <= reach * reach:
            break
        for dz in range(-ring, ring + 1):
            for dy in range(-ring, ring + 1):
                for dx in range(-ring, ring + 1):
                    on_shell = wp.max(wp.abs(dx), wp.max(wp.abs(dy), wp.abs(dz))) == ring
                    cc = wp.vec3i(c[0] + dx, c[1] + dy, c[2] + dz)
                    inside = (cc[0] >= 0 and cc[1] >= 0 and cc[2] >= 0 and cc[0] < cells.dims[0]
                              and cc[1] < cells.dims[1] and cc[2] < cells.dims[2])
                    if on_shell and inside:
                        t = cell_index(cc, cells)
                        for k in range(cells.cell_start[t], cells.cell_end[t]):
                            d = points[k] - x
                            dd = wp.dot(d, d)
                            if dd < best:
                                best = dd
                                slot = k
        ring += 1
    out[i] = wp.sqrt(best)
    nearest[i] = slot


def nearest(queries: np.ndarray, points: np.ndarray, device: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """For each query point, the distance to the nearest of ``points`` (float64) and that
    point's index (int64; -1 when ``points`` is empty). Of equally near points, the first in
    cell order."""
    q = np.ascontiguousarray(queries, dtype=np.float32).reshape(-1, 3)
    p = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    if len(q) == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    if len(p) == 0:
        return np.full(len(q), np.inf), np.full(len(q), -1, dtype=np.int64)
    lo, hi = p.min(0), p.max(0)
    extent = float(np.max(hi - lo))
    # cells of about 2 points each on average over the box of the targets
    cell = max(extent / max(1.0, (len(p) / 2.0) ** (1.0 / 3.0)), 1e-6 * max(extent, 1.0), 1e-9)
    grid = CellGrid(lo - cell, hi + cell, cell, len(p), device)
    src = wp.array(p, dtype=wp.vec3, device=device)
    grid.build(src, len(p))
    ordered = wp.empty_like(src)
    grid.reorder(src, into=[ordered])
    out = wp.empty(len(q), dtype=float, device=device)
    slots = wp.empty(len(q), dtype=int, device=device)
    launch(_nearest, len(q), [wp.array(q, dtype=wp.vec3, device=device), grid.info, ordered, int(max(grid.dims)) + 1,
                             out, slots], device, gather=True)
    order = grid.order.numpy()[: len(p)].astype(np.int64)
    return out.numpy().astype(np.float64), order[slots.numpy()]


def nearest_distances(queries: np.ndarray, points: np.ndarray, device: str = "cpu") -> np.ndarray:
    """For each query point, the distance to the nearest of ``points`` (float64)."""
    return nearest(queries, points, device)[0]


def chamfer(a: np.ndarray, b: np.ndarray, device: str = "cpu") -> float:
    """Symmetric Chamfer distance of two non-empty point sets: the mean nearest-neighbour
    distance from a to b plus that from b to a, halved (metres)."""
    if len(a) == 0 or len(b) == 0:
        raise ValueError("the Chamfer distance needs two non-empty point sets")
    return 0.5 * (float(nearest_distances(a, b, device).mean()) + float(nearest_distances(b, a, device).mean()))
