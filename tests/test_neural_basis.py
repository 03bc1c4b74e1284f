"""The continuous convolution's basis (embrun.neural.basis): the sparse matrix the Warp kernels
build is the normalised window x trilinear weight of its definition, and its gradient is the
transposed product; the convolution and the flow embedding, computed block by block of targets,
are the same as on the whole graph."""

from __future__ import annotations

import numpy as np
import torch

from embrun.neural.basis import ConvBasis
from embrun.neural.graph import radius_graph
from embrun.neural.layers import ContinuousConv, FlowEmbedding


def dense_basis(q: np.ndarray, p: np.ndarray, radius: float, size: int) -> np.ndarray:
    """(targets, size^3, sources), float64, straight from the definition: per pair nearer than
    the radius, the poly6 window (1 - |u|^2)^3 times the trilinear weight of each filter grid
    point of the cell holding u = (p_j - q_i) / R, over the target's window sum."""
    out = np.zeros((len(q), size**3, len(p)))
    h = 0.5 * (size - 1)
    for i in range(len(q)):
        u = (p - q[i]) / radius
        near = np.flatnonzero(np.einsum("ij,ij->i", u, u) < 1.0)
        for j in near:
            g = (np.clip(u[j], -1, 1) + 1) * h
            base = np.minimum(np.floor(g).astype(int), size - 2)
            frac = g - base
            window = (1.0 - u[j] @ u[j]) ** 3
            for corner in range(8):
                bits = np.array([corner & 1, (corner >> 1) & 1, corner >> 2])
                w = np.prod(np.where(bits == 1, frac, 1.0 - frac)) * window
                c = base + bits
                out[i, c[0] + size * (c[1] + size * c[2]), j] += w
        total = sum((1.0 - u[j] @ u[j]) ** 3 for j in near)
        out[i] /= max(total, 1e-12)
    return out


def test_basis_is_the_normalised_window_times_trilinear_weights():
    """Between two random point sets, for filter grids of 3 and 4 points per axis: the gather
    equals the dense definition applied to random features (float32 rounding), every target's
    weights sum to 1 over cells and sources (where it has a neighbour), and the window sums are
    the definition's."""
    rng = np.random.default_rng(7)
    q, p = rng.random((60, 3)), rng.random((90, 3))
    for size in (3, 4):
        graph = radius_graph(q, p, 0.3)
        basis = ConvBasis(graph, size)
        want = dense_basis(q, p, 0.3, size)
        f = rng.standard_normal((len(p), 5))
        got = basis.gather(torch.from_numpy(f).float()).numpy().reshape(len(q), size**3, 5)
        np.testing.assert_allclose(got, np.einsum("icj,jk->ick", want, f), atol=2e-6)
        has = want.sum(axis=(1, 2)) > 0
        assert has.sum() > 50
        np.testing.assert_allclose(want.sum(axis=(1, 2))[has], 1.0)
        d2 = ((p[None] - q[:, None]) ** 2).sum(-1) / 0.3**2
        np.testing.assert_allclose(basis.window_sum.numpy(), (np.clip(1 - d2, 0, None) ** 3).sum(1), rtol=1e-5)


def test_basis_gradient_is_the_transposed_product():
    """d(sum(G * gather(f)))/df = M^T G for the basis matrix M (the custom backward)."""
    rng = np.random.default_rng(8)
    x = rng.random((80, 3))
    basis = ConvBasis(radius_graph(x, x, 0.35), 3)
    f = torch.from_numpy(rng.standard_normal((80, 4))).float().requires_grad_()
    out = basis.gather(f)
    g = torch.from_numpy(rng.standard_normal(tuple(out.shape))).float()
    (grad,) = torch.autograd.grad((out * g).sum(), f)
    dense = dense_basis(x, x, 0.35, 3).reshape(80 * 27, 80)
    want = dense.T @ g.numpy().reshape(80 * 27, 4).astype(np.float64)
    np.testing.assert_allclose(grad.numpy(), want, atol=2e-5)


def test_convolution_in_blocks_is_the_convolution_on_the_whole_graph():
    """ContinuousConv works through the targets in blocks (several here): outputs and gradients
    (features, filter weights) equal the filters on the whole graph's gathered features."""
    rng = np.random.default_rng(9)
    x = rng.random((700, 3))
    basis = ConvBasis(radius_graph(x, x, 0.12), 3)
    assert len(basis.blocks) == 3 and sum(b.matrix.shape[0] for b in basis.blocks) == 700 * 27
    torch.manual_seed(1)
    conv = ContinuousConv(5, 7, 3)
    f = torch.from_numpy(rng.standard_normal((700, 5))).float().requires_grad_()
    whole, blocked = conv.filters(basis.gather(f)), conv(f, basis)
    np.testing.assert_allclose(blocked.detach().numpy(), whole.detach().numpy(), atol=1e-6)
    g = torch.from_numpy(rng.standard_normal((700, 7))).float()
    for a, b in zip(torch.autograd.grad((blocked * g).sum(), [f, conv.filters.weight]),
                    torch.autograd.grad((whole * g).sum(), [f, conv.filters.weight]), strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-5)


def test_flow_embedding_in_blocks_is_the_max_over_the_concatenated_edges():
    """FlowEmbedding (first layer per particle, edges in blocks of targets; several blocks here)
    equals its definition, max over each target's edges of MLP(f_i, g_j, u_ij) on the
    concatenated edge features, with zeros for a target without edges; so do the gradients."""
    rng = np.random.default_rng(10)
    q, p = rng.random((1300, 3)), rng.random((900, 3))
    q[0] = 5.0   # no neighbour
    cross = radius_graph(q, p, 0.1)
    assert len(cross.blocks(FlowEmbedding.BLOCK_TARGETS)) == 3
    torch.manual_seed(2)
    flow = FlowEmbedding(4, 6)
    now = torch.from_numpy(rng.standard_normal((1300, 4))).float().requires_grad_()
    before = torch.from_numpy(rng.standard_normal((900, 4))).float().requires_grad_()
    edge = torch.cat([now[cross.target], before[cross.source], cross.offset / cross.radius], dim=1)
    h = flow.net(edge)
    want = torch.zeros(1300, 6).scatter_reduce(0, cross.target[:, None].expand_as(h), h, reduce="amax")
    got = flow(now, before, cross)
    np.testing.assert_allclose(got.detach().numpy(), want.detach().numpy(), atol=1e-5)
    assert float(got[0].detach().abs().max()) == 0.0 and float(got.detach().abs().max()) > 0.1
    g = torch.from_numpy(rng.standard_normal((1300, 6))).float()
    for a, b in zip(torch.autograd.grad((got * g).sum(), [now, before]),
                    torch.autograd.grad((want * g).sum(), [now, before]), strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-4)
