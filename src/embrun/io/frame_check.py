"""Checking the frame files of a Sequence without loading them: missing, damaged, extra.

A frame is whole when its archive opens, holds a scalar ``time`` and a ``position`` of
shape (N, 3), every other per-particle attribute has N rows, and a grid level set
(:mod:`embrun.io.grid_levelset`) has all its arrays in their shapes. Only the archive's index
and the arrays' headers are read, so checking a long run stays cheap.
"""

from __future__ import annotations

import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from embrun.io.grid_levelset import KEYS as GRID_KEYS
from embrun.io.grid_levelset import levelset_problem
from embrun.io.sequence import FRAMES_DIR, RUN_FILES, STEP_PREFIX, Sequence, frame_name

_FRAME_FILE = re.compile(RUN_FILES[FRAMES_DIR])
_SCALARS = ("time.npy", "step.npy", "kinetic_energy.npy")


def _shape(z: zipfile.ZipFile, member: str) -> tuple[int, ...]:
    with z.open(member) as f:
        major, _ = np.lib.format.read_magic(f)
        read_header = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
        shape, _, _ = read_header(f)  # the header only, not the data
    return shape


def frame_problem(path: Path) -> str | None:
    """What is wrong with the frame file ``path`` ("missing", "not a readable archive", a
    shape), or None when it is whole."""
    if not path.is_file():
        return "missing"
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            if not {"time.npy", "position.npy"} <= names:
                return "no time or position in it"
            if _shape(z, "time.npy") != ():
                return f"'time' has shape {_shape(z, 'time.npy')}, not a scalar"
            pos = _shape(z, "position.npy")
            if len(pos) != 2 or pos[1] != 3:
                return f"'position' has shape {pos}, not (N, 3)"
            for member in sorted(names - {"position.npy", *_SCALARS}):
                if member.startswith(STEP_PREFIX):
                    continue
                shape = _shape(z, member)
                if not shape or shape[0] != pos[0]:
                    return f"'{member[:-4]}' has shape {shape}, not {pos[0]} rows like position"
            grid = levelset_problem({k: _shape(z, f"{STEP_PREFIX}{k}.npy") for k in GRID_KEYS
                                     if f"{STEP_PREFIX}{k}.npy" in names})
            if grid is not None:
                return grid
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        return f"not a readable archive ({e})"
    return None


@dataclass
class FrameReport:
    """The frames of a Sequence that are missing or damaged, and the stray files beside them."""

    frames: int
    damaged: dict[int, str] = field(default_factory=dict)   # index -> what is wrong ("missing", ...)
    extra: list[str] = field(default_factory=list)          # files in frames/ that are no frame

    @property
    def first_bad(self) -> int | None:
        return min(self.damaged) if self.damaged else None

    def message(self) -> str:
        shown = [f"frame {i} ({frame_name(i)}: {why})" for i, why in sorted(self.damaged.items())[:5]]
        more = len(self.damaged) - len(shown)
        return (f"{len(self.damaged)} of {self.frames} frames are missing or damaged: {', '.join(shown)}"
                + (f" and {more} more" if more > 0 else ""))


def check_frames(seq: Sequence, upto: int | None = None) -> FrameReport:
    """Check frames 0 .. ``upto`` (default: all) of ``seq``."""
    n = len(seq) if upto is None else min(len(seq), upto + 1)
    report = FrameReport(len(seq))
    for i in range(n):
        why = frame_problem(seq.frame_path(i))
        if why is not None:
            report.damaged[i] = why
    folder = seq.path / FRAMES_DIR
    if folder.is_dir():
        report.extra = sorted(p.name for p in folder.iterdir() if not _FRAME_FILE.fullmatch(p.name))
    return report
