"""Point-set queries of the band maintenance: nearest distance and SPH volume fraction.

Both take query points and a point set sorted in a :class:`~embrun.neighbors.CellGrid`.
The volume fraction needs cells of at least the support; the nearest distance takes any
cells (finer cells than the reach: a query scans about its ball's footprint on a thin
surface instead of a block three reaches wide), visits rows of cells nearest first, trims
them to the best distance so far, and may stop at the first point closer than a given
distance (where the caller reads a distance only against thresholds). Both are gathers
(each query writes only its own output): split over the CPU cores. :class:`RestLattice`
picks the points of the domain's rest lattice near a point set and samples the coarse grid
there.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.hybrid.trilinear import trilinear_value
from embrun.launch import launch
from embrun.neighbors import CellGrid, GridInfo, cell_coord, cell_index, nonneg, support_row_range
from embrun.sph.kernels import kernel_w

#: squared-distance margins of the row trimming, relative and in units of the reach squared:
#: rounding in the gaps never drops a point that would lower the minimum
_TRIM_REL = wp.constant(1.0002)
_TRIM_ABS = wp.constant(1.0e-6)


@wp.func
def _row_gap(f: float, o: int) -> float:
    # distance, in cells, from a point at fraction f of its cell to the cells o rows away along
    # one axis (0 for its own row)
    g = wp.float32(0.0)
    if o < 0:
        g = f + float(-o - 1)
    elif o > 0:
        g = (1.0 - f) + float(o - 1)
    return wp.max(g, 0.0)


@wp.func
def _near_first(t: int) -> int:
    # row offsets 0, 1, -1, 2, -2, ...: nearest rows first
    o = (t + 1) // 2
    if t % 2 == 0:
        o = -o
    return o


@wp.func
def _nearest_in(xi: wp.vec3, grid: GridInfo, pts: wp.array(dtype=wp.vec3), reach: float, m: int,
                stop: float) -> float:
    # distance from xi to the nearest point of the set, at most reach: the rows of cells up to m
    # cells from xi's (cells of at least reach / m), nearest rows first, each trimmed to the ball
    # of the best distance so far; at the first point closer than stop it stops (the distance
    # is then that point's, below stop)
    c = cell_coord(xi, grid)
    inv = grid.inv_cell_size
    cell = 1.0 / inv
    f = (xi - grid.origin) * inv - wp.vec3(float(c[0]), float(c[1]), float(c[2]))
    best = reach * reach
    slack = _TRIM_ABS * best
    found = bool(False)  # noqa: UP018 (Warp: a variable the loops change, not a constant)
    for ty in range(2 * m + 1):
        oy = _near_first(ty)
        y = c[1] + oy
        gy = _row_gap(f[1], oy) * cell
        if found:
            break
        if y < 0 or y >= grid.dims[1] or gy * gy >= best * _TRIM_REL + slack:
            continue
        for tz in range(2 * m + 1):
            oz = _near_first(tz)
            z = c[2] + oz
            gz = _row_gap(f[2], oz) * cell
            rem = best * _TRIM_REL + slack - gy * gy - gz * gz
            if found:
                break
            if rem > 0.0 and z >= 0 and z < grid.dims[2]:
                # the cells of the row within the ball: gaps (f + j - 1) below, (j - f) above
                w = wp.sqrt(rem) * inv
                x0 = wp.max(c[0] - wp.clamp(int(wp.floor(w - f[0])) + 1, 0, m), 0)
                x1 = wp.min(c[0] + wp.clamp(int(wp.floor(w + f[0])), 0, m), grid.dims[0] - 1)
                k = nonneg(grid.cell_start[cell_index(wp.vec3i(x0, y, z), grid)])
                end = grid.cell_end[cell_index(wp.vec3i(x1, y, z), grid)]
                while k < end:
                    d = xi - pts[k]
                    best = wp.min(best, wp.dot(d, d))
                    k += 1
                found = best < stop * stop
    return wp.sqrt(best)


@wp.kernel
def _nearest(
    start: int,
    q: wp.array(dtype=wp.vec3),
    grid: GridInfo,
    pts: wp.array(dtype=wp.vec3),
    reach: float,
    m: int,
    stop: float,
    out: wp.array(dtype=float),
):
    i = wp.tid() + start
    out[i] = _nearest_in(q[i], grid, pts, reach, m, stop)


@wp.kernel
def _lattice_sample(
    start: int,
    flat: wp.array(dtype=wp.int64),
    ax: wp.array(dtype=wp.float64),
    ay: wp.array(dtype=wp.float64),
    az: wp.array(dtype=wp.float64),
    arr: wp.array3d(dtype=wp.float64),
    lo: wp.vec3d,
    dx: wp.float64,
    out: wp.array(dtype=wp.float64),
):
    # the trilinear value of a cell array at a lattice point (flat C index)
    i = wp.tid() + start
    k = flat[i]
    nz = wp.int64(az.shape[0])
    ny = wp.int64(ay.shape[0])
    p = wp.vec3d(ax[int(k / (ny * nz))], ay[int((k / nz) % ny)], az[int(k % nz)])
    h = wp.float64(0.5)
    out[i] = trilinear_value(p, arr, lo, dx, wp.vec3d(h, h, h))


@wp.kernel
def _volume_fraction(
    start: int,
    q: wp.array(dtype=wp.vec3),
    grid: GridInfo,
    pts: wp.array(dtype=wp.vec3),
    volume: float,
    H: float,
    kind: int,
    out: wp.array(dtype=float),
):
    # SPH volume fraction (colour field) sum_j V_j W(q - x_j): 1 inside, about 1/2 at the surface
    i = wp.tid() + start
    xi = q[i]
    c = cell_coord(xi, grid)
    s = wp.float32(0.0)
    for row in range(9):
        slots = support_row_range(xi, c, row, grid, H)
        k = slots[0]
        while k < slots[1]:
            s += volume * kernel_w(wp.length(xi - pts[k]), H, kind)
            k += 1
    out[i] = out[i] + s


@wp.kernel
def _mark_close(
    pts: wp.array(dtype=wp.vec3),
    lo: wp.vec3d,
    spacing: wp.float64,
    dims: wp.vec3i,
    radius: wp.float64,
    mask: wp.array3d(dtype=wp.int8),
):
    # marks the lattice points closer than radius (below the spacing) to a point: only the 8
    # corners of the lattice cell around it can be (every thread writes only ones: one launch)
    p = wp.vec3d(wp.float64(pts[wp.tid()][0]), wp.float64(pts[wp.tid()][1]), wp.float64(pts[wp.tid()][2]))
    g = wp.cw_div(p - lo, wp.vec3d(spacing, spacing, spacing)) - wp.vec3d(wp.float64(0.5), wp.float64(0.5),
                                                                           wp.float64(0.5))
    i0, j0, k0 = int(wp.floor(g[0])), int(wp.floor(g[1])), int(wp.floor(g[2]))
    for i in range(wp.max(i0, 0), wp.min(i0 + 2, dims[0])):
        for j in range(wp.max(j0, 0), wp.min(j0 + 2, dims[1])):
            for k in range(wp.max(k0, 0), wp.min(k0 + 2, dims[2])):
                e = lo + spacing * wp.vec3d(wp.float64(i) + wp.float64(0.5), wp.float64(j) + wp.float64(0.5),
                                            wp.float64(k) + wp.float64(0.5)) - p
                if wp.dot(e, e) < radius * radius:
                    mask[i, j, k] = wp.int8(1)


class RestLattice:
    """The points lo + (k + 1/2) spacing of the domain (C order over the three axes)."""

    def __init__(self, lo, hi, spacing: float, device: str) -> None:
        self.lo = np.asarray(lo, np.float64)
        self.spacing = float(spacing)
        self.device = device
        self.dims = tuple(max(1, int(round((float(hi[a]) - self.lo[a]) / self.spacing))) for a in range(3))
        self.axes = [self.lo[a] + self.spacing * (0.5 + np.arange(self.dims[a])) for a in range(3)]
        self._axes64 = [wp.array(c, dtype=wp.float64, device=device) for c in self.axes]
        self._close = wp.zeros(self.dims, dtype=wp.int8, device=device)

    def points(self, flat: np.ndarray) -> np.ndarray:
        """(k, 3) positions of the lattice points of flat (C order) indices ``flat``."""
        ix, iy, iz = np.unravel_index(flat, self.dims)
        return np.stack([self.axes[0][ix], self.axes[1][iy], self.axes[2][iz]], axis=1)

    def near(self, x: np.ndarray, reach: float, block: int = 2) -> np.ndarray:
        """Flat indices (C order) of the lattice points in the blocks of ``block``^3 points
        within ``reach`` of a block that holds one of the points ``x`` (host (n, 3)): every
        lattice point within ``reach`` of a point is among them."""
        dims = np.asarray(self.dims)
        nb = -(-dims // block)
        occupied = np.zeros(tuple(nb), bool)
        if len(x):
            k = np.floor((np.asarray(x, np.float64) - self.lo) / (block * self.spacing)).astype(np.int64)
            k = np.clip(k, 0, nb - 1)
            occupied[tuple(k.T)] = True
        # coordinates less than reach apart lie in blocks at most ceil(reach / block size) apart
        g = int(np.ceil(reach / (block * self.spacing)))
        for axis in range(3):
            occupied = _dilate(occupied, axis, g)
        mask = occupied.repeat(block, 0).repeat(block, 1).repeat(block, 2)[: dims[0], : dims[1], : dims[2]]
        return np.flatnonzero(mask)

    def close(self, sets: list[PointSet], radius: float) -> np.ndarray:
        """Flat bool array: the lattice points closer than ``radius`` (below the spacing) to a
        point of one of ``sets`` (in float64; a caller that needs a float32 distance test
        exact takes a radius below its threshold)."""
        if radius >= self.spacing:
            raise ValueError(f"RestLattice.close: radius {radius} not below the spacing {self.spacing}")
        self._close.zero_()
        for ps in sets:
            if ps.n:
                launch(_mark_close, ps.n, [ps.x, wp.vec3d(*self.lo), self.spacing, wp.vec3i(*self.dims),
                                           float(radius), self._close], self.device)
        return self._close.numpy().reshape(-1).astype(bool)

    def sample(self, flat: np.ndarray, arr: np.ndarray, lo: np.ndarray, dx: float) -> np.ndarray:
        """The trilinear value of the cell array ``arr`` (cell (0, 0, 0) centred at lo + dx / 2)
        at the lattice points of flat indices ``flat``: the same bits as
        :func:`embrun.hybrid.trilinear.sample` at :meth:`points`, without the host points."""
        n = len(flat)
        out = wp.empty(max(n, 1), dtype=wp.float64, device=self.device)
        if n:
            grid = wp.array(np.ascontiguousarray(arr, dtype=np.float64), dtype=wp.float64, device=self.device)
            launch(_lattice_sample, n, [wp.array(np.asarray(flat, np.int64), dtype=wp.int64, device=self.device),
                                        *self._axes64, grid, wp.vec3d(*lo), float(dx), out], self.device, gather=True)
        return out.numpy()[:n]


class PointSet:
    """Host points sorted into a cell grid (cells of ``cell``, default ``reach``) for the
    queries above; ``reach``: the largest distance a query looks."""

    def __init__(self, points: np.ndarray, lo, hi, reach: float, device: str, cell: float | None = None) -> None:
        pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        self.n = len(pts)
        self.reach = float(reach)
        self.device = device
        self.cells = CellGrid(lo, hi, self.reach if cell is None else float(cell), max(1, self.n), device)
        #: the points as given (host, float32)
        self.host = pts
        self.x = wp.array(pts if self.n else np.zeros((1, 3), np.float32), dtype=wp.vec3, device=device)
        if self.n:
            self.cells.build(self.x, self.n)
            self.cells.reorder(self.x)

    @classmethod
    def sorted_in(cls, x: wp.array, n: int, cells: CellGrid, reach: float) -> PointSet:
        """The first ``n`` points of ``x``, already sorted in ``cells`` (cell ``reach``): no copy."""
        self = cls.__new__(cls)
        self.n, self.reach, self.device, self.cells, self.x = int(n), float(reach), str(x.device), cells, x
        self.host = x.numpy()[: self.n]
        return self

    def nearest(self, q: np.ndarray, reach: float | None = None, stop: float = 0.0) -> np.ndarray:
        """Distance from each query point to the nearest point of the set, at most ``reach``
        (the set's by default, never more). With ``stop`` (at most the reach) a query ends at
        the first point closer than ``stop``: the distance is exact wherever it is ``stop`` or
        more, and below ``stop`` (not always the nearest) elsewhere."""
        qd = _device_points(q, self.device)
        args = self.query_args(reach, stop)
        out = wp.full(max(1, len(q)), args[2], dtype=float, device=self.device)
        if self.n and len(q):
            launch(_nearest, len(q), [qd, *args, out], self.device, gather=True)
        return out.numpy()[: len(q)]

    def query_args(self, reach: float | None, stop: float) -> list:
        """The arguments grid .. stop of the nearest-point kernels (reach: the set's at most)."""
        reach = self.reach if reach is None else min(float(reach), self.reach)
        if stop > reach:
            raise ValueError(f"PointSet.nearest: stop {stop} beyond the reach {reach}")
        m = max(1, int(np.ceil(reach / self.cells.cell_size)))
        return [self.cells.info, self.x, reach, m, float(stop)]

    def volume_fraction(self, q: np.ndarray, volume: float, H: float, kind: int,
                        out: np.ndarray | None = None) -> np.ndarray:
        """sum_j volume W(q - x_j, H) added to ``out`` (zeros if None); H at most the cell."""
        if H > self.cells.cell_size:
            raise ValueError(f"PointSet.volume_fraction: support {H} beyond the cells of {self.cells.cell_size}")
        base = np.zeros(len(q), np.float32) if out is None else np.asarray(out, np.float32)
        dev = wp.array(base if len(q) else np.zeros(1, np.float32), dtype=float, device=self.device)
        if self.n and len(q):
            launch(_volume_fraction, len(q), [_device_points(q, self.device), self.cells.info, self.x,
                                              float(volume), float(H), int(kind), dev], self.device, gather=True)
        return dev.numpy()[: len(q)]


def _dilate(mask: np.ndarray, axis: int, g: int) -> np.ndarray:
    """``mask`` or'ed with itself shifted by up to ``g`` entries either way along ``axis``."""
    out = mask.copy()
    n = mask.shape[axis]
    for s in range(1, min(g, n - 1) + 1):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, n - s), slice(s, n)
        out[tuple(lo)] |= mask[tuple(hi)]
        out[tuple(hi)] |= mask[tuple(lo)]
    return out


def _device_points(q: np.ndarray, device: str) -> wp.array:
    host = np.ascontiguousarray(q, dtype=np.float32).reshape(-1, 3)
    return wp.array(host if len(host) else np.zeros((1, 3), np.float32), dtype=wp.vec3, device=device)
