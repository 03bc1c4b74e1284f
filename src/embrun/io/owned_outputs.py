"""Which files in an output folder embrun wrote, so that re-running never destroys other data.

Every writer -- the run itself (frames, checkpoints, ``sequence.json``, ``summary.json``),
exporters, renderers and post-processes -- claims its output paths here before writing.
A path that already exists and is not listed in the folder's manifest
(``.embrun-outputs.json``) belongs to someone else: claiming it raises
:class:`OutputCollisionError` and nothing is written. Files we wrote before may be
overwritten. Paths are recorded before they are written, so an interrupted run never
leaves files we would later refuse to replace.

Once written, a file may be *stamped* (:func:`stamp_outputs`): its size and modification
time go into the manifest. :func:`plan_removal` (``run --force``) removes the files the
manifests list, except a stamped file whose size or time changed since (someone edited
it: it is kept, and is no longer ours). A claimed file without a stamp was being written
when its writer stopped, or by a writer that does not stamp: it is ours.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from embrun.errors import OutputCollisionError
from embrun.io.atomic import write_json_atomic, writing

MANIFEST = ".embrun-outputs.json"


def _read_manifest(folder: Path) -> dict[str, Any]:
    """``{"files": set of names, "stamps": {name: [size, mtime_ns]}}`` of ``folder``."""
    manifest = folder / MANIFEST
    if not manifest.is_file():
        return {"files": set(), "stamps": {}}
    try:
        data = json.loads(manifest.read_text(encoding="utf-8"))
        files = set(data.get("files", []))
        stamps = dict(data.get("stamps", {}))
        if not all(isinstance(name, str) for name in files):
            raise TypeError("a name that is no string")
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError, TypeError, ValueError):
        raise OutputCollisionError(f"'{manifest}' is corrupt; remove it or pick another "
                                   "output folder") from None
    return {"files": files, "stamps": stamps}


def _write_manifest(folder: Path, files: set[str], stamps: dict[str, Any]) -> None:
    data: dict[str, Any] = {"files": sorted(files)}
    if stamps:
        data["stamps"] = {k: stamps[k] for k in sorted(stamps) if k in files}
    write_json_atomic(folder / MANIFEST, data)


class _Names:
    """The names of paths relative to ``folder``, links resolved (each parent folder once)."""

    def __init__(self, folder: Path) -> None:
        self.folder, self.root = folder, os.path.realpath(folder)
        self.parents: dict[str, str] = {}

    def __call__(self, p: Path) -> str:
        where, name = os.path.split(os.fspath(p))
        parent = self.parents.get(where)
        if parent is None:
            parent = self.parents[where] = os.path.realpath(where or ".")
        full = os.path.join(parent, name)
        if os.path.islink(full):
            full = os.path.realpath(full)
        if not full.startswith(self.root + os.sep):
            raise OutputCollisionError(f"output '{p}' is outside '{self.folder}'")
        return full[len(self.root) + 1:].replace(os.sep, "/")


def _stamp(p: Path) -> list[int] | None:
    try:
        st = p.lstat()
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns]


def claim_outputs(folder: str | Path, paths: Iterable[str | Path]) -> list[Path]:
    """Record ``paths`` (inside ``folder``) as ours; refuse if one exists and is not ours.
    Their stamps are dropped: they are about to be (re)written. A folder that cannot be looked
    into (a name too long, no permission) raises OutputError."""
    folder = Path(folder)
    with writing(folder):
        return _claim(folder, [Path(p) for p in paths])


def _claim(folder: Path, paths: list[Path]) -> list[Path]:
    m = _read_manifest(folder)
    owned, stamps = m["files"], m["stamps"]
    names = []
    name_of = _Names(folder)
    for p in paths:
        name = name_of(p)
        if name not in owned and p.exists():
            raise OutputCollisionError(
                f"'{p}' already exists and was not written by embrun; move it away or pick "
                "another output folder")
        names.append(name)
    restamped = stamps.keys() & set(names)
    if not set(names) <= owned or restamped:
        _write_manifest(folder, owned | set(names), {k: v for k, v in stamps.items() if k not in restamped})
    return paths


def stamp_outputs(folder: str | Path, paths: Iterable[str | Path]) -> None:
    """Record the size and modification time of ``paths`` (claimed files in ``folder``, just
    written), so that a later change by someone else is seen."""
    folder = Path(folder)
    m = _read_manifest(folder)
    stamps = dict(m["stamps"])
    name_of = _Names(folder)
    for p in paths:
        name = name_of(Path(p))
        if name in m["files"] and (s := _stamp(Path(p))) is not None:
            stamps[name] = s
    if stamps != m["stamps"]:
        _write_manifest(folder, m["files"], stamps)


@dataclass
class Removal:
    """What removing embrun's outputs below a folder would do (see :func:`plan_removal`)."""

    root: Path
    remove: list[Path] = field(default_factory=list)     # our files, unchanged
    changed: list[Path] = field(default_factory=list)    # ours once, changed since: kept
    manifests: list[Path] = field(default_factory=list)

    def apply(self) -> list[Path]:
        """Remove the files, the manifests, then the folders that held them if now empty
        (up to, not including, the root); return every file left below the root."""
        folders: set[Path] = set()
        for p in [*self.remove, *self.manifests]:
            p.unlink(missing_ok=True)
            folders.update(q for q in p.parents if q != self.root and q.is_relative_to(self.root))
        for d in sorted(folders, key=lambda q: len(q.parts), reverse=True):
            if d.is_dir() and not any(d.iterdir()):
                d.rmdir()
        return sorted(p for p in self.root.rglob("*") if p.is_file() or p.is_symlink())


def plan_removal(root: str | Path) -> Removal:
    """Every file the manifests below ``root`` (its own included) list: those to remove and
    those changed since embrun stamped them (kept). Nothing is touched."""
    root = Path(root)
    plan = Removal(root)
    for manifest in sorted(root.rglob(MANIFEST)):
        folder = manifest.parent
        m = _read_manifest(folder)
        plan.manifests.append(manifest)
        for name in sorted(m["files"]):
            p = folder / name
            if not (p.is_file() or p.is_symlink()):
                continue
            stamp = m["stamps"].get(name)
            (plan.changed if stamp is not None and _stamp(p) != list(stamp) else plan.remove).append(p)
    return plan
