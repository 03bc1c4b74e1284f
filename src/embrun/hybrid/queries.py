"""Point-set queries of the band maintenance: nearest distance and SPH volume fraction.

Both take query points and a point set sorted in a :class:`~embrun.neighbors.CellGrid`
whose cells are at least the query radius.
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
