"""The network's layers: continuous convolution (Ummenhofer et al. 2020), FlowNet3D's flow
embedding, per-particle MLPs. Message passing is ``index_add_`` / ``scatter_reduce`` over the
edges of :class:`~embrun.neural.graph.Graph`.

Continuous convolution: a particle's output is a sum over its neighbours j within radius R of
``window(|x_ij| / R) * K(x_ij / R) f_j``, normalised by the sum of the windows. The filter K is a
grid of ``size^3`` weight matrices over the cube [-1, 1]^3, interpolated trilinearly at
x_ij / R (Ummenhofer et al. map the ball onto the cube first; here the offsets are used as
they are). The window is the poly6 SPH kernel's shape (1 - q^2)^3 (Ummenhofer et al.'s Eq. 8).
Per graph the interpolation and window weights of every (edge, filter corner) are built once,
as a sparse (targets x size^3, sources) matrix (:class:`~embrun.neural.basis.ConvBasis`), and
shared by every convolution over that graph: one sparse product gathers the neighbours'
weighted features into the filter cells of each target, one dense matmul applies the filters.
"""

from __future__ import annotations

import torch
from torch import nn

from embrun.neural.basis import ConvBasis
from embrun.neural.graph import Graph


def poly6_window(q: torch.Tensor) -> torch.Tensor:
    """(1 - q^2)^3 for q < 1, else 0: the poly6 SPH kernel's shape."""
    return torch.clamp(1.0 - q * q, min=0.0) ** 3


class ContinuousConv(nn.Module):
    """Continuous convolution over a :class:`ConvBasis` (see the module's notes)."""

    def __init__(self, c_in: int, c_out: int, size: int = 3) -> None:
        super().__init__()
        self.size = size
        self.filters = nn.Linear(size**3 * c_in, c_out)

    def forward(self, features: torch.Tensor, basis: ConvBasis) -> torch.Tensor:
        return basis.convolve(features, self.filters)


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

    #: targets per block of the edges' MLP and max on the CPU
    BLOCK_TARGETS = 512

    def __init__(self, channels: int, c_out: int) -> None:
        super().__init__()
        self.net = mlp(2 * channels + 3, c_out, c_out, last_relu=True)
        self.c_out = c_out

    def forward(self, now: torch.Tensor, before: torch.Tensor, cross: Graph) -> torch.Tensor:
        # the first layer is linear in the concatenation (f_i, g_j, u_ij): its f and g parts are
        # applied per particle and gathered per edge, the same sum as on the concatenated edge;
        # the edges go through the MLP and the max block by block of targets on the CPU (each
        # block's per-edge tensors stay in the cache; on the whole graph they stream through memory)
        first, c = self.net[0], now.shape[1]
        w = first.weight
        per_now = nn.functional.linear(now, w[:, :c], first.bias)
        per_before = nn.functional.linear(before, w[:, c:2 * c])
        u = cross.offset / cross.radius
        block = self.BLOCK_TARGETS if now.device.type == "cpu" else cross.n_targets
        parts = []
        for t0, t1, e0, e1 in cross.blocks(block):
            target = cross.target[e0:e1]
            pair = torch.index_select(per_now, 0, target) + torch.index_select(per_before, 0, cross.source[e0:e1])
            h = self.net[1:](pair + nn.functional.linear(u[e0:e1], w[:, 2 * c:]))
            # ReLU outputs are >= 0, so a zero start is the max's identity (and a particle with no
            # neighbour at t - 1 gets zeros)
            out = h.new_zeros(t1 - t0, self.c_out)
            parts.append(out.scatter_reduce(0, (target - t0)[:, None].expand_as(h), h, reduce="amax",
                                            include_self=True))
        if not parts:
            return now.new_zeros(cross.n_targets, self.c_out)
        return parts[0] if len(parts) == 1 else torch.cat(parts)
