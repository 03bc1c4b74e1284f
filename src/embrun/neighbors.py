"""Uniform cell grid for neighbour search, with particles sorted by cell.

Shared by the SPH and FLIP solvers. The grid covers the box ``lo..hi`` with cubic
cells of ``cell_size`` (the kernel support, so all neighbours of a particle lie in
the 27 cells around its own). Positions outside the box are clamped into the
border cells, so every particle belongs to exactly one cell.

``build(positions, n)`` sorts the particles by their dense cell index
``c = ix + nx * (iy + ny * iz)`` (stably, so deterministically) and fills

- ``order``: sorted slot k -> original particle index (int32),
- ``cell_start[c]`` / ``cell_end[c]``: the half-open range of sorted slots of the
  particles in cell ``c``, for every cell (an empty cell has start == end == the
  start of the next cell), so the three cells ``ix-1..ix+1`` of a row are the single
  range ``cell_start[c(ix-1)] .. cell_end[c(ix+1)]``. In a dense grid cell c ends where
  cell c + 1 starts, so both are views of one array of ``num_cells + 1`` starts
  (``cell_end`` is ``cell_start`` one entry on), filled straight from the sorted keys:
  no per-cell counts, no prefix sum, no atomics (4 bytes per cell instead of 12, and no
  per-particle cell array).

The sort: on a GPU ``wp.utils.radix_sort_pairs``, the cell ranges then read off the
sorted keys. On the CPU a counting sort in one sequential pass (count per cell, prefix
sum, place), which leaves the starts behind itself: three passes over the particles
instead of the radix sort's eight. Both give the same order and ranges (tested).

Row order rather than Z-order: the neighbour loop then reads 9 contiguous rows
instead of 27 cells (a shorter scan over the candidates).

Cells of one support, not finer: the 9 trimmed rows scan about 4.9 times the support
ball (128 candidates for 28 neighbours on the dam break at t = 0.5 s). Cells of H / 2
(25 rows, each trimmed to the cells the ball's chord touches) halve that (68 candidates),
yet the fluid list build is slower: 18 short rows instead of 7 long ones, each with its
own range computation and mispredicted loop exit. Boxes of H / 4 along x only gain too
little for the heavier row function the boundary kernels would share
(benchmarks/DESIGN_MEASUREMENTS.md has the numbers).

``reorder(a, b, ...)`` permutes arrays in place into sorted order; afterwards
particle k of those arrays is the one in sorted slot k.

In kernels, take a :class:`GridInfo` (``CellGrid.info``) and loop over the 9 rows of
cells that a ball of radius H (at most the cell size) around a point x can reach with
:func:`support_row_range`::

    c = cell_coord(x, grid)
    for row in range(9):
        slots = support_row_range(x, c, row, grid, H)
        k = slots[0]
        while k < slots[1]:
            ...
            k += 1
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import warp as wp

from embrun.launch import launch


@wp.func
def nonneg(k: int) -> int:
    """k (known to the caller to be >= 0) in a form the compiler can prove >= 0. Warp wraps
    negative array indices Python-style, a few instructions per access that the compiler can
    drop only for indices it knows are non-negative; in the SPH list loops that was a third of
    their instructions."""
    return wp.max(k, 0)


@wp.struct
class GridInfo:
    origin: wp.vec3
    inv_cell_size: float
    dims: wp.vec3i
    cell_start: wp.array(dtype=wp.int32)
    cell_end: wp.array(dtype=wp.int32)


@wp.func
def cell_coord(p: wp.vec3, grid: GridInfo) -> wp.vec3i:
    """Integer cell of point ``p``, clamped into the grid."""
    q = (p - grid.origin) * grid.inv_cell_size
    ix = wp.clamp(int(wp.floor(q[0])), 0, grid.dims[0] - 1)
    iy = wp.clamp(int(wp.floor(q[1])), 0, grid.dims[1] - 1)
    iz = wp.clamp(int(wp.floor(q[2])), 0, grid.dims[2] - 1)
    return wp.vec3i(ix, iy, iz)


@wp.func
def cell_inside(c: wp.vec3i, grid: GridInfo) -> bool:
    return (
        c[0] >= 0
        and c[1] >= 0
        and c[2] >= 0
        and c[0] < grid.dims[0]
        and c[1] < grid.dims[1]
        and c[2] < grid.dims[2]
    )


@wp.func
def cell_index(c: wp.vec3i, grid: GridInfo) -> int:
    """Dense linear cell index ``ix + nx * (iy + ny * iz)``."""
    return c[0] + grid.dims[0] * (c[1] + grid.dims[1] * c[2])


@wp.func
def _gap(f: float, side: int) -> float:
    """Distance, in cells, from a point at fraction f of its cell to the neighbour cell on
    ``side`` (-1, 0, +1) along one axis (0 for its own cell)."""
    g = wp.float32(0.0)
    if side < 0:
        g = wp.max(f, 0.0)
    elif side > 0:
        g = wp.max(1.0 - f, 0.0)
    return g


@wp.func
def support_row_range(p: wp.vec3, c: wp.vec3i, row: int, grid: GridInfo, radius: float) -> wp.vec2i:
    """Sorted-slot range [start, end) of the row-th (0..8) row of cells (y, z offsets of -1..1
    around cell c, x from c - 1 to c + 1 clamped to the grid; empty outside the grid),
    trimmed to the cells that a ball of ``radius`` around p (p in cell c, radius <= cell
    size) can reach: a row whose y/z gap exceeds the radius is empty, and its first or last
    cell is dropped when the x gap to it does. On the SPH grid (cells of one support) this
    skips about a quarter of the candidate cells of the full 3 x 3 x 3 block."""
    cell = 1.0 / grid.inv_cell_size
    f = (p - grid.origin) * grid.inv_cell_size - wp.vec3(float(c[0]), float(c[1]), float(c[2]))
    oy = row % 3 - 1
    oz = row // 3 - 1
    y = c[1] + oy
    z = c[2] + oz
    r = wp.vec2i(0, 0)
    gy = _gap(f[1], oy) * cell
    gz = _gap(f[2], oz) * cell
    reach = radius * 1.0001  # a margin for rounding: never lose a pair at distance ~radius
    rem = reach * reach - gy * gy - gz * gz
    if rem > 0.0 and y >= 0 and z >= 0 and y < grid.dims[1] and z < grid.dims[2]:
        x0 = c[0]
        x1 = c[0]
        g_lo = f[0] * cell
        g_hi = (1.0 - f[0]) * cell
        if x0 > 0 and g_lo * g_lo < rem:
            x0 = x0 - 1
        if x1 < grid.dims[0] - 1 and g_hi * g_hi < rem:
            x1 = x1 + 1
        r = wp.vec2i(nonneg(grid.cell_start[cell_index(wp.vec3i(x0, y, z), grid)]),
                     grid.cell_end[cell_index(wp.vec3i(x1, y, z), grid)])
    return r


@wp.kernel
def _cell_keys(
    start: int,
    positions: wp.array(dtype=wp.vec3),
    grid: GridInfo,
    keys: wp.array(dtype=wp.int32),
    with_values: int,
    values: wp.array(dtype=wp.int32),
):
    # values (the identity, what the radix sort permutes) only for the radix sort
    i = wp.tid() + start
    keys[i] = cell_index(cell_coord(positions[i], grid), grid)
    if with_values != 0:
        values[i] = i


@wp.kernel
def _cell_starts(start: int, keys: wp.array(dtype=wp.int32), n: int, num_cells: int,
                 cell_start: wp.array(dtype=wp.int32)):
    # slot k (0..n) starts the cells after the previous slot's cell up to its own (slot n:
    # up to the end), so each entry is written by exactly one slot, without atomics
    k = wp.tid() + start
    first = 0
    if k > 0:
        first = keys[k - 1] + 1
    last = num_cells
    if k < n:
        last = keys[k]
    for c in range(first, last + 1):
        cell_start[c] = k


@wp.kernel
def _counting_sort(keys: wp.array(dtype=wp.int32), n: int, starts: wp.array(dtype=wp.int32),
                   order: wp.array(dtype=wp.int32)):
    # one thread (sequential, stable): cell c's count into starts[c + 2], an inclusive prefix
    # sum (starts[c + 1] = first slot of cell c), then each particle into the next slot of its
    # cell, which moves starts[c + 1] on to the end of cell c: starts[c] ends as cell c's start
    # (starts zeroed by the caller)
    m = starts.shape[0]
    for i in range(n):
        k = keys[i] + 2
        starts[k] = starts[k] + 1
    run = wp.int32(0)
    for c in range(m):
        run += starts[c]
        starts[c] = run
    for i in range(n):
        k = keys[i] + 1
        slot = starts[k]
        order[slot] = i
        starts[k] = slot + 1


@wp.kernel
def _gather(
    start: int,
    order: wp.array(dtype=wp.int32),
    src: wp.array(dtype=Any),
    dst: wp.array(dtype=Any),
):
    k = wp.tid() + start
    dst[k] = src[order[k]]


_GATHERS: dict[Any, Any] = {}


def gather_of(dtype: Any) -> Any:
    """The concrete ``_gather`` of one dtype: a generic kernel's launch resolves its types
    each time, a concrete one is packed directly."""
    k = _GATHERS.get(dtype)
    if k is None:
        arr = wp.array(dtype=dtype)
        k = _GATHERS[dtype] = wp.overload(_gather, {"start": int, "order": wp.array(dtype=wp.int32), "src": arr,
                                                    "dst": arr})
    return k


class CellGrid:
    """Cell grid over ``lo..hi`` for up to ``capacity`` particles (see module docs)."""

    def __init__(
        self,
        lo: Any,
        hi: Any,
        cell_size: float,
        capacity: int,
        device: str = "cpu",
    ) -> None:
        lo_a = np.asarray(lo, dtype=np.float64)
        hi_a = np.asarray(hi, dtype=np.float64)
        if cell_size <= 0 or np.any(hi_a <= lo_a):
            raise ValueError(f"CellGrid needs hi > lo and cell_size > 0 (got {lo}, {hi}, {cell_size})")
        self.device = device
        self.cell_size = float(cell_size)
        self.origin = tuple(float(v) for v in lo_a)
        self.dims = tuple(int(max(1, np.ceil((h - l) / cell_size))) for l, h in zip(lo_a, hi_a, strict=True))
        self.num_cells = self.dims[0] * self.dims[1] * self.dims[2]
        self.capacity = int(capacity)
        cap = max(1, self.capacity)
        self.keys = wp.zeros(2 * cap, dtype=wp.int32, device=device)
        self.values = wp.zeros(2 * cap, dtype=wp.int32, device=device)
        # num_cells + 1 starts; the ends are the same memory one entry on (in a dense grid
        # cell c ends where cell c + 1 starts); one more entry for the counting sort
        self._starts = wp.zeros(self.num_cells + 2, dtype=wp.int32, device=device)
        self.cell_start = self._starts[: self.num_cells]
        self.cell_end = self._starts[1 : self.num_cells + 1]
        #: the CPU counting sort (False: the radix sort, as on a GPU)
        self.counting_sort = device == "cpu"
        #: sorted slot -> original particle index (valid for the first ``n`` entries)
        self.order = self.values[:cap]
        self.n = 0
        self._scratch: dict[tuple[Any, int], wp.array] = {}
        info = GridInfo()
        info.origin = wp.vec3(*self.origin)
        info.inv_cell_size = 1.0 / self.cell_size
        info.dims = wp.vec3i(*self.dims)
        info.cell_start = self.cell_start
        info.cell_end = self.cell_end
        #: pass this to kernels that loop over neighbour cells
        self.info = info

    def build(self, positions: wp.array, n: int) -> None:
        """Sort particles ``0..n-1`` by cell and fill order, cell_start, cell_end."""
        if n > self.capacity:
            raise ValueError(f"CellGrid capacity {self.capacity} is smaller than {n} particles")
        self.n = n
        if n > 0:
            inputs = [positions, self.info, self.keys, int(not self.counting_sort), self.values]
            launch(_cell_keys, n, inputs, self.device, gather=True)
        if self.counting_sort:
            self._starts.zero_()
            launch(_counting_sort, 1, [self.keys, n, self._starts, self.values], self.device)
            return
        if n > 0:
            wp.utils.radix_sort_pairs(self.keys, self.values, n)
        # the sorted keys give the cell ranges directly (no counts, no prefix sum)
        launch(_cell_starts, n + 1, [self.keys, n, self.num_cells, self._starts], self.device, gather=True)

    def release_sort_buffers(self) -> None:
        """Free the sort and reorder buffers of a grid that is built once (static particles);
        its order, cell_start and cell_end stay valid, build() may not be called again."""
        self.keys = self.values = self.order = None
        self._scratch.clear()

    def reorder(self, *arrays: wp.array, into: Sequence[wp.array] | None = None) -> None:
        """Permute each array (first ``n`` entries) in place into sorted order, or, with
        ``into`` (one array per array), into those, the sources left as they were."""
        gather(self.order, self.n, arrays, self.device, into, self._scratch)


def gather(order: wp.array, n: int, arrays: Sequence[wp.array], device: str,
           into: Sequence[wp.array] | None = None, scratch: dict[tuple[Any, int], wp.array] | None = None) -> None:
    """dst[k] = src[order[k]] for k < n, for each array: into ``into`` (one array per array,
    the sources left as they were), or in place, through a scratch array per dtype and length
    (kept in ``scratch`` for the next call)."""
    if into is not None:
        for a, out in zip(arrays, into, strict=True):
            launch(gather_of(a.dtype), n, [order, a, out], device, gather=True)
        return
    scratch = {} if scratch is None else scratch
    for a in arrays:
        key = (a.dtype, a.shape[0])
        tmp = scratch.get(key)
        if tmp is None:
            tmp = wp.empty_like(a)
            scratch[key] = tmp
        launch(gather_of(a.dtype), n, [order, a, tmp], device, gather=True)
        wp.copy(a, tmp, count=n)
