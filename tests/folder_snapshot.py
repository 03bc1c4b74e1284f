"""A folder's files (relative path -> bytes) before and after a command: what it changed."""

from __future__ import annotations

from pathlib import Path


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (symlinks as their target text), by relative path."""
    files: dict[str, bytes] = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_symlink():
            files[rel] = b"-> " + str(p.readlink()).encode()
        elif p.is_file():
            files[rel] = p.read_bytes()
        elif p.is_dir():
            files[rel + "/"] = b""
    return files


def assert_untouched(before: dict[str, bytes], after: dict[str, bytes]) -> None:
    """No file or folder of ``before`` changed or removed, and nothing added."""
    removed = sorted(set(before) - set(after))
    added = sorted(set(after) - set(before))
    changed = sorted(k for k in set(before) & set(after) if before[k] != after[k])
    assert not (removed or added or changed), f"removed {removed}, added {added}, changed {changed}"
