"""Shared test fixtures: CUDA skip marker, small scenes."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("EMBRUN_THREADS", str(os.cpu_count() or 1))


def _has_cuda() -> bool:
    from embrun import backend

    backend.init()
    import warp as wp

    return wp.get_cuda_device_count() > 0


HAS_CUDA = _has_cuda()
requires_cuda = pytest.mark.skipif(not HAS_CUDA, reason="needs a CUDA device")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "cuda" in item.keywords and not HAS_CUDA:
            item.add_marker(pytest.mark.skip(reason="needs a CUDA device"))
