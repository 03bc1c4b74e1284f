"""The common cell grid of two runs, and trilinear sampling of cell-centred fields on it.

Fields are flat arrays over cells ``t = ix + nx * (iy + ny * iz)`` (NumPy views reshape them
to ``(nz, ny, nx)``). Points are sampled in cell-centre index coordinates
``q = (x - origin) / h - 1/2``, clamped to the grid (the field is extended by its border).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from embrun.errors import SequenceError
from embrun.io.sequence import Sequence
from embrun.launch import launch


@dataclass(frozen=True)
class CellGrid3:
    """A box of ``dims`` cubic cells of size ``h`` from ``origin``."""

    origin: tuple[float, float, float]
    h: float
    dims: tuple[int, int, int]

    @property
    def num_cells(self) -> int:
        return self.dims[0] * self.dims[1] * self.dims[2]

    @property
    def shape(self) -> tuple[int, int, int]:
        """The NumPy shape of a field, (nz, ny, nx)."""
        return self.dims[2], self.dims[1], self.dims[0]

    def centres(self) -> np.ndarray:
        """Cell centres, (nz, ny, nx, 3)."""
        k = [self.origin[a] + self.h * (np.arange(self.dims[a]) + 0.5) for a in range(3)]
        z, y, x = np.meshgrid(k[2], k[1], k[0], indexing="ij")
        return np.stack([x, y, z], -1)

    def coarser(self) -> CellGrid3:
        """The grid of cells twice as large over (at least) the same box."""
        return CellGrid3(self.origin, 2.0 * self.h, tuple(max(1, (n + 1) // 2) for n in self.dims))


def common_grid(a: Sequence, b: Sequence, cells: int) -> CellGrid3:
    """The grid over the (shared) domain of runs ``a`` and ``b``, ``cells`` cells along its
    longest side; SequenceError when their domains differ."""
    (lo_a, hi_a), (lo_b, hi_b) = a.bounds, b.bounds
    size = float(np.max(hi_a - lo_a))
    if not (np.allclose(lo_a, lo_b, rtol=0, atol=1e-6 * size) and np.allclose(hi_a, hi_b, rtol=0, atol=1e-6 * size)):
        raise SequenceError(f"'{a.path}' and '{b.path}' have different domains "
                            f"({lo_a.tolist()}..{hi_a.tolist()} and {lo_b.tolist()}..{hi_b.tolist()})")
    h = size / cells
    dims = tuple(max(1, math.ceil((hi_a[k] - lo_a[k]) / h - 1e-9)) for k in range(3))
    return CellGrid3(tuple(float(v) for v in lo_a), h, dims)


@wp.func
def cell_of(t: int, dims: wp.vec3i) -> wp.vec3i:
    return wp.vec3i(t % dims[0], (t // dims[0]) % dims[1], t // (dims[0] * dims[1]))


@wp.func
def flat_index(i: int, j: int, k: int, dims: wp.vec3i) -> int:
    """The flat index of cell (i, j, k) clamped into the grid."""
    ci = wp.clamp(i, 0, dims[0] - 1)
    cj = wp.clamp(j, 0, dims[1] - 1)
    ck = wp.clamp(k, 0, dims[2] - 1)
    return ci + dims[0] * (cj + dims[1] * ck)


@wp.func
def _corner(q: wp.vec3, dims: wp.vec3i) -> wp.vec3:
    """q clamped to the cell centres."""
    return wp.vec3(wp.clamp(q[0], 0.0, float(dims[0] - 1)), wp.clamp(q[1], 0.0, float(dims[1] - 1)),
                   wp.clamp(q[2], 0.0, float(dims[2] - 1)))


@wp.func
def corner_index(c: wp.vec3, n: int, dims: wp.vec3i) -> int:
    """The flat index of the n-th (0..7) of the 8 cells around the clamped point c."""
    return flat_index(int(wp.floor(c[0])) + (n & 1), int(wp.floor(c[1])) + ((n >> 1) & 1),
                      int(wp.floor(c[2])) + (n >> 2), dims)


@wp.func
def corner_weight(c: wp.vec3, n: int) -> float:
    """The trilinear weight of the n-th of the 8 cells around the clamped point c."""
    f = c - wp.vec3(wp.floor(c[0]), wp.floor(c[1]), wp.floor(c[2]))
    wx = wp.where((n & 1) == 0, 1.0 - f[0], f[0])
    wy = wp.where(((n >> 1) & 1) == 0, 1.0 - f[1], f[1])
    wz = wp.where((n >> 2) == 0, 1.0 - f[2], f[2])
    return wx * wy * wz


@wp.func
def trilinear(f: wp.array(dtype=Any), dims: wp.vec3i, q: wp.vec3, zero: Any):
    """The field f (of the type of ``zero``) at index coordinates q (trilinear, clamped to
    the grid)."""
    c = _corner(q, dims)
    s = zero
    for n in range(8):
        s += corner_weight(c, n) * f[corner_index(c, n, dims)]
    return s


@wp.func
def _difference(f: wp.array(dtype=float), dims: wp.vec3i, q: wp.vec3, e: wp.vec3) -> float:
    zero = wp.float32(0.0)
    return trilinear(f, dims, q + e, zero) - trilinear(f, dims, q - e, zero)


@wp.func
def central_gradient(f: wp.array(dtype=float), dims: wp.vec3i, q: wp.vec3) -> wp.vec3:
    """Central differences of the trilinear scalar field f at index coordinates q, one cell
    apart (per cell)."""
    return wp.vec3(_difference(f, dims, q, wp.vec3(0.5, 0.0, 0.0)), _difference(f, dims, q, wp.vec3(0.0, 0.5, 0.0)),
                   _difference(f, dims, q, wp.vec3(0.0, 0.0, 0.5)))


@wp.kernel
def _sample_points(start: int, f: wp.array(dtype=Any), dims: wp.vec3i, origin: wp.vec3, inv_h: float,
                   points: wp.array(dtype=wp.vec3), zero: Any, out: wp.array(dtype=Any)):
    i = wp.tid() + start
    out[i] = trilinear(f, dims, (points[i] - origin) * inv_h - wp.vec3(0.5), zero)


_SAMPLERS = {
    dtype: wp.overload(_sample_points, {"start": int, "f": wp.array(dtype=dtype), "dims": wp.vec3i,
                                        "origin": wp.vec3, "inv_h": float, "points": wp.array(dtype=wp.vec3),
                                        "zero": dtype, "out": wp.array(dtype=dtype)})
    for dtype in (wp.float32, wp.vec3)
}


def sample_field(field: np.ndarray, grid: CellGrid3, points: np.ndarray, device: str = "cpu") -> np.ndarray:
    """The cell-centred field ``field`` (a scalar per cell, or (..., 3) vectors) at
    ``points`` (N, 3), trilinear: (N,) or (N, 3) float32."""
    vector = field.shape[-1] == 3 and field.size == 3 * grid.num_cells
    dtype, zero = (wp.vec3, wp.vec3(0.0)) if vector else (wp.float32, wp.float32(0.0))
    values = np.ascontiguousarray(field, dtype=np.float32).reshape((-1, 3) if vector else -1)
    n = len(points)
    out = wp.empty(n, dtype=dtype, device=device)
    if n > 0:
        f = wp.array(values, dtype=dtype, device=device)
        p = wp.array(np.ascontiguousarray(points, dtype=np.float32), dtype=wp.vec3, device=device)
        launch(_SAMPLERS[dtype], n, [f, wp.vec3i(*grid.dims), wp.vec3(*grid.origin), 1.0 / grid.h, p, zero, out],
               device, gather=True)
    return out.numpy()
