"""Close pairs of points in NumPy (a hashed uniform grid), for importing point files.

:func:`pairs_within` finds every pair (a_i, b_j) closer than ``r``: the points of ``b``
are sorted by the key of their grid cell (cell size ``r``) and each point of ``a`` looks
up the 27 cells around its own with ``searchsorted``. No SciPy (not a dependency) and no
Warp: io sits below the layer of :mod:`embrun.neighbors`. :func:`nearest_spacing` is the
median distance from a point to its nearest neighbour.
"""

from __future__ import annotations

import itertools

import numpy as np

_OFFSETS = np.array(list(itertools.product((-1, 0, 1), repeat=3)), dtype=np.int64)


def pairs_within(a: np.ndarray, b: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i, j, distance) of every pair with ``|a[i] - b[j]| < r``, i ascending."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if len(a) == 0 or len(b) == 0 or not r > 0:
        return empty
    lo = np.minimum(a.min(axis=0), b.min(axis=0))
    ca = np.floor((a - lo) / r).astype(np.int64) + 1   # +1: the offsets stay >= 0
    cb = np.floor((b - lo) / r).astype(np.int64) + 1
    dims = np.maximum(ca.max(axis=0), cb.max(axis=0)) + 2

    def key(c: np.ndarray) -> np.ndarray:
        return (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]

    order = np.argsort(key(cb), kind="stable")
    sorted_keys = key(cb)[order]
    parts_i, parts_j = [], []
    rows = np.arange(len(a))
    for off in _OFFSETS:
        k = key(ca + off)
        start = np.searchsorted(sorted_keys, k, "left")
        count = np.searchsorted(sorted_keys, k, "right") - start
        total = int(count.sum())
        if total == 0:
            continue
        first = np.repeat(np.cumsum(count) - count, count)
        parts_i.append(np.repeat(rows, count))
        parts_j.append(order[np.repeat(start, count) + np.arange(total) - first])
    if not parts_i:
        return empty
    i, j = np.concatenate(parts_i), np.concatenate(parts_j)
    d = np.linalg.norm(a[i] - b[j], axis=1)
    keep = d < r
    i, j, d = i[keep], j[keep], d[keep]
    by_i = np.argsort(i, kind="stable")
    return i[by_i], j[by_i], d[by_i]


def nearest_spacing(points: np.ndarray) -> float | None:
    """The median distance from a point to its nearest other point (None: fewer than two
    distinct points). The search radius starts at the mean spacing a uniform filling of
    the bounding box would have and doubles until most points find a neighbour."""
    p = np.unique(np.asarray(points, dtype=np.float64), axis=0)
    if len(p) < 2:
        return None
    extent = np.ptp(p, axis=0)
    size = max(float(np.prod(extent[extent > 0]) / len(p)) ** (1.0 / max(int(np.sum(extent > 0)), 1)),
               1e-12 * float(extent.max()))
    r = size
    while True:
        i, _, d = pairs_within(p, p, r)
        keep = d > 0
        i, d = i[keep], d[keep]
        if len(np.unique(i)) >= len(p) / 2 or r > 2 * float(extent.max()):
            break
        r *= 2
    if len(i) == 0:
        return None
    nearest = np.full(len(p), np.inf)
    np.minimum.at(nearest, i, d)
    return float(np.median(nearest[np.isfinite(nearest)]))
