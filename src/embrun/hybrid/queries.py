"""Point-set queries of the band maintenance: nearest distance and SPH volume fraction.

Both take query points and a point set sorted in a :class:`~embrun.neighbors.CellGrid`
whose cells are at least the query radius. :class:`RestLattice` gives the nearest distance
from every point of the domain's rest lattice at once, scattered from the point set (each
point visits only the lattice points within the reach around it: far less work than one
query per lattice point when the set is a thin surface).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.neighbors import CellGrid, GridInfo, cell_coord, support_row_range
from embrun.sph.kernels import kernel_w


@wp.kernel
def _nearest(
    start: int,
    q: wp.array(dtype=wp.vec3),
    grid: GridInfo,
    pts: wp.array(dtype=wp.vec3),
    reach: float,
    out: wp.array(dtype=float),
):
    # distance from q to the nearest point of the set, at most reach
    i = wp.tid() + start
    xi = q[i]
    c = cell_coord(xi, grid)
    best = reach * reach
    for row in range(9):
        slots = support_row_range(xi, c, row, grid, reach)
        k = slots[0]
        while k < slots[1]:
            d = xi - pts[k]
            best = wp.min(best, wp.dot(d, d))
            k += 1
    out[i] = wp.sqrt(best)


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
def _lattice_nearest(
    pts: wp.array(dtype=wp.vec3),
    ax: wp.array(dtype=float),
    ay: wp.array(dtype=float),
    az: wp.array(dtype=float),
    lo: wp.vec3,
    spacing: float,
    m: int,
    reach: float,
    best: wp.array3d(dtype=float),
):
    # each point lowers the squared distance of the lattice points within reach of it
    # (atomic minimum: one launch, never split on the CPU)
    p = pts[wp.tid()]
    g = wp.cw_div(p - lo, wp.vec3(spacing)) - wp.vec3(0.5)
    cx, cy = int(wp.round(g[0])), int(wp.round(g[1]))
    r2 = reach * reach
    nz = az.shape[0]
    for i in range(wp.max(cx - m, 0), wp.min(cx + m + 1, ax.shape[0])):
        for j in range(wp.max(cy - m, 0), wp.min(cy + m + 1, ay.shape[0])):
            ex, ey = ax[i] - p[0], ay[j] - p[1]
            # (ex^2 + ey^2) + ez^2: the order of wp.dot, so the same float32 distance as the
            # point queries
            exy = ex * ex + ey * ey
            if exy < r2:
                # the k within the ball's chord (one more either side: the test below decides)
                half = wp.sqrt(r2 - exy) / spacing
                k0 = wp.max(int(wp.floor(g[2] - half)) - 1, 0)
                k1 = wp.min(int(wp.ceil(g[2] + half)) + 2, nz)
                for k in range(k0, k1):
                    ez = az[k] - p[2]
                    dd = exy + ez * ez
                    if dd < r2 and dd < best[i, j, k]:
                        wp.atomic_min(best, i, j, k, dd)


class RestLattice:
    """The points lo + (k + 1/2) spacing of the domain (C order over the three axes)."""

    def __init__(self, lo, hi, spacing: float, device: str) -> None:
        self.lo = np.asarray(lo, np.float64)
        self.spacing = float(spacing)
        self.device = device
        self.dims = tuple(max(1, int(round((float(hi[a]) - self.lo[a]) / self.spacing))) for a in range(3))
        self.axes = [self.lo[a] + self.spacing * (0.5 + np.arange(self.dims[a])) for a in range(3)]
        self._axes_dev = [wp.array(c.astype(np.float32), dtype=float, device=device) for c in self.axes]
        self._best = wp.zeros(self.dims, dtype=float, device=device)

    def points(self, flat: np.ndarray) -> np.ndarray:
        """(k, 3) positions of the lattice points of flat (C order) indices ``flat``."""
        ix, iy, iz = np.unravel_index(flat, self.dims)
        return np.stack([self.axes[0][ix], self.axes[1][iy], self.axes[2][iz]], axis=1)

    def index_of(self, x: np.ndarray) -> np.ndarray | None:
        """Flat indices of ``x`` if every point is (in float32) a lattice point, else None."""
        x = np.asarray(x, np.float64).reshape(-1, 3)
        k = np.rint((x - self.lo) / self.spacing - 0.5).astype(np.int64)
        if len(k) and (k.min() < 0 or np.any(k >= np.asarray(self.dims))):
            return None
        flat = np.ravel_multi_index(tuple(k.T), self.dims) if len(k) else np.zeros(0, np.int64)
        on = np.float32(x) == np.float32(self.points(flat)) if len(k) else np.ones((0, 3), bool)
        return flat if on.all() else None

    def nearest(self, points: PointSet, reach: float) -> np.ndarray:
        """Flat array: distance from each lattice point to the nearest point of ``points``,
        at most ``reach`` (the same float32 value as ``points.nearest`` at that point)."""
        reach = float(reach)
        self._best.fill_(np.float32(reach) * np.float32(reach))
        if points.n:
            m = int(np.ceil(reach / self.spacing)) + 1
            launch(_lattice_nearest, points.n, [points.x, *self._axes_dev, wp.vec3(*self.lo), self.spacing, m,
                                                reach, self._best], self.device)
        return np.sqrt(self._best.numpy().reshape(-1))


class PointSet:
    """Host points sorted into a cell grid of cell ``reach`` for the queries above."""

    def __init__(self, points: np.ndarray, lo, hi, reach: float, device: str) -> None:
        pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        self.n = len(pts)
        self.reach = float(reach)
        self.device = device
        self.cells = CellGrid(lo, hi, self.reach, max(1, self.n), device)
        self.x = wp.array(pts if self.n else np.zeros((1, 3), np.float32), dtype=wp.vec3, device=device)
        if self.n:
            self.cells.build(self.x, self.n)
            self.cells.reorder(self.x)

    @classmethod
    def sorted_in(cls, x: wp.array, n: int, cells: CellGrid, reach: float) -> PointSet:
        """The first ``n`` points of ``x``, already sorted in ``cells`` (cell ``reach``): no copy."""
        self = cls.__new__(cls)
        self.n, self.reach, self.device, self.cells, self.x = int(n), float(reach), str(x.device), cells, x
        return self

    def nearest(self, q: np.ndarray, reach: float | None = None) -> np.ndarray:
        """Distance from each query point to the nearest point of the set (at most the reach)."""
        reach = self.reach if reach is None else min(float(reach), self.reach)
        qd = _device_points(q, self.device)
        out = wp.full(max(1, len(q)), reach, dtype=float, device=self.device)
        if self.n and len(q):
            launch(_nearest, len(q), [qd, self.cells.info, self.x, reach, out], self.device, gather=True)
        return out.numpy()[: len(q)]

    def volume_fraction(self, q: np.ndarray, volume: float, H: float, kind: int,
                        out: np.ndarray | None = None) -> np.ndarray:
        """sum_j volume W(q - x_j, H) added to ``out`` (zeros if None); H at most the reach."""
        base = np.zeros(len(q), np.float32) if out is None else np.asarray(out, np.float32)
        dev = wp.array(base if len(q) else np.zeros(1, np.float32), dtype=float, device=self.device)
        if self.n and len(q):
            launch(_volume_fraction, len(q), [_device_points(q, self.device), self.cells.info, self.x,
                                              float(volume), float(H), int(kind), dev], self.device, gather=True)
        return dev.numpy()[: len(q)]


def _device_points(q: np.ndarray, device: str) -> wp.array:
    host = np.ascontiguousarray(q, dtype=np.float32).reshape(-1, 3)
    return wp.array(host if len(host) else np.zeros((1, 3), np.float32), dtype=wp.vec3, device=device)
