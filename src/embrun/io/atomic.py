"""Atomic file writes: write to a temporary name in the same folder, then rename.

Every write goes through :func:`atomic_path`, which also turns the errors of writing
(:class:`OSError`: no space left, a read-only or forbidden folder, a file where a folder
belongs, a name too long) into one :class:`~embrun.errors.OutputError` that names the
file and the reason; the file is then left as it was, and no temporary remains.
"""

from __future__ import annotations

import errno
import json
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from embrun.errors import OutputError

#: the reasons a user can fix, said plainly (anything else: the system's own words)
_REASONS = {
    errno.ENOSPC: "no space left on the device (free some space)",
    errno.EDQUOT: "the disk quota is used up (free some space)",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied (the folder is not writable)",
    errno.EPERM: "not permitted (the folder is not writable)",
    errno.ENAMETOOLONG: "the name is too long for the file system",
}

#: characters of a target's name kept in its temporary's name (the temporary stays short)
_TMP_STEM = 64


def _not_a_folder(path: Path) -> str | None:
    """Why ``path``'s folder cannot be made: a file or a dangling link on its way (None: neither)."""
    for p in reversed([path.parent, *path.parent.parents]):
        if p.is_symlink() and not p.exists():
            return f"'{p}' is a link to '{os.readlink(p)}', which does not exist"
        if p.exists() and not p.is_dir():
            return f"'{p}' is a file, not a folder"
    return None


def os_error_reason(e: OSError, path: str | Path | None = None) -> str:
    """Why ``e`` happened, in words a user acts on (``path``: the file it was about)."""
    reason = _REASONS.get(e.errno) if e.errno is not None else None
    if reason is None and e.errno in (errno.EEXIST, errno.ENOTDIR) and path is not None:
        reason = _not_a_folder(Path(path))
    return reason or e.strerror or str(e)


def write_failure(path: str | Path, e: OSError) -> OutputError:
    """The OutputError for ``e``, raised while writing ``path``."""
    return OutputError(f"cannot write '{path}': {os_error_reason(e, path)}", errno=e.errno)


@contextmanager
def writing(path: str | Path) -> Iterator[None]:
    """Inside the block, an OSError becomes :func:`write_failure` of ``path``."""
    try:
        yield
    except OutputError:
        raise
    except OSError as e:
        raise write_failure(path, e) from e

TEMP_PREFIX = ".tmp-"


def temp_name(name: str) -> str:
    """The temporary name a write of the file ``name`` goes through (this process's pid in it;
    the name's stem cut to :data:`_TMP_STEM` characters, so that the temporary stays short)."""
    stem, dot, suffix = name.partition(".")
    return f"{TEMP_PREFIX}{os.getpid()}-{stem[:_TMP_STEM]}{dot}{suffix}"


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
    the file name (numpy, imageio, trimesh) behave. Failing writes raise OutputError.
    """
    target = Path(path)
    tmp = target.with_name(temp_name(target.name))
    try:
        with writing(target):
            target.parent.mkdir(parents=True, exist_ok=True)
            yield tmp
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(tmp, target)
    finally:
        try:
            tmp.unlink()
        except OSError:  # renamed, never made, or its folder is gone
            pass


def write_json_atomic(path: str | Path, data: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n", encoding="utf-8")
