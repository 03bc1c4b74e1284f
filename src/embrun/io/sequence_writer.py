"""Writing Sequences: the one place that knows the metadata format and how frames land on disk.

:class:`SequenceMeta` is the metadata of a Sequence (``sequence.json``): format marker and
version, the embrun version, solver, fps, particle radius, domain, up axis, attribute
names, device, creation time, the scene, and -- for the output of a post-process --
``derived_from``: the input Sequence's path, the identity (a hash) of its metadata, and
the post-process's name and parameters.

:class:`SequenceWriter` writes the metadata once, frames and checkpoints atomically
(temporary name, then rename: a crash never leaves half a file), says which frames are
complete, and resumes a Sequence, refusing one that was derived differently.
The reader is :mod:`embrun.io.sequence`.
"""

from __future__ import annotations

import hashlib
import json
import re
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from embrun.errors import OutputError, SequenceError
from embrun.io.atomic import atomic_path, remove_stale_temps, write_json_atomic, writing
from embrun.io.owned_outputs import MANIFEST, stamp_outputs
from embrun.io.sequence import (
    CHECKPOINTS_DIR,
    FORMAT,
    FORMAT_VERSION,
    FRAMES_DIR,
    META_FILE,
    RUN_FILES,
    STEP_PREFIX,
    Frame,
    Sequence,
    checkpoint_name,
    frame_name,
)
from embrun.version import __version__


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def meta_identity(meta: dict[str, Any]) -> str:
    """A hash of a Sequence's metadata: it changes when the Sequence is made again."""
    text = json.dumps(meta, sort_keys=True, separators=(",", ":"))
    return "sha256:" + hashlib.sha256(text.encode("utf-8")).hexdigest()


#: the metadata fields that define what a run computes (with the scene, by section)
SETTINGS_FIELDS = ("solver", "fps", "particle_radius", "domain", "up_axis", "attributes")


