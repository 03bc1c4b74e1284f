"""Sparse work lists: the indices of the active entries of a dense grid.

The liquid fills a fraction of the grid (1/8 of the cube in the benchmark), so the
per-step kernels run over lists of active indices instead of every cell:

- the *band* (:class:`Band`): grid nodes within ``radius`` cells (Chebyshev distance) of a
  cell that holds particles, found on blocks of nodes by a separable running-window
  dilation along x, y and z;
- the nodes owning a face next to a fluid cell (:class:`FluidNodes`), where the forces
  and the projection act;
- the nodes owning a solid face (:class:`SolidNodes`), where the solid boundary condition
  acts;
- the fluid cells of each multigrid level (see :mod:`embrun.grid.pressure`).

A list is built by an exclusive scan of a 0/1 mask and a conflict-free scatter; its
length is read back once per build (the launch size of the kernels that use it).
"""

from __future__ import annotations

import warp as wp

from embrun.grid.mac import (
    FLUID,
    Grid,
    MACGrid,
    NodeList,
    face_exists,
    face_solid,
    flat,
    inside,
    node_at,
    node_dims,
    unflat,
    unit,
)
from embrun.launch import launch
from embrun.neighbors import GridInfo


@wp.kernel
def _scatter(start: int, mask: wp.array(dtype=wp.int32), scan: wp.array(dtype=wp.int32), out: wp.array(dtype=wp.int32)):
    t = wp.tid() + start
    if mask[t] != 0:
        out[scan[t]] = t


@wp.kernel
def _count(mask: wp.array(dtype=wp.int32), scan: wp.array(dtype=wp.int32), n: int, out: wp.array(dtype=wp.int32)):
    out[0] = scan[n - 1] + mask[n - 1]


@wp.kernel
def _dilate_rows(
    start: int,
    src: wp.array(dtype=wp.int32),
    d: wp.vec3i,
    axis: int,
    radius: int,
    dst: wp.array(dtype=wp.int32),
):
    """dst = 1 where a nonzero src lies within ``radius`` along ``axis`` (one thread per row).
    Rows are numbered x fastest across the other two axes (neighbouring threads read
    neighbouring entries) and walked by a flat index and stride, not z fastest with each
    entry's coordinates indexed into a vec3i (several times slower)."""
    r = wp.tid() + start
    b0 = wp.where(axis == 0, 1, 0)  # the faster of the two other axes
    b1 = 3 - axis - b0
    c = wp.vec3i(0)
    c[b0] = r % d[b0]
    c[b1] = r // d[b0]
    base = flat(c, d)
    stride = wp.where(axis == 0, 1, wp.where(axis == 1, d[0], d[0] * d[1]))
    n = d[axis]
    # running count of nonzero src over the window [i - radius, i + radius]
    count = wp.int32(0)
    for i in range(wp.min(radius, n - 1) + 1):
        count += wp.where(src[base + i * stride] != 0, 1, 0)
    for i in range(n):
        dst[base + i * stride] = wp.where(count > 0, 1, 0)
        if i + radius + 1 < n:
            count += wp.where(src[base + (i + radius + 1) * stride] != 0, 1, 0)
        if i - radius >= 0:
            count -= wp.where(src[base + (i - radius) * stride] != 0, 1, 0)


@wp.kernel
def _occupied_blocks(
    start: int, cells: GridInfo, g: Grid, size: int, bdims: wp.vec3i, mask: wp.array(dtype=wp.int32)
):
    """mask = 1 on the blocks of size^3 nodes whose cells hold particles (row ranges)."""
    t = wp.tid() + start
    b = unflat(t, bdims)
    x0 = b[0] * size
    x1 = wp.min(x0 + size, g.dims[0]) - 1
    m = wp.int32(0)
    if x0 <= x1:
        for z in range(b[2] * size, wp.min(b[2] * size + size, g.dims[2])):
            for y in range(b[1] * size, wp.min(b[1] * size + size, g.dims[1])):
                row = flat(wp.vec3i(0, y, z), g.dims)
                if cells.cell_end[row + x1] > cells.cell_start[row + x0]:
                    m = 1
    mask[t] = m


