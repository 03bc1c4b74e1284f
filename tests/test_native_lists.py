"""The native CPU list build and boundary sums (embrun.sph.native_lists) give what the Warp
kernels give: the same list entries in the same order, the same neighbour counts, and sums
equal to rounding; with the AVX-512 scan and with its scalar loop; and both equal brute force."""

import numpy as np
import pytest
import warp as wp

from embrun.neighbors import CellGrid
from embrun.sph.boundary import Boundary
from embrun.sph.fluid_neighbours import FluidNeighbours
from embrun.sph.kernels import KERNEL_IDS, grad_numpy, w_numpy

CUBIC = KERNEL_IDS["cubic"]


def _particles(n: int, H: float, seed: int):
    """n jittered particles at a quarter of the support apart (rows of ~200 candidates,
    ~200 neighbours: many 16-wide blocks and lists far past their first capacity), plus a
    few coincident pairs, sorted into a cell grid; random masses and velocities."""
    rng = np.random.default_rng(seed)
    side = int(round(n ** (1 / 3)))
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = (g + 0.5 + 0.3 * rng.standard_normal(g.shape)) * 0.25 * H
    pts[:10] = pts[10:20]  # coincident pairs: r = 0, W(0) and no gradient
    lo, hi = pts.min(0) - H, pts.max(0) + H
    n = len(pts)
    grid = CellGrid(lo, hi, H, n, "cpu")
    x = wp.array(pts.astype(np.float32), dtype=wp.vec3)
    m = wp.array(rng.uniform(0.5, 2.0, n).astype(np.float32), dtype=float)
    v = wp.array(rng.standard_normal((n, 3)).astype(np.float32), dtype=wp.vec3)
    grid.build(x, n)
    grid.reorder(x, m, v)
    return grid, x, m, v, n


def _build(grid, x, m, v, n, H, native: bool, simd: bool):
    lists = FluidNeighbours(n, 8, "cpu")
    lists.native, lists.simd = native, simd
    rho = wp.zeros(n, dtype=float)
    lists.build(grid, x, m, n, H, CUBIC, rho, v.view(float).flatten())
    return lists, rho


@pytest.mark.parametrize("simd", [True, False], ids=["simd", "scalar"])
def test_native_lists_equal_the_warp_kernel(simd):
    H = 0.1
    grid, x, m, v, n = _particles(12**3, H, seed=11)
    ref, rho_ref = _build(grid, x, m, v, n, H, native=False, simd=True)
    got, rho = _build(grid, x, m, v, n, H, native=True, simd=simd)
    assert got.capacity == ref.capacity > 8  # both grew the same way
    count = ref.count.numpy()
    assert count.max() > 150
    np.testing.assert_array_equal(got.count.numpy(), count)
    np.testing.assert_array_equal(got.total.numpy(), ref.total.numpy())
    cap = ref.capacity
    a, b = got.index.numpy().reshape(n, cap), ref.index.numpy().reshape(n, cap)
    ga, gb = got.mass_gradients(), ref.mass_gradients()
    scale = np.abs(gb).max()
    for i in range(n):
        np.testing.assert_array_equal(a[i, : count[i]], b[i, : count[i]])
        np.testing.assert_allclose(ga[i, : count[i]], gb[i, : count[i]], rtol=1e-5, atol=1e-6 * scale)
    np.testing.assert_allclose(rho.numpy(), rho_ref.numpy(), rtol=1e-5)
    for name in ("grad_sum", "grad_sq", "divergence"):
        want = getattr(ref, name).numpy()
        np.testing.assert_allclose(getattr(got, name).numpy(), want, rtol=1e-4, atol=1e-5 * np.abs(want).max())


def test_native_divergence_equals_brute_force():
    """sum_j m_j (v_i - v_j) . grad W_ij over the fluid neighbours, against NumPy."""
    H = 0.1
    grid, x, m, v, n = _particles(8**3, H, seed=4)
    lists, _ = _build(grid, x, m, v, n, H, native=True, simd=True)
    xs, ms, vs = (a.numpy().astype(np.float64) for a in (x, m, v))
    xij = xs[:, None, :] - xs[None, :, :]
    r = np.linalg.norm(xij, axis=2)
    near = (r < H) & ~np.eye(n, dtype=bool)
    g = ms[None, :, None] * grad_numpy(xij.reshape(-1, 3), H, "cubic").reshape(n, n, 3) * near[..., None]
    want = np.einsum("ijk,ijk->i", g, vs[:, None, :] - vs[None, :, :])
    np.testing.assert_allclose(lists.divergence.numpy(), want, rtol=1e-3, atol=1e-4 * np.abs(want).max())