def _digest(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def settings_record(meta: dict[str, Any]) -> dict[str, str]:
    """Hashes of the effective settings in ``meta`` (a ``sequence.json``): each of
    :data:`SETTINGS_FIELDS`, each section of the scene (``scene.output`` without its
    ``end_time``, which a resumed run may change), and ``all`` of them together. Stored in
    the metadata and (``all``) in every checkpoint when a run starts, they show on resume
    whether either was edited since."""
    scene = dict(meta.get("scene") or {})
    if isinstance(scene.get("output"), dict):
        scene["output"] = {k: v for k, v in scene["output"].items() if k != "end_time"}
    parts = {k: meta.get(k) for k in SETTINGS_FIELDS} | {f"scene.{k}": v for k, v in scene.items()}
    record = {k: _digest(v) for k, v in parts.items()}
    record["all"] = _digest(record)
    return record


def settings_difference(meta: dict[str, Any]) -> str | None:
    """Why the settings in ``meta`` are not those its run was started with (None: they are)."""
    stored = meta.get("settings")
    if not isinstance(stored, dict) or "all" not in stored:
        return "it holds no record of the settings the run was started with"
    now = settings_record(meta)
    if stored.get("all") == now["all"]:
        return None
    differ = [k for k in dict.fromkeys([*now, *stored]) if k != "all" and stored.get(k) != now.get(k)]
    return f"{', '.join(differ) or 'its settings'} changed since the run was started"


def params_difference(before: dict[str, Any], now: dict[str, Any]) -> str | None:
    """``"it was made with iso=0.6, not iso=0.5"`` for the parameters that differ; None when
    all agree."""
    keys = [k for k in dict.fromkeys([*before, *now]) if before.get(k) != now.get(k)]
    if not keys:
        return None

    def show(d: dict[str, Any]) -> str:
        return ", ".join(f"{k}={d[k]!r}" if k in d else f"{k} unset" for k in keys)

    return f"it was made with {show(before)}, not {show(now)}"


@dataclass
class Derivation:
    """Where the output of a post-process came from (``derived_from`` in the metadata)."""

    path: str          # the input Sequence folder
    identity: str      # meta_identity() of the input's metadata
    process: str       # the post-process's name
    params: dict[str, Any]

    @classmethod
    def of(cls, seq: Sequence, process: str, params: dict[str, Any]) -> Derivation:
        return cls(str(seq.path), meta_identity(seq.meta), process, dict(params))

    def to_json(self) -> dict[str, Any]:
        return {"path": self.path, "identity": self.identity, "process": self.process,
                "params": self.params}

    def difference(self, stored: dict[str, Any] | None) -> str | None:
        """Why an output recorded as ``stored`` was not made this way (None: it was)."""
        if not isinstance(stored, dict):
            return "it is not the output of a post-process (no derived_from)"
        if stored.get("process") != self.process:
            return f"it was made by '{stored.get('process')}', not '{self.process}'"
        if stored.get("identity") != self.identity:
            return f"its input '{self.path}' was made again since (its metadata differs)"
        return params_difference(stored.get("params") or {}, self.params)


@dataclass
class SequenceMeta:
    """The metadata of a Sequence; ``to_json()`` is what ``sequence.json`` holds."""

    solver: str
    fps: float
    particle_radius: float
    domain: dict[str, list[float]]   # {"min": [x, y, z], "max": [x, y, z]}
    up_axis: str
    attributes: list[str]
    scene: dict[str, Any]
    device: str | None = None
    created: str = field(default_factory=_now)
    embrun_version: str = __version__
    derived_from: Derivation | None = None

    def to_json(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "embrun_version": self.embrun_version,
            "solver": self.solver,
            "fps": self.fps,
            "particle_radius": self.particle_radius,
            "domain": self.domain,
            "up_axis": self.up_axis,
            "attributes": list(self.attributes),
        }
        if self.device is not None:
            data["device"] = self.device
        data["created"] = self.created
        data["scene"] = self.scene
        data["settings"] = settings_record(data)
        if self.derived_from is not None:
            data["derived_from"] = self.derived_from.to_json()
        return data

    @classmethod
    def of(cls, seq: Sequence) -> SequenceMeta:
        """The metadata of an existing Sequence (to derive a new one from)."""
        m = seq.meta
        for key in ("solver", "fps", "particle_radius", "domain", "scene"):
            if key not in m:
                raise SequenceError(f"'{seq.path / META_FILE}' has no '{key}'")
        return cls(solver=str(m["solver"]), fps=float(m["fps"]),
                   particle_radius=float(m["particle_radius"]), domain=m["domain"],
                   up_axis=str(m.get("up_axis", "y")), attributes=list(m.get("attributes", [])),
                   scene=m["scene"], device=m.get("device"))

    def derived(self, derivation: Derivation) -> SequenceMeta:
        """This metadata for a new Sequence made from this one by a post-process."""
        return SequenceMeta(solver=self.solver, fps=self.fps, particle_radius=self.particle_radius,
                            domain=self.domain, up_axis=self.up_axis, attributes=list(self.attributes),
                            scene=self.scene, derived_from=derivation)


def save_npz_atomic(path: Path, arrays: dict[str, Any], deflate: frozenset[str] = frozenset()) -> Path:
    """Write ``arrays`` as an npz archive (atomic). The members named in ``deflate`` are
    compressed; without any, the archive is ``np.savez``'s, every member stored."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            if not deflate:
                np.savez(f, **arrays)
            else:
                with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as z:
                    for name, value in arrays.items():
                        info = zipfile.ZipInfo(name + ".npy")
                        info.compress_type = zipfile.ZIP_DEFLATED if name in deflate else zipfile.ZIP_STORED
                        with z.open(info, "w", force_zip64=True) as member:
                            np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
    return path


def grid_members(frame: Frame) -> frozenset[str]:
    """The members of a frame file that hold grids (the 3-D arrays among a frame's steps, e.g.
    a solver's level set): they are deflated, smooth fields compress well."""
    return frozenset(STEP_PREFIX + k for k, v in frame.steps.items() if np.ndim(v) >= 3)


def frame_arrays(frame: Frame) -> dict[str, Any]:
    """What a frame file holds: time, step, kinetic energy, attributes, per-step diagnostics."""
    arrays: dict[str, Any] = {"time": np.float64(frame.time), "step": np.int64(frame.step)}
    if frame.kinetic_energy is not None:
        arrays["kinetic_energy"] = np.float64(frame.kinetic_energy)
    for k, v in frame.attributes.items():
        arrays[k] = v
    for k, v in frame.steps.items():
        arrays[STEP_PREFIX + k] = v
    return arrays


def _frames_kept(e: OutputError, first_lost: int) -> OutputError:
    """``e`` saying that the complete frames before ``first_lost`` stay, and how to go on."""
    if first_lost == 0:
        return OutputError(f"{e.problem}; no frame was written", errno=e.errno)
    return OutputError(f"{e.problem}; every complete frame up to frame {first_lost - 1} is kept",
                       errno=e.errno, switches={"resume": "continue from the last checkpoint once fixed"})


class SequenceWriter:
    """Writes the Sequence folder ``path``: metadata once, then frames and checkpoints."""

    def __init__(self, path: Path, meta: dict[str, Any]) -> None:
        self.path = Path(path)
        self.meta = meta
        self._written: list[Path] = []  # to stamp in the outputs manifest on close()

    @staticmethod
    def remove_stale_temps(path: str | Path) -> list[Path]:
        """Remove the temporaries of a Sequence's files (and of its outputs manifest) that a
        killed writer left (call it under the run lock); return them."""
        patterns = {**RUN_FILES, ".": f"{RUN_FILES['.']}|{re.escape(MANIFEST)}"}
        return [p for sub, pattern in patterns.items() for p in remove_stale_temps(Path(path) / sub, pattern)]

    @staticmethod
    def planned_files(path: str | Path, frames: range, checkpoints: range) -> list[Path]:
        """The files a run writing ``frames`` and ``checkpoints`` (indices) into ``path`` makes,
        its metadata and summary included (to claim them before writing)."""
        root = Path(path)
        return [root / META_FILE, root / "summary.json",
                *(root / FRAMES_DIR / frame_name(i) for i in frames),
                *(root / CHECKPOINTS_DIR / checkpoint_name(i) for i in checkpoints)]

    def close(self, *also: Path) -> None:
        """Stamp what was written (and ``also``) in the outputs manifest, so that ``--force``
        later sees whether someone changed it; files that were never claimed are skipped."""
        stamp_outputs(self.path, [*self._written, *also])
        self._written = []

    @classmethod
    def create(cls, path: str | Path, meta: SequenceMeta) -> SequenceWriter:
        """Start a new Sequence (the folder may hold an earlier one: its metadata is replaced)."""
        root = Path(path)
        with writing(root / FRAMES_DIR):
            (root / FRAMES_DIR).mkdir(parents=True, exist_ok=True)
        data = meta.to_json()
        write_json_atomic(root / META_FILE, data)
        writer = cls(root, data)
        writer._written.append(root / META_FILE)
        return writer

    @classmethod
    def resume(cls, path: str | Path, meta: SequenceMeta | None = None) -> SequenceWriter:
        """Continue the Sequence at ``path``; its metadata stays as written. With ``meta`` of a
        post-process, the Sequence must have been derived the same way (SequenceError names
        the difference)."""
        seq = Sequence(path)
        if meta is not None and meta.derived_from is not None:
            why = meta.derived_from.difference(seq.meta.get("derived_from"))
            if why is not None:
                raise SequenceError(f"cannot resume '{seq.path}': {why}; start it again "
                                    "without resuming")
        return cls(seq.path, seq.meta)

    def frame_path(self, index: int) -> Path:
        return self.path / FRAMES_DIR / frame_name(index)

    def checkpoint_path(self, index: int) -> Path:
        return self.path / CHECKPOINTS_DIR / checkpoint_name(index)

    def write_frame(self, frame: Frame) -> Path:
        try:
            self._written.append(save_npz_atomic(self.frame_path(frame.index), frame_arrays(frame),
                                                 grid_members(frame)))
        except OutputError as e:
            raise _frames_kept(e, frame.index) from e
        return self._written[-1]

    def write_checkpoint(self, index: int, arrays: dict[str, Any]) -> Path:
        try:
            self._written.append(save_npz_atomic(self.checkpoint_path(index), arrays))
        except OutputError as e:
            raise _frames_kept(e, index + 1) from e
        return self._written[-1]

    def frame_complete(self, index: int) -> bool:
        """Whether frame ``index`` is on disk whole: an archive holding a time and positions
        (only its index is read)."""
        try:
            with zipfile.ZipFile(self.frame_path(index)) as z:
                names = set(z.namelist())
        except (OSError, zipfile.BadZipFile):
            return False
        return {"time.npy", "position.npy"} <= names

    def complete_frames(self) -> list[int]:
        """Indices of the frames on disk that are complete."""
        return [i for i in range(len(self.sequence())) if self.frame_complete(i)]

    def sequence(self) -> Sequence:
        """The Sequence as written so far (a reader)."""
        return Sequence(self.path)