@wp.func
def _block_extent(g: Grid, size: int, b: wp.vec3i) -> wp.vec3i:
    """Nodes of block b along each axis (fewer at the high sides of the node grid)."""
    nd = node_dims(g)
    return wp.vec3i(
        wp.min(size, nd[0] - b[0] * size), wp.min(size, nd[1] - b[1] * size), wp.min(size, nd[2] - b[2] * size)
    )


@wp.kernel
def _block_counts(
    start: int,
    mask: wp.array(dtype=wp.int32),
    g: Grid,
    size: int,
    bdims: wp.vec3i,
    counts: wp.array(dtype=wp.int32),
):
    t = wp.tid() + start
    e = _block_extent(g, size, unflat(t, bdims))
    counts[t] = wp.where(mask[t] != 0, e[0] * e[1] * e[2], 0)


@wp.kernel
def _block_nodes(
    start: int,
    mask: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    g: Grid,
    size: int,
    bdims: wp.vec3i,
    out: wp.array(dtype=wp.int32),
):
    t = wp.tid() + start
    if mask[t] == 0:
        return
    b = unflat(t, bdims)
    e = _block_extent(g, size, b)
    nd = node_dims(g)
    k = offsets[t]
    for z in range(e[2]):
        for y in range(e[1]):
            for x in range(e[0]):
                out[k] = flat(b * size + wp.vec3i(x, y, z), nd)
                k += 1


@wp.kernel
def _fluid_nodes(
    start: int, ids: wp.array(dtype=wp.int32), flags: wp.array(dtype=wp.int32), g: Grid, mask: wp.array(dtype=wp.int32)
):
    """mask = 1 on the nodes owning a face next to a fluid cell (cell n or n - e_a fluid)."""
    t = ids[wp.tid() + start]
    n = node_at(g, t)
    m = wp.int32(0)
    for a in range(4):
        c = n
        if a < 3:
            c = n - unit(a)
        if inside(c, g.dims):
            if flags[flat(c, g.dims)] == FLUID:
                m = 1
    mask[t] = m


@wp.kernel
def _solid_nodes(start: int, flags: wp.array(dtype=wp.int32), g: Grid, mask: wp.array(dtype=wp.int32)):
    """mask = 1 on the nodes owning a solid face (a solid cell or wall on either side)."""
    t = wp.tid() + start
    n = node_at(g, t)
    m = wp.int32(0)
    for a in range(3):
        if face_exists(g, a, n):
            if face_solid(flags, g, a, n):
                m = 1
    mask[t] = m


class ActiveList:
    """Indices of the nonzero entries of a 0/1 mask of up to ``capacity`` entries."""

    def __init__(self, capacity: int, device: str) -> None:
        self.device = device
        self.capacity = int(capacity)
        self.scan = wp.zeros(self.capacity, dtype=wp.int32, device=device)
        self.indices = wp.zeros(self.capacity, dtype=wp.int32, device=device)
        self._total = wp.zeros(1, dtype=wp.int32, device=device)
        #: number of active entries (a host int)
        self.count = 0

    def build(self, mask: wp.array, n: int) -> int:
        """Fill :attr:`indices` with the ``t < n`` where ``mask[t] != 0``, in increasing order."""
        if n == 0:
            self.count = 0
            return 0
        wp.utils.array_scan(mask[:n], self.scan[:n], inclusive=False)
        launch(_scatter, n, [mask, self.scan, self.indices], self.device, gather=True)
        launch(_count, 1, [mask, self.scan, n, self._total], self.device)
        self.count = int(self._total.numpy()[0])
        return self.count


