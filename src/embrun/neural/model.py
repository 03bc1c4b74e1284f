"""The up-resing network and its file format.

Inputs per LR particle at frames t - 1 and t: velocity and density deviation (scaled by the
training data's :class:`~embrun.neural.data.Normalisation`), closeness to each of the six
domain walls, and how full its neighbourhood is (window sum against a full lattice's). Layers:

1. a continuous convolution (plus a dense self term, as Ummenhofer et al.) encodes each frame's
   particles, the same weights for t - 1 and t;
2. FlowNet3D's flow embedding correlates each particle's features at t with its neighbours' at
   t - 1 (the motion the two frames show);
3. two continuous convolutions (residual) over frame t mix the neighbourhood;
4. per-particle MLP heads: the displacement (in LR radii) and offsets of the ``children``
   children from the sub-lattice (in half radii).

Output: the displaced particle ``x + d`` and its children ``x + d + lattice + offset``: the
children of each particle start (zero-initialised heads) on the sub-lattice of its volume, so
the untrained network is the sub-lattice baseline and training learns the corrections. All
lengths are in LR radii, so the network applies to runs of another resolution.

The file (:func:`save_model`, :func:`load_model`): ``torch.save`` of a dict with a format
marker, version, the config, the normalisation and the weights (read with
``weights_only=True``); a wrong file raises :class:`~embrun.errors.ModelError`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from embrun.errors import ModelError
from embrun.io.atomic import atomic_path
from embrun.neural.baselines import sub_lattice
from embrun.neural.basis import ConvBasis
from embrun.neural.data import Item, Normalisation
from embrun.neural.graph import Graph, radius_graph
from embrun.neural.layers import ContinuousConv, FlowEmbedding, mlp, poly6_window

FORMAT = "embrun-upres-model"
FORMAT_VERSION = 1
#: input channels: velocity 3, density 1, walls 6, fill 1
INPUTS = 11


@dataclass
class ModelConfig:
    children: int = 8          # children per LR particle (a cube: 8 for radius 2r -> r)
    hidden: int = 16           # channels of the encoder (the trunk has twice as many)
    support: float = 4.0       # neighbourhood radius, x the LR particle radius
    filter_size: int = 3       # filter grid per axis of the continuous convolutions

    def check(self) -> None:
        m = round(self.children ** (1 / 3))
        if self.children < 1 or m**3 != self.children:
            raise ModelError(f"must be a cube (1, 8, 27, ...), got {self.children}", param="children")
        if self.hidden < 1 or self.filter_size < 2 or not self.support > 0:
            raise ModelError(f"hidden >= 1, filter_size >= 2 and support > 0 needed, got {self}", param="config")


@dataclass
class Prepared:
    """An item's inputs as tensors, with its graphs (built once, reused every epoch)."""

    position: torch.Tensor
    now: torch.Tensor
    before: torch.Tensor
    basis_now: ConvBasis
    basis_before: ConvBasis
    cross: Graph
    graph: Graph
    radius: float
    lattice: torch.Tensor
    extra: dict[str, Any] = field(default_factory=dict)


def full_window_sum(support: float) -> float:
    """The window sum of a particle inside a full lattice (spacing 2 radii), radius ``support`` radii."""
    m = int(np.ceil(support / 2.0))
    g = np.arange(-m, m + 1) * 2.0
    o = np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3)
    return float(poly6_window(torch.from_numpy(np.linalg.norm(o, axis=1) / support)).sum())


