"""Sparse work lists of the grid solver: the separable dilation behind the liquid's band."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from embrun import backend
from embrun.grid import active


def _dilate_numpy(mask: np.ndarray, radius: int) -> np.ndarray:
    """Chebyshev dilation of a (z, y, x) 0/1 array, nothing beyond the edges."""
    nz, ny, nx = mask.shape
    out = np.zeros_like(mask)
    for z, y, x in np.argwhere(mask):
        out[max(0, z - radius) : z + radius + 1, max(0, y - radius) : y + radius + 1,
            max(0, x - radius) : x + radius + 1] = 1
    return out


@pytest.fixture(autouse=True)
def _restore_threads():
    threads = backend.cpu_threads()
    yield
    backend.set_cpu_threads(threads)


@pytest.mark.parametrize("radius", [1, 2, 4])
@pytest.mark.parametrize("split", [False, True])
def test_dilation_matches_a_direct_one(monkeypatch, radius, split):
    """Non-cubic dims, so that a mix-up of the axes or of the row numbering shows; split:
    the rows in small chunks on 2 threads."""
    backend.init()
    backend.set_cpu_threads(2)
    monkeypatch.setattr(backend, "MIN_CHUNK", 4)
    monkeypatch.setattr(active, "launch_gather", lambda *a: backend.launch_gather(*a, split=split))
    dims = (23, 9, 14)  # x, y, z
    rng = np.random.default_rng(radius)
    mask = (rng.random(dims[::-1]) < 0.01).astype(np.int32)
    mask[0, 0, 0] = mask[-1, -1, -1] = 1  # corners: the window is cut at the edges
    m = wp.array(mask.ravel(), dtype=wp.int32, device="cpu")
    active.dilate(m, wp.zeros_like(m), dims, radius, "cpu")
    np.testing.assert_array_equal(m.numpy().reshape(mask.shape), _dilate_numpy(mask, radius))
