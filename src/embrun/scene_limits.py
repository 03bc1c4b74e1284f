"""Limits of what a scene file may be before it is parsed and validated.

A scene is a small document: a size cap refuses a huge file before it is read, a
depth cap refuses pathological nesting (which would end in a RecursionError in the
parser or the validator), and a JSON object may not name a key twice (Python's reader
would keep the last one silently; TOML refuses duplicates itself).
"""

from __future__ import annotations

from typing import Any

#: largest scene file in bytes (meshes live in their own files)
MAX_SCENE_BYTES = 4 * 2**20
#: deepest nesting of objects and lists (the schema needs 4)
MAX_DEPTH = 32


class SceneLimitError(ValueError):
    """A scene document beyond a limit (the caller names the file)."""


def check_file_size(size: int) -> None:
    if size > MAX_SCENE_BYTES:
        raise SceneLimitError(f"{size} bytes, more than a scene file may hold ({MAX_SCENE_BYTES} bytes)")


def unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``object_pairs_hook`` for json.loads: an object, refused when it repeats a key."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise SceneLimitError(f"duplicate key '{key}' (a JSON object names each key once)")
        out[key] = value
    return out


def check_depth(data: Any) -> None:
    """Refuse objects/lists nested deeper than MAX_DEPTH, naming where (no recursion)."""
    stack: list[tuple[Any, tuple[str, ...]]] = [(data, ())]
    while stack:
        node, path = stack.pop()
        if isinstance(node, dict):
            items = node.items()
        elif isinstance(node, list | tuple):
            items = enumerate(node)
        else:
            continue
        if len(path) >= MAX_DEPTH:
            shown = ".".join(path[:6]) + (".…" if len(path) > 6 else "")
            raise SceneLimitError(f"nested deeper than {MAX_DEPTH} levels (at {shown})")
        stack.extend((v, (*path, str(k))) for k, v in items)
