"""Radius neighbour graphs for the network, from embrun's own cell grid.

``radius_graph(queries, points, radius)``: every pair (i, j) with ``|points[j] - queries[i]| <
radius``, found by :class:`embrun.neighbors.CellGrid` (cells of the radius, the 9 trimmed rows
of :func:`~embrun.neighbors.support_row_range`) in two gather kernels: count per query, then
fill from the counts' prefix sum. Edges come sorted by query and, within a query, in cell order
(deterministic). The edge arrays are Warp arrays handed to PyTorch without a copy
(``wp.to_torch``); the same function gives the graph of one frame (queries = points) and the
graph between two frames (FlowNet3D's flow embedding: queries at t, points at t - 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from embrun.launch import launch
from embrun.neighbors import CellGrid, GridInfo, cell_coord, support_row_range


@wp.kernel
def _count(start: int, queries: wp.array(dtype=wp.vec3), grid: GridInfo, points: wp.array(dtype=wp.vec3),
           radius: float, counts: wp.array(dtype=wp.int64)):
    # neighbours of query i within the radius (points sorted by cell)
    i = wp.tid() + start
    x = queries[i]
    c = cell_coord(x, grid)
    n = wp.int64(0)
    for row in range(9):
        slots = support_row_range(x, c, row, grid, radius)
        for k in range(slots[0], slots[1]):
            d = points[k] - x
            if wp.dot(d, d) < radius * radius:
                n += wp.int64(1)
    counts[i] = n


@wp.kernel
def _fill(start: int, queries: wp.array(dtype=wp.vec3), grid: GridInfo, points: wp.array(dtype=wp.vec3),
          order: wp.array(dtype=wp.int32), radius: float, offsets: wp.array(dtype=wp.int64),
          sources: wp.array(dtype=wp.int64), edge_offset: wp.array(dtype=wp.vec3)):
    # the same walk as _count, writing each neighbour's original index and its offset from the
    # query at the query's offset
    i = wp.tid() + start
    x = queries[i]
    c = cell_coord(x, grid)
    n = offsets[i]
    for row in range(9):
        slots = support_row_range(x, c, row, grid, radius)
        for k in range(slots[0], slots[1]):
            d = points[k] - x
            if wp.dot(d, d) < radius * radius:
                sources[n] = wp.int64(order[k])
                edge_offset[n] = d
                n += wp.int64(1)


@dataclass
class Graph:
    """Edges ``target[e] <- source[e]`` (int64 tensors, sorted by target) between ``n_targets``
    query points and ``n_sources`` points, each edge's offset source - target (float32), and
    ``starts``: target i's edges are ``starts[i]:starts[i + 1]``."""

    target: torch.Tensor
    source: torch.Tensor
    offset: torch.Tensor
    n_targets: int
    n_sources: int
    radius: float
    starts: torch.Tensor

    def blocks(self, targets: int) -> list[tuple[int, int, int, int]]:
        """(first target, end target, first edge, end edge) of consecutive blocks of ``targets``
        targets (their edges are consecutive: edges are sorted by target)."""
        ends = list(range(0, self.n_targets, max(1, targets))) + [self.n_targets]
        edge = self.starts[ends].tolist()
        return [(ends[k], ends[k + 1], edge[k], edge[k + 1]) for k in range(len(ends) - 1)]


def radius_graph(queries: np.ndarray, points: np.ndarray, radius: float) -> Graph:
    """Every pair of a query point and a point nearer than ``radius`` (see the module's notes)."""
    q = np.ascontiguousarray(queries, dtype=np.float32).reshape(-1, 3)
    p = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    if len(q) == 0 or len(p) == 0:
        empty = torch.zeros(0, dtype=torch.int64)
        starts = torch.zeros(len(q) + 1, dtype=torch.int64)
        return Graph(empty, empty, torch.zeros(0, 3), len(q), len(p), radius, starts)
    both = np.concatenate([q, p])
    lo, hi = both.min(0) - radius, both.max(0) + radius
    grid = CellGrid(lo, hi, radius, len(p), "cpu")
    src = wp.array(p, dtype=wp.vec3, device="cpu")
    grid.build(src, len(p))
    ordered = wp.empty_like(src)
    grid.reorder(src, into=[ordered])
    wq = wp.array(q, dtype=wp.vec3, device="cpu")
    counts = wp.zeros(len(q), dtype=wp.int64, device="cpu")
    launch(_count, len(q), [wq, grid.info, ordered, float(radius), counts], "cpu", gather=True)
    per_query = wp.to_torch(counts)
    starts = torch.zeros(len(q) + 1, dtype=torch.int64)
    torch.cumsum(per_query, 0, out=starts[1:])
    n = int(starts[-1])
    sources = wp.empty(n, dtype=wp.int64, device="cpu")
    offset = wp.empty(n, dtype=wp.vec3, device="cpu")
    launch(_fill, len(q), [wq, grid.info, ordered, grid.order, float(radius), wp.from_torch(starts[:-1]), sources,
                           offset], "cpu", gather=True)
    target = torch.repeat_interleave(torch.arange(len(q), dtype=torch.int64), per_query, output_size=n)
    return Graph(target, wp.to_torch(sources), wp.to_torch(offset), len(q), len(p), float(radius), starts)
