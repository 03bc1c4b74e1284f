"""Shared test fixtures: CUDA skip marker, small scenes, a local Ray."""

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


@pytest.fixture(scope="module")
def ray_session():
    """A local Ray of 2 CPUs for the tests of one module (the batch commands use it as is)."""
    from embrun.batch.ray_jobs import import_ray

    ray = import_ray()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()
