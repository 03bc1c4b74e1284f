"""The coarse grid's Warp G2P/P2G kernels (embrun.hybrid.trilinear) give the same bits as the
NumPy trilinear stencil they replaced (written out here as the reference), on cell- and
face-centred arrays, with points outside the grid and non-finite points clamped."""

import numpy as np
import pytest

from embrun.hybrid.coupling import CoarseGrid


def _corners(points, shape, lo, dx, offset):
    """The 8 (flat index, weight) pairs of each point's trilinear stencil (NumPy reference)."""
    g = (np.asarray(points, np.float64) - lo) / dx - offset
    n = np.asarray(shape)
    g = np.clip(np.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0), 0.0, n - 1.0)
    i0 = np.minimum(np.floor(g).astype(np.int64), np.maximum(n - 2, 0))
    f = g - i0
    top = n - 1
    axes = [((np.minimum(i0[:, k], top[k]), 1.0 - f[:, k]), (np.minimum(i0[:, k] + 1, top[k]), f[:, k]))
            for k in range(3)]
    for ix, wx in axes[0]:
        for iy, wy in axes[1]:
            wxy = wx * wy
            for iz, wz in axes[2]:
                yield (ix * shape[1] + iy) * shape[2] + iz, wxy * wz


def _points(rng, n):
    p = rng.uniform(-0.2, 1.2, size=(n, 3))
    p[:3] = [np.nan, np.inf, -np.inf]
    return p


@pytest.mark.parametrize("axis", [None, 0, 1, 2])
def test_sample_and_splat_match_the_numpy_stencil(axis):
    """Sampling and splatting on the cells (axis None) and each face array: identical bits."""
    rng = np.random.default_rng(3)
    grid = CoarseGrid([0.0, 0.0, 0.0], [1.0, 0.7, 0.9], 0.1)
    shape = grid.dims if axis is None else grid.u[axis].shape
    arr = rng.normal(size=shape)
    pts, vals = _points(rng, 500), rng.normal(size=500)
    off = np.full(3, 0.5)
    if axis is not None:
        off[axis] = 0.0
    ref = np.zeros(len(pts))
    sw_ref, swv_ref = np.zeros(arr.size), np.zeros(arr.size)
    for idx, w in _corners(pts, shape, grid.lo, grid.dx, off):
        ref += w * arr.reshape(-1)[idx]
        sw_ref += np.bincount(idx, weights=w, minlength=arr.size)
        swv_ref += np.bincount(idx, weights=w * vals, minlength=arr.size)
    assert np.array_equal(grid.sample_array(arr, pts, axis), ref)
    if axis is not None:
        sw, swv = grid.splat(pts, vals, axis)
        assert np.array_equal(sw.reshape(-1), sw_ref)
        assert np.array_equal(swv.reshape(-1), swv_ref)


def test_velocity_is_the_three_face_samples():
    rng = np.random.default_rng(4)
    grid = CoarseGrid([0.0, 0.0, 0.0], [1.0, 0.7, 0.9], 0.1)
    grid.u = [rng.normal(size=u.shape) for u in grid.u]
    pts = _points(rng, 300)
    v = grid.sample_velocity(pts)
    for a in range(3):
        assert np.array_equal(v[:, a], grid.sample_array(grid.u[a], pts, a))
