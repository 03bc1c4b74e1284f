"""Sequences on disk: a folder of frames plus one metadata file.

Layout::

    OUT/
      sequence.json                 metadata: format version, scene, solver, fps, particle radius, ...
                                    (and derived_from for the output of a post-process)
      frames/frame_00000.npz        one file per frame: time, step, per-particle attributes,
                                    the per-step diagnostics of the steps that led to it, and
                                    the solver's frame fields (e.g. a grid level set,
                                    :mod:`embrun.io.grid_levelset`), stored as ``step_*`` too
      checkpoints/state_00010.npz   full solver state at a frame (to resume from)
      summary.json                  timing statistics of the last run

Frames and checkpoints are written atomically (temporary name, then rename), so a
killed run never leaves a partial frame. Post-processors and the learner read and
write Sequences and nothing else. This module reads them; :mod:`embrun.io.sequence_writer`
writes them (and defines the metadata).
"""

from __future__ import annotations

import json
import math
import re
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from embrun.errors import SequenceError, path_argument
from embrun.io.grid_levelset import levelset_problem

FORMAT = "embrun-sequence"
FORMAT_VERSION = 1
META_FILE = "sequence.json"
FRAMES_DIR = "frames"
CHECKPOINTS_DIR = "checkpoints"
STEP_PREFIX = "step_"  # per-step diagnostics inside frame files
_SCALARS = ("time", "step", "kinetic_energy")  # the single numbers of a frame file


#: the files of a run, as regular expressions by folder (relative to the Sequence's)
RUN_FILES = {".": rf"{re.escape(META_FILE)}|summary\.json", FRAMES_DIR: r"frame_\d{5,}\.npz",
             CHECKPOINTS_DIR: r"state_\d{5,}\.npz"}


def frame_name(index: int) -> str:
    return f"frame_{index:05d}.npz"


def checkpoint_name(index: int) -> str:
    return f"state_{index:05d}.npz"


def _index_of(p: Path) -> int | None:
    try:
        return int(p.stem.split("_")[-1])
    except ValueError:
        return None


@dataclass
class Frame:
    """One frame: time and per-particle attributes (``position`` is (N, 3) float32); ``steps``
    holds the arrays that are not per-particle: the step diagnostics and the solver's frame
    fields."""

    index: int
    time: float
    attributes: dict[str, np.ndarray]
    steps: dict[str, np.ndarray] = field(default_factory=dict)
    step: int = 0
    #: total kinetic energy (J) as the solver knew it (its particle masses), when recorded
    kinetic_energy: float | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.attributes[name]

    def __contains__(self, name: str) -> bool:
        return name in self.attributes

    @property
    def position(self) -> np.ndarray:
        return self.attributes["position"]

    @property
    def velocity(self) -> np.ndarray:
        return self.attributes["velocity"]

    @property
    def density(self) -> np.ndarray:
        return self.attributes["density"]

    def __len__(self) -> int:
        return len(self.attributes["position"])


def load_npz(path: Path, what: str) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise SequenceError(f"{what} '{path}' is missing")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise SequenceError(f"{what} '{path}' is corrupt: {e}") from None