def test_native_boundary_sums_equal_the_warp_kernel_and_brute_force():
    """Boundary density, gradient sum and count for fluid particles at a wall of boundary
    particles (and some far from it, which the near-cell flags skip)."""
    H = 0.1
    rng = np.random.default_rng(2)
    wall = np.stack(np.meshgrid(np.arange(0, 1, 0.025), np.arange(0, 1, 0.025), np.arange(-0.1, 0, 0.025),
                                indexing="ij"), -1).reshape(-1, 3)
    wall = wall + 0.002 * rng.standard_normal(wall.shape)
    vol = np.full(len(wall), 0.025**3)
    fluid = rng.uniform((0.1, 0.1, 0.0), (0.9, 0.9, 0.6), size=(3000, 3)).astype(np.float32)
    fluid[:5] = wall[100:105]  # on top of boundary particles: r = 0
    b = Boundary(wall, vol, (-0.2, -0.2, -0.3), (1.2, 1.2, 0.8), H, CUBIC, 1000.0, "cpu")
    x = wp.array(fluid, dtype=wp.vec3)
    n = len(fluid)
    out = {}
    for native in (True, False):
        b.native = native
        rho, gb = wp.full(n, 7.0, dtype=float), wp.zeros(n, dtype=wp.vec3)
        count = wp.full(n, 3, dtype=wp.int32)
        b.add_sums(x, n, rho, gb, count)
        out[native] = (rho.numpy(), gb.numpy(), count.numpy())
    (ra, ga, ca), (rb, gb_, cb) = out[True], out[False]
    np.testing.assert_array_equal(ca, cb)
    np.testing.assert_allclose(ra, rb, rtol=1e-5)
    np.testing.assert_allclose(ga, gb_, rtol=1e-4, atol=1e-5 * np.abs(gb_).max())
    xb, psi = b.x.numpy().astype(np.float64), b.psi.numpy().astype(np.float64)
    d = fluid[:, None, :].astype(np.float64) - xb[None, :, :]
    r = np.linalg.norm(d, axis=2)
    inside = r < H
    np.testing.assert_array_equal(ca, 3 + inside.sum(1))
    assert (inside.sum(1) > 0).sum() > 300 and (inside.sum(1) == 0).sum() > 1000
    np.testing.assert_allclose(ra, 7.0 + (psi[None, :] * w_numpy(r, H, "cubic") * inside).sum(1), rtol=1e-4)
    g = (psi[None, :, None] * grad_numpy(d.reshape(-1, 3), H, "cubic").reshape(d.shape) * inside[..., None]).sum(1)
    np.testing.assert_allclose(ga, g, rtol=1e-3, atol=1e-4 * np.abs(g).max())


def test_native_loops_without_avx512():
    """Compiled for a CPU without AVX-512 (the features switched off: its scan loop is left
    out at compile time), the native build still equals the Warp kernels (a fresh process:
    the module's compile flags are read when it is imported)."""
    import subprocess
    import sys
    from pathlib import Path

    tests = Path(__file__).parent
    code = (
        f"import sys; sys.path.insert(0, {str(tests)!r})\n"
        "import embrun.launch.flags as cf\n"
        "cf.REASSOCIATE += ' -target-feature -avx512f -target-feature -avx512dq'\n"
        "import embrun.sph.native_lists as nl, test_native_lists as t\n"
        "assert '-avx512f' in nl.wp.get_module(nl.__name__).options['cpu_compiler_flags']\n"
        "t.test_native_lists_equal_the_warp_kernel(True)\n"
        "t.test_native_boundary_sums_equal_the_warp_kernel_and_brute_force()\n"
        "print('ok')\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr[-2000:]


def test_warp_kernels_where_the_native_loops_do_not_compile(monkeypatch):
    """If the native module fails to compile, the lists and boundary sums come from the Warp
    kernels (the same values), not an error."""
    import embrun.sph.fluid_neighbours as fn
    import embrun.sph.native_lists as nl

    H = 0.1
    grid, x, m, v, n = _particles(6**3, H, seed=8)
    want, rho_want = _build(grid, x, m, v, n, H, native=False, simd=True)

    def refuse(*args, **kwargs):
        raise RuntimeError("CPU kernel build failed")

    monkeypatch.setattr(nl, "_available", None)
    monkeypatch.setattr(nl.wp, "load_module", refuse)
    monkeypatch.setattr(fn, "build_cubic_lists", None)  # a launch of it would fail
    got, rho = _build(grid, x, m, v, n, H, native=True, simd=True)
    assert nl.available() is False
    np.testing.assert_array_equal(got.count.numpy(), want.count.numpy())
    np.testing.assert_array_equal(rho.numpy(), rho_want.numpy())
