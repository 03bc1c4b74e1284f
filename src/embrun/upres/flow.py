"""Bidirectional optical flow between two signed distance fields.

The flow u from A to B carries A's liquid onto B's: phi_B(x + u(x)) = phi_A(x). It is the
minimiser of the Horn & Schunck (1981) energy

    E(u) = sum_x w(x) (phi_B(x + u) - phi_A(x))^2 + alpha |grad u|^2,

with the data term weighted towards A's interface, w = 1 / (1 + (phi_A / band)^2) (an SDF
constrains only the component of u along its normal: the smoothness term carries the
interface's motion along it and inside the liquid). Solved coarse to fine on a pyramid of
2x2x2 averages (Brox et al. 2004 warping): at each level, ``warps`` times, phi_B and its
gradient are sampled at x + u (trilinear), the data term is linearised about that u, and
``iterations`` Jacobi iterations of the Horn-Schunck update

    u <- ubar - w g (r + g . (ubar - u0)) / (alpha + w |g|^2)

(ubar the mean of the 6 neighbours, border cells mirrored; g, r the gradient and residual at
x + u0) move it on; the flow, in cells, is doubled onto the next finer level. All kernels
are gather kernels with ping-pong buffers: the result does not depend on the threads.

The backward flow (B to A) is solved the same way; their consistency is
|u_AB(x) + u_BA(x + u_AB(x))| per cell, reported as its mean over A's interface band.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.upres.checks import check_integer, check_number
from embrun.upres.grid import CellGrid3, cell_of, central_gradient, flat_index, trilinear


@dataclass
class FlowParams:
    #: pyramid levels (each halves the grid; fewer where the grid gets below 4 cells)
    levels: int = 4
    #: linearisations (warps) per level
    warps: int = 3
    #: Jacobi iterations of the Horn-Schunck update per warp
    iterations: int = 30
    #: smoothness weight alpha (phi in cells: |g| is about 1)
    smoothness: float = 1.0
    #: half-width of the data term's weight around A's interface, in cells of each level
    band: float = 2.0

    def check(self) -> None:
        for name in ("levels", "warps", "iterations"):
            check_integer(name, getattr(self, name), 1, 1000)
        for name in ("smoothness", "band"):
            check_number(name, getattr(self, name), 0, strict=True)


@dataclass
class Flow:
    """Forward (A to B) and backward (B to A) flows, (nz, ny, nx, 3) in metres, and their
    consistency error per cell (metres) and as a mean over A's interface band (cells)."""

    forward: np.ndarray
    backward: np.ndarray
    consistency: np.ndarray
    mean_consistency: float


@wp.kernel
def _linearise(start: int, phi_a: wp.array(dtype=float), phi_b: wp.array(dtype=float),
               u: wp.array(dtype=wp.vec3), dims: wp.vec3i, grad: wp.array(dtype=wp.vec3),
               residual: wp.array(dtype=float)):
    # phi_B(x + u) - phi_A(x) and grad phi_B at x + u, the data term linearised about u
    t = wp.tid() + start
    c = cell_of(t, dims)
    q = wp.vec3(float(c[0]), float(c[1]), float(c[2])) + u[t]
    grad[t] = central_gradient(phi_b, dims, q)
    residual[t] = trilinear(phi_b, dims, q, wp.float32(0.0)) - phi_a[t]


@wp.kernel
def _horn_schunck(start: int, u: wp.array(dtype=wp.vec3), u0: wp.array(dtype=wp.vec3),
                  grad: wp.array(dtype=wp.vec3), residual: wp.array(dtype=float),
                  weight: wp.array(dtype=float), alpha: float, dims: wp.vec3i, out: wp.array(dtype=wp.vec3)):
    # Horn-Schunck Jacobi update of the linearised energy (module notes)
    t = wp.tid() + start
    c = cell_of(t, dims)
    i = c[0]
    j = c[1]
    k = c[2]
    ubar = (u[flat_index(i - 1, j, k, dims)] + u[flat_index(i + 1, j, k, dims)]
            + u[flat_index(i, j - 1, k, dims)] + u[flat_index(i, j + 1, k, dims)]
            + u[flat_index(i, j, k - 1, dims)] + u[flat_index(i, j, k + 1, dims)]) / 6.0
    g = grad[t]
    w = weight[t]
    r = residual[t] + wp.dot(g, ubar - u0[t])
    out[t] = ubar - (w * r / (alpha + w * wp.dot(g, g))) * g


@wp.kernel
def _upsample(start: int, coarse: wp.array(dtype=wp.vec3), cdims: wp.vec3i, dims: wp.vec3i,
              out: wp.array(dtype=wp.vec3)):
    # the coarse flow (in coarse cells) at the fine cell centres, in fine cells
    t = wp.tid() + start
    c = cell_of(t, dims)
    q = (wp.vec3(float(c[0]), float(c[1]), float(c[2])) + wp.vec3(0.5)) * 0.5 - wp.vec3(0.5)
    out[t] = 2.0 * trilinear(coarse, cdims, q, wp.vec3(0.0))


