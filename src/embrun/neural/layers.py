"""The network's layers: continuous convolution (Ummenhofer et al. 2020), FlowNet3D's flow
embedding, per-particle MLPs. Message passing is ``index_add_`` / ``scatter_reduce`` over the
edges of :class:`~embrun.neural.graph.Graph`.

Continuous convolution: a particle's output is a sum over its neighbours j within radius R of
``window(|x_ij| / R) * K(x_ij / R) f_j``, normalised by the sum of the windows. The filter K is a
grid of ``size^3`` weight matrices over the cube [-1, 1]^3, interpolated trilinearly at
x_ij / R (Ummenhofer et al. map the ball onto the cube first; here the offsets are used as
they are). The window is the poly6 SPH kernel's shape (1 - q^2)^3 (Ummenhofer et al.'s Eq. 8).
Per graph the interpolation and window weights of every (edge, filter corner) are built once
(:class:`ConvBasis`) and shared by every convolution over that graph: one ``index_add_`` gathers
the neighbours' weighted features into the filter cells of each target, one dense matmul applies
the filters (a sparse (targets x size^3, sources) matrix would do the same, but building it,
a sort, costs more than the convolutions on the CPU).
"""

from __future__ import annotations

import torch
from torch import nn

from embrun.neural.graph import Graph


def poly6_window(q: torch.Tensor) -> torch.Tensor:
    """(1 - q^2)^3 for q < 1, else 0: the poly6 SPH kernel's shape."""
    return torch.clamp(1.0 - q * q, min=0.0) ** 3


class ConvBasis:
    """Per (edge, filter corner): the target's filter cell, the source, window x trilinear weight
    normalised by the target's window sum."""

    def __init__(self, graph: Graph, size: int = 3) -> None:
        self.size, self.n_targets, self.graph = size, graph.n_targets, graph
        u = graph.offset / graph.radius                      # in [-1, 1]^3
        window = poly6_window(torch.linalg.vector_norm(u, dim=1))
        g = (u.clamp(-1.0, 1.0) + 1.0) * (0.5 * (size - 1))  # filter grid coordinates
        base = torch.clamp(torch.floor(g), max=size - 2).to(torch.int64)
        frac = g - base
        near_far = torch.stack([1.0 - frac, frac])          # per axis, the weights of the two corners
        rows, vals = [], []
        for corner in range(8):
            bx, by, bz = corner & 1, (corner >> 1) & 1, (corner >> 2) & 1
            w = near_far[bx, :, 0] * near_far[by, :, 1] * near_far[bz, :, 2] * window
            cell = (base[:, 0] + bx) + size * ((base[:, 1] + by) + size * (base[:, 2] + bz))
            rows.append(graph.target * size**3 + cell)
            vals.append(w)
        norm = torch.zeros(graph.n_targets).index_add_(0, graph.target, window)
        #: per target, the sum of its neighbours' windows (how full its neighbourhood is)
        self.window_sum = norm
        self.row = torch.cat(rows)
        self.value = (torch.cat(vals) / norm.clamp(min=1e-12)[self.row // size**3])[:, None]
        self.col = graph.source.repeat(8)

    def to(self, device: torch.device) -> ConvBasis:
        self.row, self.col, self.value = self.row.to(device), self.col.to(device), self.value.to(device)
        self.window_sum = self.window_sum.to(device)
        return self

    def gather(self, features: torch.Tensor) -> torch.Tensor:
        """(targets, size^3 * channels): the neighbours' features in each filter cell."""
        out = features.new_zeros(self.n_targets * self.size**3, features.shape[1])
        # index_select (not features[col]): its gradient is an index_add_, deterministic on the CPU
        picked = torch.index_select(features, 0, self.col) * self.value
        return out.index_add_(0, self.row, picked).reshape(self.n_targets, -1)


class ContinuousConv(nn.Module):
    """Continuous convolution over a :class:`ConvBasis` (see the module's notes)."""

    def __init__(self, c_in: int, c_out: int, size: int = 3) -> None:
        super().__init__()
        self.size = size
        self.filters = nn.Linear(size**3 * c_in, c_out)

    def forward(self, features: torch.Tensor, basis: ConvBasis) -> torch.Tensor:
        return self.filters(basis.gather(features))


def mlp(*widths: int, last_relu: bool = False) -> nn.Sequential:
    """Per-particle MLP: Linear + ReLU between the widths (and after the last with ``last_relu``)."""
    layers: list[nn.Module] = []
    for k in range(len(widths) - 1):
        layers.append(nn.Linear(widths[k], widths[k + 1]))
        if k < len(widths) - 2 or last_relu:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class FlowEmbedding(nn.Module):
    """FlowNet3D's flow embedding: for each particle i at t, max over its neighbours j at t - 1
    of ``MLP(f_i, g_j, (x_j - x_i) / R)``: the features correlated across the two frames."""

    def __init__(self, channels: int, c_out: int) -> None:
        super().__init__()
        self.net = mlp(2 * channels + 3, c_out, c_out, last_relu=True)
        self.c_out = c_out

    def forward(self, now: torch.Tensor, before: torch.Tensor, cross: Graph) -> torch.Tensor:
        edge = torch.cat([now[cross.target], before[cross.source], cross.offset / cross.radius], dim=1)
        h = self.net(edge)
        # ReLU outputs are >= 0, so a zero start is the max's identity (and a particle with no
        # neighbour at t - 1 gets zeros)
        out = torch.zeros(cross.n_targets, self.c_out, dtype=h.dtype)
        return out.scatter_reduce(0, cross.target[:, None].expand_as(h), h, reduce="amax", include_self=True)
