"""CellGrid: neighbour sets from the 27 cells equal brute force; sort contracts."""

import numpy as np
import warp as wp

from embrun.neighbors import CellGrid, GridInfo, cell_coord, cell_index, cell_inside, support_row_range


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


@wp.kernel
def _count_pairs_trimmed(x: wp.array(dtype=wp.vec3), grid: GridInfo, radius: float,
                         mask: wp.array2d(dtype=wp.int32), scanned: wp.array(dtype=wp.int32)):
    i = wp.tid()
    c = cell_coord(x[i], grid)
    for row in range(9):
        slots = support_row_range(x[i], c, row, grid, radius)
        for k in range(slots[0], slots[1]):
            scanned[i] = scanned[i] + 1
            if wp.length(x[i] - x[k]) < radius:
                mask[i, k] = mask[i, k] + 1


def test_support_trimmed_rows_keep_every_neighbour():
    """The trimmed row ranges find every pair (points outside the grid included: they are
    clamped into border cells) and scan fewer candidates than the full 27 cells."""
    rng = np.random.default_rng(1)
    n, radius = 2000, 0.1
    pts = rng.uniform(-0.08, 1.08, size=(n, 3)).astype(np.float32)
    grid = CellGrid((0, 0, 0), (1.0, 0.8, 1.0), radius, n, "cpu")
    x = wp.array(pts, dtype=wp.vec3)
    grid.build(x, n)
    grid.reorder(x)
    xs = x.numpy()
    mask = wp.zeros((n, n), dtype=wp.int32)
    scanned = wp.zeros(n, dtype=wp.int32)
    wp.launch(_count_pairs_trimmed, dim=n, inputs=[x, grid.info, radius, mask, scanned])
    d = np.linalg.norm(xs[:, None, :] - xs[None, :, :], axis=2)
    np.testing.assert_array_equal(mask.numpy() == 1, d < radius)
    full = wp.zeros((n, n), dtype=wp.int32)
    wp.launch(_count_pairs, dim=n, inputs=[x, grid.info, radius, full])
    inside = np.all((xs > 0.1) & (xs < [0.9, 0.7, 0.9]), axis=1)
    cells = np.minimum((xs / radius).astype(int), np.array(grid.dims) - 1)
    lin = cells[:, 0] + grid.dims[0] * (cells[:, 1] + grid.dims[1] * cells[:, 2])
    counts = np.bincount(lin, minlength=grid.num_cells).reshape(grid.dims[::-1])
    # candidates of the untrimmed 27-cell scan, for interior points
    full_scan = np.array([counts[z - 1:z + 2, y - 1:y + 2, x_ - 1:x_ + 2].sum()
                          for x_, y, z in cells[inside]])
    assert scanned.numpy()[inside].sum() < 0.85 * full_scan.sum()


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


def test_fluid_lists_equal_brute_force_and_grow():
    """The stored lists (index, m_j grad W_ij), the density sum and the alpha sums equal a
    NumPy brute force, also when the initial capacity is far too small (the lists grow)."""
    from embrun.sph.fluid_neighbours import FluidNeighbours
    from embrun.sph.kernels import KERNEL_IDS, grad_numpy, w_numpy

    rng = np.random.default_rng(5)
    n, H = 1200, 0.12
    pts = rng.uniform(0.0, 1.0, size=(n, 3)).astype(np.float32)
    pts[:40] = pts[40:80] + 1e-3 * rng.standard_normal((40, 3)).astype(np.float32)  # crowded pairs
    masses = rng.uniform(0.5, 2.0, n).astype(np.float32)  # unequal masses, as in the hybrid band
    grid = CellGrid((0, 0, 0), (1, 1, 1), H, n, "cpu")
    x = wp.array(pts, dtype=wp.vec3)
    m = wp.array(masses, dtype=float)
    grid.build(x, n)
    grid.reorder(x, m)
    lists = FluidNeighbours(n, 3, "cpu")
    rho = wp.zeros(n, dtype=float)
    lists.build(grid, x, m, n, H, KERNEL_IDS["cubic"], rho)
    xs, ms = x.numpy().astype(np.float64), m.numpy().astype(np.float64)
    xij = xs[:, None, :] - xs[None, :, :]
    r = np.linalg.norm(xij, axis=2)
    near = (r < H) & ~np.eye(n, dtype=bool)
    assert lists.capacity >= near.sum(axis=1).max() + 1 > 3  # it grew, with room for i itself
    count, index = lists.count.numpy(), lists.index.numpy().reshape(n, lists.capacity)
    mgrad = lists.mass_gradients()
    np.testing.assert_array_equal(count, near.sum(axis=1))
    np.testing.assert_array_equal(lists.total.numpy(), near.sum(axis=1))
    scale = np.abs(ms[:, None] * grad_numpy(np.array([[0.3 * H, 0, 0]]), H, "cubic")).max()
    for i in range(n):
        js = index[i, : count[i]]
        assert sorted(js) == list(np.nonzero(near[i])[0])
        want = ms[js, None] * grad_numpy(xij[i, js], H, "cubic")
        np.testing.assert_allclose(mgrad[i, : count[i]], want, rtol=1e-4, atol=1e-5 * scale)
    rho_ref = (ms[None, :] * w_numpy(r, H, "cubic") * (r < H)).sum(axis=1)
    np.testing.assert_allclose(rho.numpy(), rho_ref, rtol=1e-4)
    g = ms[None, :, None] * grad_numpy(xij.reshape(-1, 3), H, "cubic").reshape(n, n, 3) * near[..., None]
    np.testing.assert_allclose(lists.grad_sum.numpy(), g.sum(axis=1), rtol=1e-3, atol=1e-3 * np.abs(g.sum(1)).max())


