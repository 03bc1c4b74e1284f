"""Training data: paired runs read as (LR frame t - 1, LR frame t, target displacement, HR frame).

A sample is one LR run's correspondence Sequence (``embrun.upres.correspond(lr, hr)``: every LR
attribute plus ``target_displacement``) and its HR run; the correspondence's parameters name
the HR frame paired with each LR frame (``paired_frames``). :func:`read_dataset` reads the
dataset layout of ``embrun dataset`` (``embrun.io.job_index.load_dataset``: only samples with
status "done"); :func:`pairs_of` reads one sample into items.

:class:`Normalisation`: the scales of the network's inputs (velocity, density deviation),
measured on the training items and stored with the model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from embrun.errors import SequenceError
from embrun.io.job_index import DatasetSample, load_dataset
from embrun.io.sequence import Frame, Sequence, read_sequence


@dataclass
class Item:
    """One training item: the LR particles at t - 1 and t, their targets at t, the HR particles."""

    position: np.ndarray          # (N, 3) at t
    velocity: np.ndarray          # (N, 3) at t
    density: np.ndarray           # (N,) kg/m^3 (rest density where the run has none)
    prev_position: np.ndarray     # (N', 3) at t - 1 (t itself for the first frame)
    prev_velocity: np.ndarray
    prev_density: np.ndarray
    target: np.ndarray            # (N, 3) target displacement, m
    hr: np.ndarray                # (M, 3) the paired HR frame's positions
    radius: float                 # LR particle radius
    lo: np.ndarray                # domain
    hi: np.ndarray
    rest_density: float
    name: str = ""


def read_dataset(folder: str | Path, split: str | None = None) -> list[DatasetSample]:
    """The finished samples of a dataset folder (``dataset.json``), of ``split`` when given."""
    return load_dataset(folder).samples(split)


def rest_density(seq: Sequence) -> float:
    return float((seq.scene or {}).get("material", {}).get("rest_density", 1000.0))


def frame_inputs(frame: Frame, rest: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and density of a frame (density: the rest density where absent)."""
    x = np.asarray(frame.position, dtype=np.float32)
    v = np.asarray(frame.velocity, dtype=np.float32)
    rho = (np.asarray(frame.density, dtype=np.float32) if "density" in frame
           else np.full(len(x), rest, dtype=np.float32))
    return x, v, rho


def pairs_of(source: DatasetSample) -> list[Item]:
    """Every frame of one sample as an :class:`Item`."""
    corr, hr = read_sequence(source.correspondence), read_sequence(source.hr)
    derived = corr.derived_from or {}
    paired = (derived.get("params") or {}).get("paired_frames")
    if not isinstance(paired, list) or len(paired) < len(corr):
        raise SequenceError(f"'{corr.path}' is not a correspondence Sequence (no paired_frames)", param="dataset")
    rest = rest_density(corr)
    lo, hi = (np.asarray(b, dtype=np.float32) for b in corr.bounds)
    items, before = [], None
    for i in range(len(corr)):
        f = corr[i]
        if "target_displacement" not in f or "velocity" not in f:
            raise SequenceError(f"frame {i} of '{corr.path}' has no target_displacement or velocity", param="dataset")
        now = frame_inputs(f, rest)
        prev = now if before is None else before
        items.append(Item(*now, *prev, np.asarray(f["target_displacement"], dtype=np.float32),
                          np.asarray(hr[paired[i]].position, dtype=np.float32), corr.particle_radius, lo, hi, rest,
                          f"{source.name}/{i}"))
        before = now
    return items


@dataclass
class Normalisation:
    """Scales of the inputs: velocity (m/s) and density deviation (relative)."""

    velocity: float = 1.0
    density: float = 0.01

    @classmethod
    def of(cls, items: list[Item]) -> Normalisation:
        v = np.concatenate([it.velocity for it in items])
        d = np.concatenate([it.density / it.rest_density - 1.0 for it in items])
        return cls(velocity=float(max(np.sqrt(np.mean(v * v)), 1e-3)), density=float(max(np.std(d), 1e-4)))
