"""Sparse work lists of the grid solver: the separable dilation behind the liquid's band."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from embrun import backend, launch
from embrun.grid import active
from embrun.launch import split as splitting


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
    threads = launch.cpu_threads()
    yield
    launch.set_cpu_threads(threads)


@pytest.mark.parametrize("radius", [1, 2, 4])
@pytest.mark.parametrize("split", [False, True])
def test_dilation_matches_a_direct_one(monkeypatch, radius, split):
    """Non-cubic dims, so that a mix-up of the axes or of the row numbering shows; split:
    the rows in small chunks on 2 threads."""
    backend.init()
    launch.set_cpu_threads(2)
    monkeypatch.setattr(splitting, "MIN_CHUNK", 4)
    monkeypatch.setattr(active, "launch", lambda *a, gather=False: launch.launch(*a, gather=gather,
                                                                                split=split if gather else None))
    dims = (23, 9, 14)  # x, y, z
    rng = np.random.default_rng(radius)
    mask = (rng.random(dims[::-1]) < 0.01).astype(np.int32)
    mask[0, 0, 0] = mask[-1, -1, -1] = 1  # corners: the window is cut at the edges
    m = wp.array(mask.ravel(), dtype=wp.int32, device="cpu")
    active.dilate(m, wp.zeros_like(m), dims, radius, "cpu")
    np.testing.assert_array_equal(m.numpy().reshape(mask.shape), _dilate_numpy(mask, radius))


def _solid_face_nodes_numpy(solid: np.ndarray, walls: bool) -> np.ndarray:
    """Nodes (z, y, x; one more per axis than cells) owning a face with a solid cell (or,
    with walls, the outside) on either side."""
    nz, ny, nx = solid.shape
    padded = np.pad(solid, 1, constant_values=walls)  # cell (z, y, x) at [z + 1, y + 1, x + 1]
    out = np.zeros((nz + 1, ny + 1, nx + 1), dtype=bool)
    for z, y, x in np.ndindex(out.shape):
        for a, (dz, dy, dx) in enumerate(((0, 0, 1), (0, 1, 0), (1, 0, 0))):  # axes x, y, z
            if (x, y, z)[a] > (nx, ny, nz)[a] or any((x, y, z)[b] >= (nx, ny, nz)[b] for b in range(3) if b != a):
                continue  # no face of this axis at this node
            if padded[z + 1, y + 1, x + 1] or padded[z + 1 - dz, y + 1 - dy, x + 1 - dx]:
                out[z, y, x] = True
    return out


@pytest.mark.parametrize("walls", [True, False])
def test_solid_nodes_are_the_nodes_owning_a_solid_face(walls):
    """The free-slip list of the grid solver: every node with a face on a wall or next to a
    solid cell, no other (checked against a direct count on a grid with a solid block)."""
    from embrun.grid.mac import SOLID, MACGrid

    backend.init()
    dims = (7, 5, 6)  # x, y, z
    g = MACGrid((0.0, 0.0, 0.0), 0.1, dims, walls, "cpu")
    solid = np.zeros(dims[::-1], dtype=bool)
    solid[1:3, 2:4, 3:5] = True  # z, y, x
    g.flags.assign(np.where(solid, SOLID, 0).ravel().astype(np.int32))
    nodes = active.SolidNodes(g).build()
    got = np.zeros(tuple(d + 1 for d in dims[::-1]), dtype=bool).ravel()
    got[nodes.indices.numpy()[: nodes.count]] = True
    want = _solid_face_nodes_numpy(solid, walls)
    np.testing.assert_array_equal(got.reshape(want.shape), want)
    assert want.sum() >= 20
