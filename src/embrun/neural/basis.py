"""The continuous convolution's basis: per graph, the weights that put each neighbour's features
into the filter cells of its target, as one sparse (targets x size^3, sources) CSR matrix.

Entry ((i, cell), j) of the matrix, for an edge i <- j with offset u = (x_j - x_i) / R: the
poly6 window (1 - |u|^2)^3 times the trilinear weight of ``cell`` (one of the 8 corners of the
filter-grid cell that u falls in, the filter grid being ``size^3`` points over [-1, 1]^3),
divided by the sum of the windows of all of i's edges (Ummenhofer et al. 2020's normalised
continuous convolution). Two gather kernels build it, one thread per target: the entries per
row (count, and the window sum), then the entries themselves at their row's slots from the
counts' prefix sum. An edge adds one entry to each of 8 distinct rows, so within a row the
entries come in edge order: deterministic, whatever the threads.

:meth:`ConvBasis.gather` is one sparse x dense product (forward); its gradient is the
transposed product, done as an ``index_add_`` over the entries (deterministic on the CPU).
"""

from __future__ import annotations

import warnings

import torch
import warp as wp
from torch import nn

from embrun.launch import launch
from embrun.neural.graph import Graph


@wp.func
def poly6_shape(u: wp.vec3) -> float:
    # (1 - q^2)^3 for q = |u| < 1, else 0: the poly6 SPH kernel's shape
    s = wp.max(1.0 - wp.dot(u, u), 0.0)
    return s * s * s


@wp.func
def filter_coords(u: wp.vec3, size: int) -> wp.vec3:
    # u in [-1, 1]^3 -> filter grid coordinates in [0, size - 1]^3
    h = 0.5 * float(size - 1)
    return wp.vec3((wp.clamp(u[0], -1.0, 1.0) + 1.0) * h, (wp.clamp(u[1], -1.0, 1.0) + 1.0) * h,
                   (wp.clamp(u[2], -1.0, 1.0) + 1.0) * h)


@wp.func
def filter_base(g: wp.vec3, size: int) -> wp.vec3i:
    # the lower grid point of the filter-grid cell holding g
    return wp.vec3i(wp.min(int(wp.floor(g[0])), size - 2), wp.min(int(wp.floor(g[1])), size - 2),
                    wp.min(int(wp.floor(g[2])), size - 2))


@wp.func
def corner_cell(base: wp.vec3i, size: int, corner: int) -> int:
    # filter cell index (x fastest) of corner 0..7 (bit 0: x upper, 1: y, 2: z)
    return (base[0] + (corner & 1)) + size * ((base[1] + ((corner >> 1) & 1)) + size * (base[2] + ((corner >> 2) & 1)))


@wp.func
def axis_weight(frac: float, upper: int) -> float:
    # linear interpolation weight along one axis of the lower (0) or upper (1) grid point
    w = 1.0 - frac
    if upper != 0:
        w = frac
    return w


@wp.func
def corner_weight(frac: wp.vec3, corner: int) -> float:
    # the trilinear weight of a corner
    return (axis_weight(frac[0], corner & 1) * axis_weight(frac[1], (corner >> 1) & 1)
            * axis_weight(frac[2], (corner >> 2) & 1))


@wp.kernel
def _count(start: int, edge_start: wp.array(dtype=wp.int64), offset: wp.array(dtype=wp.vec3), inv_radius: float,
           size: int, counts: wp.array(dtype=wp.int32), window_sum: wp.array(dtype=float)):
    # per target i: entries of each of its rows i * size^3 + cell, and its window sum
    i = wp.tid() + start
    s3 = size * size * size
    total = wp.float32(0.0)
    for e in range(int(edge_start[i]), int(edge_start[i + 1])):
        u = offset[e] * inv_radius
        total += poly6_shape(u)
        base = filter_base(filter_coords(u, size), size)
        for corner in range(8):
            r = i * s3 + corner_cell(base, size, corner)
            counts[r] = counts[r] + 1
    window_sum[i] = total


@wp.kernel
def _fill(start: int, edge_start: wp.array(dtype=wp.int64), offset: wp.array(dtype=wp.vec3),
          source: wp.array(dtype=wp.int64), inv_radius: float, size: int, window_sum: wp.array(dtype=float),
          cursor: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array(dtype=float)):
    # per target i: each edge's 8 entries at the next free slots of their rows (cursor: the
    # rows' starts on entry; only target i's rows are touched by thread i)
    i = wp.tid() + start
    s3 = size * size * size
    norm = wp.max(window_sum[i], 1e-12)
    for e in range(int(edge_start[i]), int(edge_start[i + 1])):
        u = offset[e] * inv_radius
        g = filter_coords(u, size)
        base = filter_base(g, size)
        frac = g - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
        w = poly6_shape(u) / norm
        j = wp.int32(source[e])
        for corner in range(8):
            r = i * s3 + corner_cell(base, size, corner)
            slot = cursor[r]
            cursor[r] = slot + 1
            columns[slot] = j
            values[slot] = corner_weight(frac, corner) * w


class _Gather(torch.autograd.Function):
    """``rows.matrix @ features``; the gradient ``matrix^T @ grad`` as an index_add_ over the entries."""

    @staticmethod
    def forward(ctx, features: torch.Tensor, rows: _Rows) -> torch.Tensor:
        ctx.rows = rows
        return torch.mm(rows.matrix, features)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, None]:
        if not ctx.needs_input_grad[0]:
            return None, None
        b = ctx.rows
        picked = torch.index_select(grad, 0, b.row) * b.value[:, None]
        return grad.new_zeros(b.n_sources, grad.shape[1]).index_add_(0, b.col, picked), None


