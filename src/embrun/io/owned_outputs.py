"""Which files in an output folder embrun wrote, so that re-running never destroys other data.

Every exporter and renderer claims its output paths here before writing. A path that
already exists and is not listed in the folder's manifest (``.embrun-outputs.json``)
belongs to someone else: claiming it raises :class:`OutputCollisionError` and nothing
is written. Files we wrote before (for the same frames) may be overwritten. Paths are
recorded before they are written, so an interrupted run never leaves files we would
later refuse to replace.

The manifests also say which folders inside a run hold what renderers, exporters and
post-processes made of it: :func:`owned_folders` finds them (to clear them when the run
is made again), so no one keeps a list of their names.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from embrun.errors import OutputCollisionError
from embrun.io.atomic import write_json_atomic, writing

MANIFEST = ".embrun-outputs.json"


def claim_outputs(folder: str | Path, paths: Iterable[str | Path]) -> list[Path]:
    """Record ``paths`` (inside ``folder``) as ours; refuse if one exists and is not ours.
    A folder that cannot be looked into (a name too long, no permission) raises OutputError."""
    folder = Path(folder)
    with writing(folder):
        return _claim(folder, [Path(p) for p in paths])


def _claim(folder: Path, paths: list[Path]) -> list[Path]:
    manifest = folder / MANIFEST
    owned: set[str] = set()
    if manifest.is_file():
        try:
            owned = set(json.loads(manifest.read_text(encoding="utf-8")).get("files", []))
            if not all(isinstance(name, str) for name in owned):
                raise TypeError("a name that is no string")
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError, TypeError):
            raise OutputCollisionError(f"'{manifest}' is corrupt; remove it or pick another "
                                       "output folder") from None
    names = []
    for p in paths:
        try:
            name = p.resolve().relative_to(folder.resolve()).as_posix()
        except ValueError:
            raise OutputCollisionError(f"output '{p}' is outside '{folder}'") from None
        if p.exists() and name not in owned:
            raise OutputCollisionError(
                f"'{p}' already exists and was not written by embrun; move it away or pick "
                "another output folder")
        names.append(name)
    if not set(names) <= owned:
        write_json_atomic(manifest, {"files": sorted(owned | set(names))})
    return paths


def owned_folders(root: str | Path) -> list[Path]:
    """The folders below ``root`` (not ``root`` itself) that hold an embrun manifest,
    outermost first; a folder inside another one found is left out."""
    root = Path(root)
    found = sorted(m.parent for m in root.rglob(MANIFEST) if m.parent != root)
    outer: list[Path] = []
    for folder in found:
        if not any(folder.is_relative_to(o) for o in outer):
            outer.append(folder)
    return outer
