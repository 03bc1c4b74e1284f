"""Numbered point files from other tools: finding the frames in a folder, reading one frame.

Frames are the files whose name ends in a number before the extension (``frame_0001.ply``,
``fluid_12.vtk``, ``ParticleData_Fluid_3.bgeo``), sorted by that number. The formats: PLY
(binary little-endian or ascii), classic BGEO (``.bgeo``, ``.bgeo.gz``), legacy binary VTK
(``.vtk``, SPlisHSPlasH's) and VTK XML as embrun exports it (``.vtu``, with its ``.pvd``
giving the frame times). :func:`read_points` gives every format's points the same names:
``position`` (N, 3) float32, ``velocity`` (N, 3) when the file has one, ``id`` (N,) int64
when it has one.
"""

from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from embrun.errors import SequenceError
from embrun.io.bgeo import read_bgeo
from embrun.io.export_ply import read_ply
from embrun.io.export_vtk import read_pvd, read_vtu_points
from embrun.io.legacy_vtk import read_legacy_vtk_points

#: the extensions read, longest first (``.bgeo.gz`` before ``.gz``-less ones)
EXTENSIONS = (".bgeo.gz", ".bgeo", ".ply", ".vtk", ".vtu")
#: names other tools give the particle id and the velocity (compared without case)
ID_NAMES = ("id", "ids", "pid", "particle_id", "particleid", "particle_ids", "index")
VELOCITY_NAMES = ("velocity", "v", "vel", "velocities")

_NUMBERED = re.compile(r"^(.*?)(\d+)$")


@dataclass(frozen=True)
class PointFile:
    path: Path
    number: int
    group: str   # the name without its number: files of one sequence share it


def _extension(name: str) -> str | None:
    low = name.lower()
    return next((e for e in EXTENSIONS if low.endswith(e)), None)


def find_frames(folder: str | Path, pattern: str | None = None) -> list[PointFile]:
    """The numbered point files in ``folder`` (those matching the glob ``pattern`` when
    given), sorted by number. SequenceError: no folder, no such file, files of more than
    one sequence (other prefixes or extensions: give a pattern), a number twice, or a gap
    in the numbering (naming the first missing number)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SequenceError(f"'{folder}' is not a folder")
    files = []
    for p in sorted(folder.iterdir()):
        ext = _extension(p.name)
        if ext is None or not p.is_file() or (pattern is not None and not fnmatch.fnmatch(p.name, pattern)):
            continue
        m = _NUMBERED.match(p.name[: -len(ext)])
        if m is not None:
            files.append(PointFile(p, int(m.group(2)), m.group(1) + "#" + ext))
    if not files:
        what = f"matching '{pattern}'" if pattern is not None else f"({', '.join(EXTENSIONS)})"
        raise SequenceError(f"'{folder}' holds no numbered point files {what}")
    groups = sorted({f.group for f in files})
    if len(groups) > 1:
        shown = ", ".join(g.replace("#", "*") for g in groups[:5])
        raise SequenceError(f"'{folder}' holds the point files of {len(groups)} sequences ({shown}); "
                            "choose one with a pattern", param="pattern")
    files.sort(key=lambda f: f.number)
    for a, b in zip(files, files[1:], strict=False):
        if a.number == b.number:
            raise SequenceError(f"'{a.path}' and '{b.path}' both hold frame number {a.number}")
        if b.number != a.number + 1:
            raise SequenceError(f"frame number {a.number + 1} is missing from '{folder}' (between "
                                f"'{a.path.name}' and '{b.path.name}')")
    return files


def frame_times(files: list[PointFile]) -> list[float] | None:
    """The times the files carry: those of a ``.pvd`` collection beside ``.vtu`` frames that
    lists every one of them; None otherwise."""
    if not files or _extension(files[0].path.name) != ".vtu":
        return None
    folder = files[0].path.parent
    for pvd in sorted(folder.glob("*.pvd")):
        try:
            listed = {(folder / f).resolve(): t for t, f in read_pvd(pvd)}
        except (OSError, ValueError, UnicodeDecodeError):
            continue
        times = [listed.get(f.path.resolve()) for f in files]
        if all(t is not None for t in times):
            return [float(t) for t in times]  # type: ignore[arg-type]
    return None


def _raw_arrays(path: Path) -> dict[str, np.ndarray]:
    """The file's arrays as its reader gives them (PLY: position and velocity joined)."""
    ext = _extension(path.name)
    if ext in (".bgeo", ".bgeo.gz"):
        return read_bgeo(path)
    if ext == ".vtu":
        return read_vtu_points(path)
    if ext == ".vtk":
        return read_legacy_vtk_points(path)
    cols, _ = read_ply(path)
    if not all(c in cols for c in "xyz"):
        raise SequenceError(f"'{path}' has no x, y, z vertex properties")
    out = {"position": np.stack([cols.pop(c) for c in "xyz"], axis=1)}
    for prefix in ("v", "velocity_", "vel_"):
        names = [prefix + c for c in "xyz"]
        if all(n in cols for n in names):
            out["velocity"] = np.stack([cols.pop(n) for n in names], axis=1)
            break
    return out | cols


def read_points(path: str | Path) -> dict[str, np.ndarray]:
    """One frame's ``position`` (and ``velocity``, ``id`` when the file has them) under
    embrun's names. SequenceError names the file when it cannot be read, an attribute's
    length differs from the number of points, or its ids are not unique."""
    path = Path(path)
    try:
        raw = _raw_arrays(path)
    except (ValueError, KeyError, IndexError, OSError, EOFError) as e:
        if isinstance(e, SequenceError):
            raise
        raise SequenceError(f"'{path}' cannot be read: {e}") from None
    pos = np.asarray(raw["position"])
    n = len(pos)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise SequenceError(f"'{path}': positions have shape {pos.shape}, not (N, 3)")
    out = {"position": pos.astype(np.float32, copy=False)}
    by_name = {k.lower(): k for k in raw}
    for target, names, width in (("velocity", VELOCITY_NAMES, 3), ("id", ID_NAMES, 1)):
        key = next((by_name[n] for n in names if n in by_name), None)
        if key is None:
            continue
        a = np.asarray(raw[key])
        if len(a) != n:
            raise SequenceError(f"'{path}': attribute '{key}' has {len(a)} values for {n} points")
        if (a.ndim == 2 and a.shape[1] == width) if width > 1 else a.ndim == 1:
            out[target] = a.astype(np.float32) if target == "velocity" else a.astype(np.int64)
        else:
            raise SequenceError(f"'{path}': attribute '{key}' has shape {a.shape}")
    for key, a in raw.items():
        if np.ndim(a) >= 1 and len(a) != n:
            raise SequenceError(f"'{path}': attribute '{key}' has {len(a)} values for {n} points")
    if "id" in out and len(np.unique(out["id"])) != n:
        raise SequenceError(f"'{path}': its ids are not unique")
    if not np.all(np.isfinite(out["position"])):
        raise SequenceError(f"'{path}': a position is not finite")
    return out
