"""Shared test fixtures: CUDA skip marker, small scenes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("EMBRUN_THREADS", str(os.cpu_count() or 1))


def _has_cuda() -> bool:
    from embrun import backend

    backend.init()
    import warp as wp

    return wp.get_cuda_device_count() > 0


HAS_CUDA = _has_cuda()


def _reference_dir() -> Path:
    """../shared/reference beside the checkout (as laid out for developers and CI)."""
    for parent in Path(__file__).resolve().parents:
        candidate = parent / "shared" / "reference"
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError("shared/reference not found beside the checkout: the validation data is missing")


REFERENCE_DIR = _reference_dir()
DAM_BREAK_FRONT = REFERENCE_DIR / "dam_break_front.csv"


def martin_moyce() -> np.ndarray:
    """Martin & Moyce (1952) surge front rows (T, Z) from ../shared/reference/dam_break_front.csv."""
    rows = [ln.split(",") for ln in DAM_BREAK_FRONT.read_text().splitlines() if ln[:1].isdigit()]
    return np.asarray(rows, dtype=np.float64)
requires_cuda = pytest.mark.skipif(not HAS_CUDA, reason="needs a CUDA device")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "cuda" in item.keywords and not HAS_CUDA:
            item.add_marker(pytest.mark.skip(reason="needs a CUDA device"))