@wp.kernel
def _consistency(start: int, fwd: wp.array(dtype=wp.vec3), bwd: wp.array(dtype=wp.vec3), dims: wp.vec3i,
                 out: wp.array(dtype=float)):
    # |u_AB(x) + u_BA(x + u_AB(x))|, in cells
    t = wp.tid() + start
    c = cell_of(t, dims)
    u = fwd[t]
    q = wp.vec3(float(c[0]), float(c[1]), float(c[2])) + u
    out[t] = wp.length(u + trilinear(bwd, dims, q, wp.vec3(0.0)))


def _halve(phi: np.ndarray) -> np.ndarray:
    """2x2x2 averages of a (nz, ny, nx) field (odd sizes padded by their border)."""
    pad = [(0, n % 2) for n in phi.shape]
    p = np.pad(phi, pad, mode="edge")
    nz, ny, nx = (n // 2 for n in p.shape)
    return p.reshape(nz, 2, ny, 2, nx, 2).mean(axis=(1, 3, 5), dtype=np.float64).astype(np.float32)


def _pyramid(phi: np.ndarray, levels: int) -> list[np.ndarray]:
    """phi at each level, finest first, in cells of that level (phi given in finest cells)."""
    out = [phi]
    while len(out) < levels and min(out[-1].shape) >= 8:
        out.append(_halve(out[-1]) * 0.5)
    return out


def _dims(shape: tuple[int, ...]) -> wp.vec3i:
    return wp.vec3i(shape[2], shape[1], shape[0])


def one_way(phi_a: np.ndarray, phi_b: np.ndarray, params: FlowParams, device: str = "cpu") -> np.ndarray:
    """The flow (nz, ny, nx, 3), in cells, that carries phi_A (given in cells) onto phi_B."""
    pa, pb = _pyramid(phi_a, params.levels), _pyramid(phi_b, params.levels)
    u = None
    for level in reversed(range(len(pa))):
        shape = pa[level].shape
        n = int(np.prod(shape))
        dims = _dims(shape)
        a = wp.array(pa[level].ravel(), dtype=float, device=device)
        b = wp.array(pb[level].ravel(), dtype=float, device=device)
        w = wp.array((1.0 / (1.0 + (pa[level].ravel() / params.band) ** 2)).astype(np.float32), dtype=float,
                     device=device)
        cur = wp.zeros(n, dtype=wp.vec3, device=device)
        if u is not None:
            launch(_upsample, n, [u, _dims(pa[level + 1].shape), dims, cur], device, gather=True)
        nxt, u0 = wp.empty_like(cur), wp.empty_like(cur)
        grad, res = wp.empty(n, dtype=wp.vec3, device=device), wp.empty(n, dtype=float, device=device)
        for _ in range(params.warps):
            launch(_linearise, n, [a, b, cur, dims, grad, res], device, gather=True)
            wp.copy(u0, cur)
            for _ in range(params.iterations):
                launch(_horn_schunck, n, [cur, u0, grad, res, w, float(params.smoothness), dims, nxt], device,
                       gather=True)
                cur, nxt = nxt, cur
        u = cur
    return u.numpy().reshape(*phi_a.shape, 3)


def consistency(forward: np.ndarray, backward: np.ndarray, device: str = "cpu") -> np.ndarray:
    """|u_AB(x) + u_BA(x + u_AB(x))| per cell, flows and result in cells."""
    shape = forward.shape[:3]
    n = int(np.prod(shape))
    f = wp.array(np.ascontiguousarray(forward.reshape(-1, 3), dtype=np.float32), dtype=wp.vec3, device=device)
    b = wp.array(np.ascontiguousarray(backward.reshape(-1, 3), dtype=np.float32), dtype=wp.vec3, device=device)
    out = wp.empty(n, dtype=float, device=device)
    launch(_consistency, n, [f, b, _dims(shape), out], device, gather=True)
    return out.numpy().reshape(shape)


def sdf_flow(phi_a: np.ndarray, phi_b: np.ndarray, grid: CellGrid3, params: FlowParams | None = None,
             device: str = "cpu") -> Flow:
    """Forward and backward flow between the SDFs phi_A and phi_B (metres, (nz, ny, nx) on
    ``grid``) and their consistency (module notes)."""
    params = params or FlowParams()
    params.check()
    a = np.asarray(phi_a, dtype=np.float32) / grid.h
    b = np.asarray(phi_b, dtype=np.float32) / grid.h
    fwd = one_way(a, b, params, device)
    bwd = one_way(b, a, params, device)
    err = consistency(fwd, bwd, device)
    near = np.abs(a) <= 1.0
    mean = float(err[near].mean()) if near.any() else 0.0
    return Flow(forward=fwd * grid.h, backward=bwd * grid.h, consistency=err * grid.h, mean_consistency=mean)
