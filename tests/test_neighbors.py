"""CellGrid: neighbour sets from the 27 cells equal brute force; sort contracts."""

import numpy as np
import warp as wp

from embrun.neighbors import CellGrid, GridInfo, cell_coord, cell_index, cell_inside


@wp.kernel
def _count_pairs(x: wp.array(dtype=wp.vec3), grid: GridInfo, radius: float,
                 mask: wp.array2d(dtype=wp.int32)):
    i = wp.tid()
    c = cell_coord(x[i], grid)
    for dz in range(-1, 2):
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                cc = c + wp.vec3i(dx, dy, dz)
                if cell_inside(cc, grid):
                    ci = cell_index(cc, grid)
                    for k in range(grid.cell_start[ci], grid.cell_end[ci]):
                        if wp.length(x[i] - x[k]) < radius:
                            mask[i, k] = mask[i, k] + 1


def test_neighbour_sets_equal_brute_force():
    rng = np.random.default_rng(0)
    n, radius = 1500, 0.1
    pts = rng.uniform(-0.05, 1.05, size=(n, 3)).astype(np.float32)  # some outside: clamped
    grid = CellGrid((0, 0, 0), (1.0, 0.8, 1.0), radius, n, "cpu")
    x = wp.array(pts, dtype=wp.vec3)
    grid.build(x, n)
    order = grid.order.numpy()[:n].copy()
    assert np.array_equal(np.sort(order), np.arange(n))
    grid.reorder(x)
    xs = x.numpy()
    np.testing.assert_array_equal(xs, pts[order])
    mask = wp.zeros((n, n), dtype=wp.int32)
    wp.launch(_count_pairs, dim=n, inputs=[x, grid.info, radius, mask])
    found = mask.numpy()
    assert found.max() == 1  # each pair seen exactly once
    d = np.linalg.norm(xs[:, None, :] - xs[None, :, :], axis=2)
    np.testing.assert_array_equal(found == 1, d < radius)


def test_cells_partition_sorted_slots():
    rng = np.random.default_rng(3)
    n = 800
    pts = rng.uniform(0, 1, size=(n, 3)).astype(np.float32)
    grid = CellGrid((0, 0, 0), (1, 1, 1), 0.13, n, "cpu")
    grid.build(wp.array(pts, dtype=wp.vec3), n)
    s, e = grid.cell_start.numpy(), grid.cell_end.numpy()
    assert (e - s).sum() == n
    order = grid.order.numpy()[:n]
    c = np.minimum((pts / 0.13).astype(int), np.array(grid.dims) - 1)
    lin = c[:, 0] + grid.dims[0] * (c[:, 1] + grid.dims[1] * c[:, 2])
    for cell in np.nonzero(e > s)[0]:
        assert set(order[s[cell]:e[cell]]) == set(np.nonzero(lin == cell)[0])