class UpresNet(nn.Module):
    """See the module's notes."""

    def __init__(self, config: ModelConfig | None = None, norm: Normalisation | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        self.config.check()
        self.norm = norm or Normalisation()
        c, h, s = self.config, self.config.hidden, self.config.filter_size
        self.encode = ContinuousConv(INPUTS, h, s)
        self.encode_self = nn.Linear(INPUTS, h)
        self.flow = FlowEmbedding(h, h)
        self.mix1, self.mix1_self = ContinuousConv(2 * h, 2 * h, s), nn.Linear(2 * h, 2 * h)
        self.mix2, self.mix2_self = ContinuousConv(2 * h, 2 * h, s), nn.Linear(2 * h, 2 * h)
        self.displacement = mlp(2 * h, 2 * h, 3)
        self.offsets = mlp(2 * h, 2 * h, 3 * c.children)
        for head in (self.displacement, self.offsets):
            nn.init.zeros_(head[-1].weight)
            nn.init.zeros_(head[-1].bias)
        self.full = full_window_sum(c.support)

    # -- inputs

    def _features(self, x: np.ndarray, v: np.ndarray, rho: np.ndarray, basis: ConvBasis, item: Item) -> torch.Tensor:
        reach = self.config.support * item.radius
        walls = np.concatenate([1.0 - (x - item.lo) / reach, 1.0 - (item.hi - x) / reach], axis=1).clip(0.0, 1.0)
        feats = np.concatenate([v / self.norm.velocity, (rho / item.rest_density - 1.0)[:, None] / self.norm.density,
                                walls], axis=1).astype(np.float32)
        fill = (basis.window_sum / self.full)[:, None]
        return torch.cat([torch.from_numpy(feats), fill], dim=1)

    def frame_inputs(self, x: np.ndarray, v: np.ndarray, rho: np.ndarray, item: Item) -> tuple[torch.Tensor, ConvBasis]:
        """One frame's input features and the convolution basis of its graph."""
        basis = ConvBasis(radius_graph(x, x, self.config.support * item.radius), self.config.filter_size)
        return self._features(x, v, rho, basis, item), basis

    def prepare(self, item: Item, before: tuple[torch.Tensor, ConvBasis] | None = None) -> Prepared:
        """The item's tensors and graphs; ``before``: frame t - 1's :meth:`frame_inputs`, when
        known (inference keeps the previous frame's)."""
        now, b_now = self.frame_inputs(item.position, item.velocity, item.density, item)
        if before is None and item.prev_position is item.position:   # a first frame: t - 1 is t
            before = (now, b_now)
        if before is None:
            before = self.frame_inputs(item.prev_position, item.prev_velocity, item.prev_density, item)
        cross = radius_graph(item.position, item.prev_position, self.config.support * item.radius)
        lattice = torch.from_numpy(sub_lattice(self.config.children))
        graph = b_now.graph
        return Prepared(torch.from_numpy(np.ascontiguousarray(item.position, dtype=np.float32)), now, before[0],
                        b_now, before[1], cross, graph, item.radius, lattice)

    # -- the network

    def encode_frame(self, features: torch.Tensor, basis: ConvBasis) -> torch.Tensor:
        """Layer 1 on one frame (the same weights for t - 1 and t)."""
        return torch.relu(self.encode(features, basis) + self.encode_self(features))

    def forward(self, p: Prepared) -> tuple[torch.Tensor, torch.Tensor]:
        """(displacement (N, 3) m, children (N, k, 3) m positions)."""
        d, children, _ = self.predict(p)
        return d, children

    def predict(self, p: Prepared, encoded_before: torch.Tensor | None = None,
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`forward`'s outputs and frame t's :meth:`encode_frame`; ``encoded_before``:
        frame t - 1's, when known (inference keeps each frame's for the next)."""
        relu = torch.relu
        f_now = self.encode_frame(p.now, p.basis_now)
        if encoded_before is None:
            encoded_before = f_now if p.before is p.now else self.encode_frame(p.before, p.basis_before)
        f_before = encoded_before
        h = torch.cat([f_now, self.flow(f_now, f_before, p.cross)], dim=1)
        h = h + relu(self.mix1(h, p.basis_now) + self.mix1_self(h))
        h = h + relu(self.mix2(h, p.basis_now) + self.mix2_self(h))
        d = self.displacement(h) * p.radius
        k = self.config.children
        off = self.offsets(h).reshape(-1, k, 3) * (0.5 * p.radius)
        children = (p.position + d)[:, None, :] + p.lattice[None] * p.radius + off
        return d, children, f_now


def save_model(model: UpresNet, path: str | Path, extra: dict[str, Any] | None = None) -> None:
    """Write the model file atomically (see the module's notes)."""
    data = {"format": FORMAT, "version": FORMAT_VERSION, "config": asdict(model.config),
            "norm": asdict(model.norm), "state": model.state_dict(), "extra": extra or {}}
    with atomic_path(path) as tmp:
        torch.save(data, tmp)


def load_model(path: str | Path) -> UpresNet:
    """The model in a file of :func:`save_model`; ModelError naming the file when it is not one."""
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"'{p}' does not exist or is not a file", param="model")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds for a file that is not its format
        raise ModelError(f"'{p}' is not an embrun up-resing model ({type(e).__name__})", param="model") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ModelError(f"'{p}' is not an embrun up-resing model (no format marker)", param="model")
    if data.get("version") != FORMAT_VERSION:
        raise ModelError(f"'{p}' is a model of format version {data.get('version')}, this embrun reads "
                         f"{FORMAT_VERSION}", param="model")
    try:
        model = UpresNet(ModelConfig(**data["config"]), Normalisation(**data["norm"]))
        model.load_state_dict(data["state"])
    except (KeyError, TypeError, RuntimeError) as e:
        raise ModelError(f"'{p}' holds a model this embrun cannot build ({e})", param="model") from None
    model.extra = data.get("extra", {})
    return model.eval()