def _finite_positive(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def _is_vec3(v: Any) -> bool:
    return (isinstance(v, list) and len(v) == 3
            and all(isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in v))


#: the fields every Sequence's metadata holds, each with what it must be
_META_FIELDS: dict[str, tuple[str, Any]] = {
    "solver": ("a string", lambda v: isinstance(v, str)),
    "fps": ("a finite number > 0", _finite_positive),
    "particle_radius": ("a finite number > 0", _finite_positive),
    "domain": ("an object with 'min' and 'max' of 3 finite numbers each",
               lambda v: isinstance(v, dict) and _is_vec3(v.get("min")) and _is_vec3(v.get("max"))),
    "scene": ("an object", lambda v: isinstance(v, dict)),
    "attributes": ("a list of names", lambda v: isinstance(v, list) and all(isinstance(a, str) for a in v)),
}


def meta_problem(meta: Any) -> str | None:
    """Why ``meta`` (parsed ``sequence.json``) is not the metadata of an embrun Sequence:
    its format marker, version and fields are checked; None when it is."""
    if not isinstance(meta, dict):
        return f"it holds a {type(meta).__name__}, not an object"
    if meta.get("format") != FORMAT:
        return f"its 'format' is {meta.get('format')!r}, not '{FORMAT}' (not an embrun Sequence)"
    version = meta.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= FORMAT_VERSION:
        return f"its 'version' is {version!r}; this embrun reads version 1 to {FORMAT_VERSION}"
    for key, (what, ok) in _META_FIELDS.items():
        if key not in meta:
            return f"it has no '{key}'"
        if not ok(meta[key]):
            return f"its '{key}' must be {what}, got {meta[key]!r}"
    return None


def read_meta(meta_path: Path) -> dict[str, Any]:
    """The metadata in ``meta_path``, checked (:func:`meta_problem`); SequenceError names the
    file and the field."""
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise SequenceError(f"'{meta_path}' is corrupt: {e}") from None
    except OSError as e:
        raise SequenceError(f"'{meta_path}' cannot be read: {e.strerror or e}") from None
    why = meta_problem(meta)
    if why is not None:
        raise SequenceError(f"'{meta_path}' is not usable Sequence metadata: {why}")
    return meta


def frame_damage(data: dict[str, np.ndarray]) -> str | None:
    """What is wrong with a frame file's arrays (None: nothing). Every array holds numbers
    (booleans, integers, floats); ``time``, ``step`` and ``kinetic_energy`` are single
    numbers; every per-particle attribute has one row per particle of ``position``; a grid
    level set (:mod:`embrun.io.grid_levelset`) is whole."""
    n = len(data["position"])
    for name, a in data.items():
        if a.dtype.kind not in "biuf":
            return f"'{name}' holds {a.dtype} values, not numbers"
        if name in _SCALARS:
            if a.size != 1:
                return f"'{name}' has shape {a.shape}, not a single number"
        elif not name.startswith(STEP_PREFIX) and (a.ndim == 0 or len(a) != n):
            return f"attribute '{name}' has shape {a.shape}, not one row for each of the {n} particles"
    steps = {k[len(STEP_PREFIX):]: a for k, a in data.items() if k.startswith(STEP_PREFIX)}
    return levelset_problem({k: a.shape for k, a in steps.items()}, steps)


def read_frame_file(path: Path, index: int) -> Frame:
    data = load_npz(path, f"frame {index}")
    if "time" not in data or "position" not in data:
        raise SequenceError(f"frame {index} '{path}' is corrupt: no time or position")
    pos = data["position"]
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise SequenceError(f"frame {index} '{path}' is corrupt: position has shape {pos.shape}")
    damage = frame_damage(data)
    if damage:
        raise SequenceError(f"frame {index} '{path}' is corrupt: {damage}")
    steps = {k[len(STEP_PREFIX) :]: v for k, v in data.items() if k.startswith(STEP_PREFIX)}
    attrs = {k: v for k, v in data.items() if k not in _SCALARS and not k.startswith(STEP_PREFIX)}
    ke = float(data["kinetic_energy"]) if "kinetic_energy" in data else None
    return Frame(index=index, time=float(data["time"]), attributes=attrs, steps=steps,
                 step=int(data.get("step", 0)), kinetic_energy=ke)


class Sequence:
    """A Sequence folder. ``len()`` counts its frames; ``seq[i]`` loads frame ``i``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path_argument(path, "path", SequenceError))
        meta_path = self.path / META_FILE
        if not meta_path.is_file():
            raise SequenceError(f"'{self.path}' is not an embrun Sequence (no {META_FILE})")
        self.meta: dict[str, Any] = read_meta(meta_path)
        self._indices = self._scan()

    def _scan(self) -> list[int]:
        folder = self.path / FRAMES_DIR
        found = sorted(i for p in folder.glob("frame_*.npz") if (i := _index_of(p)) is not None)
        # A gap in the middle is a missing frame: keep its index so that reading it names it.
        return list(range(found[-1] + 1)) if found else []

    def refresh(self) -> None:
        self._indices = self._scan()

    def __len__(self) -> int:
        return len(self._indices)

    def frame_path(self, index: int) -> Path:
        return self.path / FRAMES_DIR / frame_name(index)

    def __getitem__(self, index: int) -> Frame:
        n = len(self)
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"frame {index} out of range (sequence has {n} frames)")
        return read_frame_file(self.frame_path(index), index)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    # metadata shortcuts
    @property
    def fps(self) -> float:
        return float(self.meta["fps"])

    @property
    def particle_radius(self) -> float:
        return float(self.meta["particle_radius"])

    @property
    def solver(self) -> str:
        return str(self.meta["solver"])

    @property
    def scene(self) -> dict[str, Any]:
        return self.meta["scene"]

    @property
    def derived_from(self) -> dict[str, Any] | None:
        """For the output of a post-process: its input, the post-process and its parameters."""
        return self.meta.get("derived_from")

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.meta["domain"]
        return np.asarray(d["min"], dtype=np.float64), np.asarray(d["max"], dtype=np.float64)

    def times(self) -> np.ndarray:
        return np.array([self[i].time for i in range(len(self))])

    def diagnostics(self) -> dict[str, np.ndarray]:
        """Per-step statistics over the whole run (time, dt, iterations, errors, ...),
        plus per-frame ``frame_time`` and ``kinetic_energy``. The 3-D grids a frame may hold
        (a solver's frame fields, e.g. its level set) are no series and are left out."""
        steps: dict[str, list[np.ndarray]] = {}
        frame_time, energy = [], []
        for fr in self:
            for k, v in fr.steps.items():
                if np.ndim(v) >= 3:
                    continue
                steps.setdefault(k, []).append(np.atleast_1d(v))
            frame_time.append(fr.time)
            if fr.kinetic_energy is not None:
                energy.append(fr.kinetic_energy)
            elif "velocity" in fr and "mass" in fr:
                v = fr.velocity.astype(np.float64)
                energy.append(0.5 * float(np.sum(fr["mass"].astype(np.float64) * np.einsum("ij,ij->i", v, v))))
        out = {k: np.concatenate(v) for k, v in steps.items()}
        out["frame_time"] = np.asarray(frame_time)
        if energy and len(energy) == len(frame_time):
            out["kinetic_energy"] = np.asarray(energy)
        return out

    # checkpoints
    def checkpoint_indices(self) -> list[int]:
        folder = self.path / CHECKPOINTS_DIR
        return sorted(i for p in folder.glob("state_*.npz") if (i := _index_of(p)) is not None)

    def read_checkpoint(self, index: int) -> dict[str, np.ndarray]:
        return load_npz(self.path / CHECKPOINTS_DIR / checkpoint_name(index), f"checkpoint {index}")


def read_sequence(path: str | Path) -> Sequence:
    """Open a Sequence folder written by embrun."""
    return Sequence(path)


def sequence_problem(path: str | Path) -> str | None:
    """Why ``path`` is not an embrun Sequence (no metadata, or metadata without embrun's
    format marker, version and fields); None when it is one. A file named ``sequence.json``
    alone does not make a folder a Sequence."""
    meta_path = Path(path) / META_FILE
    if not meta_path.is_file():
        return f"it has no {META_FILE}"
    try:
        read_meta(meta_path)
    except SequenceError as e:
        return str(e)
    return None


def is_sequence(path: str | Path) -> bool:
    return sequence_problem(path) is None
