"""Checks of the correspondence's parameters: a wrong value raises SceneError naming it."""

from __future__ import annotations

import math
from typing import Any

from embrun.errors import SceneError


def check_integer(name: str, value: Any, lo: int, hi: int) -> None:
    """``value`` must be an integer (not a bool) from ``lo`` to ``hi``."""
    if not (isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi):
        raise SceneError(f"must be an integer from {lo} to {hi}, got {value!r}", param=name)


def check_number(name: str, value: Any, lo: float, hi: float | None = None, strict: bool = False) -> None:
    """``value`` must be a finite number (not a bool) above ``lo`` (``strict``) or at least it,
    and at most ``hi`` when given."""
    ok = (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
          and (value > lo if strict else value >= lo) and (hi is None or value <= hi))
    if not ok:
        what = f"from {lo:g} to {hi:g}" if hi is not None else f"{'>' if strict else '>='} {lo:g}"
        raise SceneError(f"must be a finite number {what}, got {value!r}", param=name)
