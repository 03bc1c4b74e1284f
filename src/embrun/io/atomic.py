"""Atomic file writes: write to a temporary name in the same folder, then rename."""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

TEMP_PREFIX = ".tmp-"


def temp_name(name: str) -> str:
    """The temporary name a write of the file ``name`` goes through (this process's pid in it)."""
    return f"{TEMP_PREFIX}{os.getpid()}-{name}"


def remove_stale_temps(folder: Path, name_pattern: str) -> list[Path]:
    """Remove the temporaries that writes of files named like ``name_pattern`` (a regular
    expression) left in ``folder`` when their process was killed; only names of exactly
    :func:`temp_name`'s form match. Call it only while no other writer can be writing there
    (under the run lock)."""
    pattern = re.compile(rf"{re.escape(TEMP_PREFIX)}\d+-(?:{name_pattern})")
    if not folder.is_dir():
        return []
    stale = [p for p in folder.iterdir() if pattern.fullmatch(p.name) and p.is_file() and not p.is_symlink()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path``.

    A crash or exception leaves ``path`` as it was (never half written). The
    temporary keeps the final suffix so that writers which pick the format from
    the file name (numpy, imageio, trimesh) behave.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(temp_name(target.name))
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_json_atomic(path: str | Path, data: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n", encoding="utf-8")
