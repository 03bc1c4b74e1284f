"""Inference: up-res a Sequence with a trained model, as a post-process (a new Sequence).

Per frame, in order (the process carries its state from frame to frame):

1. the network predicts, from this frame and the one before, each LR particle's displacement
   and its children (:class:`~embrun.neural.model.UpresNet`);
2. temporal coherence, semi-Lagrangian: each child of a particle seen in the previous frame
   starts where it was, advected over the frame by its parent's LR velocity (the trapezoid of
   the two frames' velocities), and moves ``blend`` of the way towards the new prediction; a
   child of a new particle starts at its prediction. So the output follows the LR motion
   frame to frame and drifts towards the network's shape instead of jumping to it;
3. the output frame: the children (kind FLUID, radius = LR radius / k^(1/3)), their parent's
   velocity, ids ``parent_id * k + c``.

The input needs particle ids and velocities (its metadata's attributes); a Sequence without
them is refused before anything is written.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from embrun.errors import SceneError, SequenceError
from embrun.io.sequence import Frame, Sequence
from embrun.io.sequence_writer import SequenceMeta
from embrun.neural.data import Item, frame_inputs, rest_density
from embrun.neural.model import UpresNet, load_model
from embrun.post.base import Progress, SequencePostProcess

#: the model ``embrun upres`` uses when none is given
DEFAULT_MODEL = Path(__file__).parent / "models" / "dam_break_small.pt"
#: input ids must be below this (times k they stay in int64)
MAX_ID = 1 << 56
OUTPUT_ATTRIBUTES = ["position", "velocity", "id"]


@dataclass
class UpresParams:
    blend: float = 0.6      # fraction of the way from the advected children to the new prediction

    def check(self) -> None:
        if not 0.0 < self.blend <= 1.0:
            raise SceneError(f"must be in (0, 1], got {self.blend}", param="blend")


def file_digest(path: Path) -> str:
    return "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()


class NeuralUpres(SequencePostProcess):
    """The post-process (see the module's notes); ``INPUT/upres`` by default."""

    name = "upres"
    params_type = UpresParams
    stateful = True

    def __init__(self, model: str | Path | None = None, params: UpresParams | None = None) -> None:
        super().__init__(params)
        self.model_path = Path(model) if model is not None else DEFAULT_MODEL
        self.model: UpresNet = load_model(self.model_path)
        self.k = self.model.config.children

    def params_json(self) -> dict[str, Any]:
        return {**super().params_json(), "model": str(self.model_path), "model_digest": file_digest(self.model_path)}

    def output_meta(self, meta: SequenceMeta) -> SequenceMeta:
        radius = meta.particle_radius / round(self.k ** (1 / 3))
        return replace(meta, particle_radius=radius, attributes=list(OUTPUT_ATTRIBUTES))

    def prepare(self, seq: Sequence) -> None:
        have = set(seq.meta.get("attributes") or [])
        missing = [a for a in ("velocity", "id") if a not in have]
        if missing:
            raise SequenceError(f"'{seq.path}' has no '{missing[0]}' attribute: up-resing follows each particle "
                                "by its id and velocity (run it with output.attributes including them)")
        self.rest = rest_density(seq)
        self.lo, self.hi = (np.asarray(b, dtype=np.float32) for b in seq.bounds)
        self.before: tuple[float, np.ndarray, tuple[np.ndarray, ...]] | None = None
        self.children = np.zeros((0, self.k, 3))   # the previous frame's output, per particle
        self.kept: tuple | None = None   # the last prediction's inputs, basis, encoding (frame t - 1's)

    def _inputs(self, frame: Frame, seq: Sequence) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        for name in ("id", "velocity"):
            if name not in frame:
                raise SequenceError(f"frame {frame.index} '{seq.frame_path(frame.index)}' has no '{name}'")
        ids = np.asarray(frame["id"]).astype(np.int64)
        if len(ids) and (ids.min() < 0 or ids.max() >= MAX_ID or len(np.unique(ids)) != len(ids)):
            raise SequenceError(f"frame {frame.index} '{seq.frame_path(frame.index)}': ids must be distinct "
                                f"and in 0..{MAX_ID - 1}")
        return ids, frame_inputs(frame, self.rest)

    def predict(self, now: tuple[np.ndarray, ...], before: tuple[np.ndarray, ...], radius: float) -> np.ndarray:
        """(N, k, 3) float64: the network's children of this frame's particles. The previous
        frame's inputs, graph and encoding, kept from its own prediction, are reused for t - 1."""
        zero = np.zeros((len(now[0]), 3), np.float32)
        item = Item(*now, *before, zero, zero, radius, self.lo, self.hi, self.rest)
        kept = self.kept if before is not now else None
        with torch.inference_mode():
            p = self.model.prepare(item, kept[:2] if kept is not None else None)
            _, children, encoded = self.model.predict(p, kept[2] if kept is not None else None)
        self.kept = (p.now, p.basis_now, encoded)
        return children.numpy().astype(np.float64)

    def process_frame(self, frame: Frame, seq: Sequence) -> Frame:
        ids, now = self._inputs(frame, seq)
        x, v, _ = now
        before = self.before[2] if self.before is not None else now
        if len(x):
            pred = self.predict(now, before, seq.particle_radius)
        else:
            pred, self.kept = np.zeros((0, self.k, 3)), None
        out = pred.copy()
        if self.before is not None and len(self.before[1]) and len(ids):
            t0, ids0, (_, v0, _) = self.before
            order = np.argsort(ids0, kind="stable")
            j = order[np.minimum(np.searchsorted(ids0[order], ids), len(ids0) - 1)]
            known = ids0[j] == ids          # particles that were in the previous frame
            j = j[known]
            advected = self.children[j] + (frame.time - t0) * 0.5 * (v0[j] + v[known])[:, None, :]
            out[known] = advected + self.params.blend * (pred[known] - advected)
        out = np.clip(out, self.lo, self.hi)
        self.children = out
        self.before = (frame.time, ids, now)
        attrs = {"position": out.reshape(-1, 3).astype(np.float32),
                 "velocity": np.repeat(v, self.k, axis=0).astype(np.float32),
                 "id": (ids[:, None] * self.k + np.arange(self.k)[None, :]).reshape(-1)}
        return Frame(index=frame.index, time=frame.time, attributes=attrs, steps=dict(frame.steps), step=frame.step)


def upres(seq: Sequence, output: str | Path | None = None, model: str | Path | None = None,
          params: UpresParams | None = None, progress: Progress | None = None) -> list[int]:
    """Up-res every frame of ``seq`` into ``output`` (default ``INPUT/upres``) with the model file
    ``model`` (default the shipped one); return the frames written."""
    return NeuralUpres(model, params).run(seq, output, progress=progress)