def test_cell_ranges_from_sorted_keys_cover_every_cell():
    """cell_end is cell_start one entry on (one array): ranges tile 0..n in cell order, also
    with empty cells at both ends, points outside the grid, and no particle at all."""
    rng = np.random.default_rng(7)
    n = 500
    pts = rng.uniform(0.3, 1.2, size=(n, 3)).astype(np.float32)  # low cells empty, some outside
    grid = CellGrid((0, 0, 0), (1, 1, 1), 0.1, n, "cpu")
    grid.build(wp.array(pts, dtype=wp.vec3), n)
    s, e = grid.cell_start.numpy(), grid.cell_end.numpy()
    assert s[0] == 0 and e[-1] == n
    np.testing.assert_array_equal(s[1:], e[:-1])
    c = np.minimum((pts / 0.1).astype(int), np.array(grid.dims) - 1)
    lin = c[:, 0] + grid.dims[0] * (c[:, 1] + grid.dims[1] * c[:, 2])
    np.testing.assert_array_equal(e - s, np.bincount(lin, minlength=grid.num_cells))
    grid.build(wp.array(pts, dtype=wp.vec3), 0)
    assert not grid.cell_start.numpy().any() and not grid.cell_end.numpy().any()


def test_counting_sort_equals_the_radix_sort():
    """The CPU counting sort and the radix sort (the GPU's) give the same stable order and
    cell ranges: clustered points (many per cell, many empty cells), some off the grid,
    and a rebuild with fewer particles."""
    rng = np.random.default_rng(3)
    n = 5000
    pts = np.concatenate([rng.normal(0.3, 0.05, (n // 2, 3)), rng.uniform(-0.1, 1.1, (n - n // 2, 3))])
    x = wp.array(pts.astype(np.float32), dtype=wp.vec3)
    grids = [CellGrid((0, 0, 0), (1.0, 0.7, 0.9), 0.05, n, "cpu") for _ in range(2)]
    grids[1].counting_sort = False
    for count in (n, 1234, 0):
        for g in grids:
            g.build(x, count)
        np.testing.assert_array_equal(grids[0].order.numpy()[:count], grids[1].order.numpy()[:count])
        np.testing.assert_array_equal(grids[0].cell_start.numpy(), grids[1].cell_start.numpy())
        np.testing.assert_array_equal(grids[0].cell_end.numpy(), grids[1].cell_end.numpy())
        keys = np.array([_key(p, grids[0]) for p in pts[:count]], dtype=np.int64)
        np.testing.assert_array_equal(grids[0].order.numpy()[:count], np.argsort(keys, kind="stable"))


def _key(p: np.ndarray, g: CellGrid) -> int:
    inv = np.float32(1.0 / g.cell_size)  # as the kernel: times the inverse cell size
    c = np.clip(np.floor((p.astype(np.float32) - np.asarray(g.origin, np.float32)) * inv),
                0, np.asarray(g.dims) - 1).astype(np.int64)
    return int(c[0] + g.dims[0] * (c[1] + g.dims[1] * c[2]))
