"""SPH kernels: normalisation, gradient antisymmetry, gradient = dW/dr, Warp = NumPy."""

import numpy as np
import pytest
import warp as wp

from embrun.sph.kernels import KERNEL_IDS, dw_numpy, grad_numpy, kernel_grad, kernel_w, kernel_w_dwr, w_numpy

KERNELS = list(KERNEL_IDS)
H = 0.04


@pytest.mark.parametrize("kernel", KERNELS)
def test_integral_is_one(kernel):
    h = H / 40.0
    g = (np.arange(-40, 41)) * h
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    total = w_numpy(np.sqrt(x * x + y * y + z * z), H, kernel).sum() * h**3
    assert abs(total - 1.0) < 1e-3


@pytest.mark.parametrize("kernel", KERNELS)
def test_gradient_antisymmetric_and_finite_difference(kernel):
    rng = np.random.default_rng(1)
    d = rng.uniform(-H, H, size=(500, 3))
    d = d[(np.linalg.norm(d, axis=1) < 0.98 * H) & (np.linalg.norm(d, axis=1) > 0.02 * H)]
    g = grad_numpy(d, H, kernel)
    np.testing.assert_allclose(grad_numpy(-d, H, kernel), -g, atol=1e-12)
    eps = 1e-7
    fd = np.stack(
        [
            (w_numpy(np.linalg.norm(d + eps * e, axis=1), H, kernel)
             - w_numpy(np.linalg.norm(d - eps * e, axis=1), H, kernel)) / (2 * eps)
            for e in np.eye(3)
        ],
        axis=1,
    )
    scale = np.abs(g).max()
    assert np.abs(fd - g).max() < 1e-5 * scale


@wp.kernel
def _eval(d: wp.array(dtype=wp.vec3), H: float, kind: int, w: wp.array(dtype=float),
          g: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    w[i] = kernel_w(wp.length(d[i]), H, kind)
    g[i] = kernel_grad(d[i], H, kind)


@pytest.mark.parametrize("kernel", KERNELS)
def test_warp_matches_numpy(kernel):
    rng = np.random.default_rng(2)
    d = rng.uniform(-1.1 * H, 1.1 * H, size=(300, 3)).astype(np.float32)
    w = wp.zeros(300, dtype=float)
    g = wp.zeros(300, dtype=wp.vec3)
    wp.launch(_eval, dim=300, inputs=[wp.array(d, dtype=wp.vec3), H, KERNEL_IDS[kernel], w, g])
    wn = w_numpy(np.linalg.norm(d.astype(np.float64), axis=1), H, kernel)
    np.testing.assert_allclose(w.numpy(), wn, rtol=2e-5, atol=1e-6 * wn.max())
    gn = grad_numpy(d.astype(np.float64), H, kernel)
    np.testing.assert_allclose(g.numpy(), gn, rtol=2e-4, atol=2e-5 * np.abs(gn).max())


@pytest.mark.parametrize("name", sorted(KERNEL_IDS))
def test_combined_value_and_derivative_match(name):
    """kernel_w_dwr (used by the neighbour-list build) equals (W, W'/r) of the separate ones."""
    @wp.kernel
    def both(r: wp.array(dtype=float), H: float, kind: int, out: wp.array(dtype=wp.vec2)):
        i = wp.tid()
        out[i] = kernel_w_dwr(r[i], H, kind)

    H = 0.04
    r = np.linspace(1e-4, 0.999 * H, 500).astype(np.float32)
    out = wp.zeros(len(r), dtype=wp.vec2, device="cpu")
    wp.launch(both, len(r), [wp.array(r, device="cpu"), H, KERNEL_IDS[name], out], device="cpu")
    out = out.numpy()
    np.testing.assert_allclose(out[:, 0], w_numpy(r, H, name), rtol=1e-4, atol=1e-6 * w_numpy(0.0, H, name))
    dwr = dw_numpy(r, H, name) / r
    np.testing.assert_allclose(out[:, 1], dwr, rtol=1e-4, atol=1e-6 * np.abs(dwr).max())
