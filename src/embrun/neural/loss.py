"""The training loss: weighted L2 on the displacement, neighbourhood smoothness, Chamfer to HR.

- displacement: mean of ``w_i |d_i - d*_i|^2`` with ``w_i = 1 + emphasis |d*_i| / mean |d*|``
  (normalised by the mean weight): the particles where LR and HR differ most count most, so
  the network learns the large gaps rather than the mean;
- smoothness: the window-weighted mean of ``|d_i - d_j|^2`` over each particle's neighbours;
- Chamfer: the symmetric mean nearest distance between the children and the HR particles. The
  nearest points come from :func:`embrun.metrics.nearest` (no gradient: the nearest point is
  piecewise constant), the distances to them are differentiated.

Lengths are in LR radii (squared for the quadratic terms), so the terms weigh alike at every
resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from embrun.metrics import nearest
from embrun.neural.data import Item
from embrun.neural.layers import poly6_window
from embrun.neural.model import Prepared


@dataclass
class LossWeights:
    displacement: float = 0.25
    emphasis: float = 2.0      # how much more the largest target displacements weigh
    smoothness: float = 0.1
    chamfer: float = 1.0


def chamfer_terms(points: torch.Tensor, hr: torch.Tensor) -> torch.Tensor:
    """Symmetric mean nearest distance (m) of two point sets, differentiable in ``points``."""
    a = points.detach().cpu().numpy()
    b = hr.detach().cpu().numpy()
    to_hr = torch.from_numpy(nearest(a, b)[1]).to(points.device)
    to_out = torch.from_numpy(nearest(b, a)[1]).to(points.device)
    there = torch.linalg.vector_norm(points - hr[to_hr], dim=1).mean()
    back = torch.linalg.vector_norm(hr - points[to_out], dim=1).mean()
    return 0.5 * (there + back)


def losses(d: torch.Tensor, children: torch.Tensor, p: Prepared, item: Item,
           weights: LossWeights) -> dict[str, torch.Tensor]:
    """The terms (dimensionless) and their weighted sum ``total``."""
    r = p.radius
    target = torch.from_numpy(item.target).to(d.device)
    size = torch.linalg.vector_norm(target, dim=1)
    w = 1.0 + weights.emphasis * size / size.mean().clamp(min=1e-6 * r)
    disp = (w * ((d - target) ** 2).sum(1)).sum() / w.sum() / r**2
    g = p.graph
    window = poly6_window(torch.linalg.vector_norm(g.offset, dim=1) / g.radius).to(d.device)
    diff = ((d[g.source] - d[g.target]) ** 2).sum(1)
    smooth = (window * diff).sum() / window.sum().clamp(min=1e-12) / r**2
    hr = torch.from_numpy(item.hr).to(d.device)
    cd = chamfer_terms(children.reshape(-1, 3), hr) / r
    total = weights.displacement * disp + weights.smoothness * smooth + weights.chamfer * cd
    return {"total": total, "displacement": disp, "smoothness": smooth, "chamfer": cd}
