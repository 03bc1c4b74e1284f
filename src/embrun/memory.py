"""Device memory: what an object holds (the Warp arrays reachable from it) and what a device has."""

from __future__ import annotations

import os
import types
from typing import Any

import warp as wp

_SKIP = (type, types.ModuleType, types.FunctionType, types.BuiltinFunctionType, types.MethodType, str, bytes)


def _allocation(a: wp.array) -> wp.array | None:
    """The array that owns ``a``'s memory (``a`` itself, or the base of a view)."""
    while a.deleter is None:
        base = getattr(a, "_ref", None)
        if not isinstance(base, wp.array):
            return None  # memory Warp does not own (wrapped from elsewhere)
        a = base
    return a


def device_bytes(root: Any) -> int:
    """Bytes of the Warp allocations reachable from ``root`` through attributes, lists,
    tuples, sets and dicts, each allocation counted once (views count as their base)."""
    seen: set[int] = set()
    owners: dict[int, int] = {}
    stack = [root]
    while stack:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, _SKIP) or obj is None:
            continue
        seen.add(id(obj))
        if isinstance(obj, wp.array):
            base = _allocation(obj)
            if base is not None:
                owners[id(base)] = int(base.capacity)
            continue
        if isinstance(obj, dict):
            stack.extend(obj.values())
        elif isinstance(obj, (list, tuple, set, frozenset)):
            stack.extend(obj)
        elif hasattr(obj, "__dict__"):
            stack.extend(vars(obj).values())
    return sum(owners.values())


def available_memory(device: str) -> int:
    """Bytes of memory of ``device``: a GPU's total memory, or the machine's physical memory."""
    if device != "cpu":
        return int(wp.get_device(device).total_memory)
    return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