class _Rows:
    """Rows ``r0:r1`` of a basis matrix: a CSR matrix on views of its entries, and each entry's
    row (made on first use: only the gradient needs it)."""

    def __init__(self, crow: torch.Tensor, col: torch.Tensor, value: torch.Tensor, r0: int, r1: int,
                 n_sources: int) -> None:
        e0, e1 = int(crow[r0]), int(crow[r1])
        self.crow = crow[r0:r1 + 1] - crow[r0]
        self.col, self.value, self.n_sources = col[e0:e1], value[e0:e1], n_sources
        self.matrix = _csr(self.crow, self.col, self.value, (r1 - r0, n_sources))
        self._row: torch.Tensor | None = None

    @property
    def row(self) -> torch.Tensor:
        if self._row is None:
            counts = self.crow[1:] - self.crow[:-1]
            rows = torch.arange(len(counts), dtype=torch.int32, device=self.crow.device)
            self._row = torch.repeat_interleave(rows, counts, output_size=len(self.col))
        return self._row


class ConvBasis:
    """The basis of one graph (see the module's notes): ``matrix`` (CSR) on the entries ``col``,
    ``value`` with row starts ``crow``, and per target ``window_sum`` (how full its neighbourhood
    is). :meth:`convolve` works through the targets in blocks of :attr:`BLOCK_TARGETS` on the
    CPU, so that each block's gathered features (targets x size^3 x channels) stay in the cache
    between the sparse product and the filters (on the whole graph at once they make a tensor of
    tens of MB that both passes stream through memory); one block on a GPU."""

    #: targets per block of :meth:`convolve` on the CPU
    BLOCK_TARGETS = 256

    def __init__(self, graph: Graph, size: int = 3) -> None:
        self.size, self.n_targets, self.n_sources, self.graph = size, graph.n_targets, graph.n_sources, graph
        n_rows = graph.n_targets * size**3
        if 8 * len(graph.source) >= 2**31 or n_rows >= 2**31:
            raise ValueError(f"a graph of {len(graph.source)} edges is too large for one basis (int32 indices)")
        counts = torch.zeros(n_rows, dtype=torch.int32)
        self.window_sum = torch.zeros(graph.n_targets, dtype=torch.float32)
        if len(graph.source):
            edge_start = wp.from_torch(graph.starts)
            offset = wp.from_torch(graph.offset.contiguous(), dtype=wp.vec3)
            inv_radius = 1.0 / graph.radius
            launch(_count, graph.n_targets, [edge_start, offset, inv_radius, size, wp.from_torch(counts),
                                             wp.from_torch(self.window_sum)], "cpu", gather=True)
        # int32 indices: the sparse product is markedly faster with them than with int64
        crow = torch.zeros(n_rows + 1, dtype=torch.int32)
        torch.cumsum(counts, 0, dtype=torch.int32, out=crow[1:])
        n = int(crow[-1])
        self.col = torch.empty(n, dtype=torch.int32)
        self.value = torch.empty(n, dtype=torch.float32)
        if n:
            cursor = crow[:-1].clone()
            launch(_fill, graph.n_targets, [edge_start, offset, wp.from_torch(graph.source), inv_radius, size,
                                            wp.from_torch(self.window_sum), wp.from_torch(cursor),
                                            wp.from_torch(self.col), wp.from_torch(self.value)], "cpu", gather=True)
        self.crow = crow
        self._split(self.BLOCK_TARGETS)

    def _split(self, block: int) -> None:
        s3 = self.size**3
        self.whole = _Rows(self.crow, self.col, self.value, 0, self.n_targets * s3, self.n_sources)
        self.matrix = self.whole.matrix
        self.blocks = [_Rows(self.crow, self.col, self.value, t0 * s3, min(t0 + block, self.n_targets) * s3,
                             self.n_sources) for t0 in range(0, self.n_targets, block)]
        if len(self.blocks) <= 1:
            self.blocks = [self.whole]

    def to(self, device: torch.device) -> ConvBasis:
        self.col, self.value = self.col.to(device), self.value.to(device)
        self.crow, self.window_sum = self.crow.to(device), self.window_sum.to(device)
        self._split(self.BLOCK_TARGETS if device.type == "cpu" else max(1, self.n_targets))
        return self

    def gather(self, features: torch.Tensor) -> torch.Tensor:
        """(targets, size^3 * channels): the neighbours' features in each filter cell."""
        return _Gather.apply(features.contiguous(), self.whole).reshape(self.n_targets, -1)

    def convolve(self, features: torch.Tensor, filters: nn.Linear) -> torch.Tensor:
        """``filters(gather(features))``, block by block (the same sums per target: each
        target's rows of the product and of the filters depend on that target alone)."""
        f = features.contiguous()
        parts = [filters(_Gather.apply(f, rows).reshape(-1, self.size**3 * f.shape[1])) for rows in self.blocks]
        return parts[0] if len(parts) == 1 else torch.cat(parts)


def _csr(crow: torch.Tensor, col: torch.Tensor, value: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    # PyTorch warns once per process that its sparse CSR layout is in beta; the layout here is
    # only the product's operand, built by the kernels above (invariants hold by construction)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, col, value, shape, check_invariants=False)