def dilate(mask: wp.array, tmp: wp.array, dims, radius: int, device: str) -> None:
    """Dilate the 0/1 ``mask`` on a grid of ``dims`` (x fastest) by ``radius`` in place."""
    d = wp.vec3i(*dims)
    src, dst = mask, tmp
    for axis in range(3):
        rows = dims[(axis + 1) % 3] * dims[(axis + 2) % 3]
        launch(_dilate_rows, rows, [src, d, axis, int(radius), dst], device, gather=True)
        src, dst = dst, src
    # three passes: the result is in tmp
    wp.copy(mask, src)


class Band:
    """The grid nodes within ``radius`` cells of a cell holding particles, in whole blocks
    of BLOCK^3 nodes (a superset: blocks within ceil(radius / BLOCK) blocks of a block
    holding particles), listed block by block."""

    #: block edge in nodes
    BLOCK = 2

    def __init__(self, grid: MACGrid, radius: int) -> None:
        self.grid = grid
        self.radius = int(radius)
        b = self.BLOCK
        self.bdims = tuple((n + b - 1) // b for n in grid.node_dims)
        nb = self.bdims[0] * self.bdims[1] * self.bdims[2]
        dev = grid.device
        self.mask = wp.zeros(nb, dtype=wp.int32, device=dev)
        self.tmp = wp.zeros(nb, dtype=wp.int32, device=dev)
        self.counts = wp.zeros(nb, dtype=wp.int32, device=dev)
        self.offsets = wp.zeros(nb, dtype=wp.int32, device=dev)
        self._total = wp.zeros(1, dtype=wp.int32, device=dev)
        #: the band's node indices (``nodes.indices[:nodes.count]``)
        self.nodes = NodeList(wp.zeros(grid.num_nodes, dtype=wp.int32, device=dev), 0)

    def build(self, cells) -> NodeList:
        """The band of the particles binned in ``cells`` (a CellGrid on the grid's cells)."""
        g, b, dev = self.grid, self.BLOCK, self.grid.device
        bd = wp.vec3i(*self.bdims)
        nb = len(self.mask)
        launch(_occupied_blocks, nb, [cells.info, g.info, b, bd, self.mask], dev, gather=True)
        dilate(self.mask, self.tmp, self.bdims, -(-self.radius // b), dev)
        launch(_block_counts, nb, [self.mask, g.info, b, bd, self.counts], dev, gather=True)
        wp.utils.array_scan(self.counts, self.offsets, inclusive=False)
        launch(_count, 1, [self.counts, self.offsets, nb, self._total], dev)
        launch(_block_nodes, nb, [self.mask, self.offsets, g.info, b, bd, self.nodes.indices], dev, gather=True)
        self.nodes.count = int(self._total.numpy()[0])
        return self.nodes


class FluidNodes:
    """The grid nodes owning a face next to a fluid cell: where forces and the projection
    act (the other faces are set by the extrapolation or never sampled)."""

    def __init__(self, grid: MACGrid) -> None:
        self.grid = grid
        self.mask = wp.zeros(grid.num_nodes, dtype=wp.int32, device=grid.device)
        self.nodes = ActiveList(grid.num_nodes, grid.device)

    def build(self, band: NodeList) -> ActiveList:
        """The fluid nodes, all in ``band`` (they are within two cells of a particle)."""
        g = self.grid
        self.mask.zero_()
        launch(_fluid_nodes, band.count, [band.indices, g.flags, g.info, self.mask], g.device, gather=True)
        self.nodes.build(self.mask, g.num_nodes)
        return self.nodes


class SolidNodes:
    """The grid nodes owning a solid face (the domain walls, obstacles): where free slip is
    imposed after the extrapolation. Built from the cell flags; for static solids once."""

    def __init__(self, grid: MACGrid) -> None:
        self.grid = grid
        self.mask = wp.zeros(grid.num_nodes, dtype=wp.int32, device=grid.device)
        self.nodes = ActiveList(grid.num_nodes, grid.device)

    def build(self) -> ActiveList:
        g = self.grid
        launch(_solid_nodes, g.num_nodes, [g.flags, g.info, self.mask], g.device, gather=True)
        self.nodes.build(self.mask, g.num_nodes)
        return self.nodes
