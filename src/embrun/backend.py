"""Warp device choice and the CPU multi-core launch helper.

Warp runs one CPU launch on one thread. Gather-style kernels (each thread writes
only its own outputs) can be split into per-core chunks launched from Python
threads, because Warp releases the GIL during a CPU launch. Kernels that use
atomics must never be split: CPU atomics are not atomic across threads.

Convention for splittable kernels: the first parameter is ``start: int`` and the
thread index is ``i = wp.tid() + start``. Use :func:`launch_gather` to launch them.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import warp as wp

_VALID_DEVICES = ("auto", "cpu", "cuda")
_pool: ThreadPoolExecutor | None = None
_num_threads: int | None = None


class DeviceError(ValueError):
    """The requested compute device does not exist on this machine."""


def init() -> None:
    """Initialise Warp quietly (idempotent)."""
    wp.config.log_level = wp.LOG_ERROR
    wp.init()


def resolve_device(name: str = "auto") -> str:
    """Map ``auto|cpu|cuda|cuda:N`` to a Warp device string, or raise DeviceError."""
    init()
    if name == "auto":
        return "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"
    if name == "cpu":
        return "cpu"
    if name == "cuda" or name.startswith("cuda:"):
        if wp.get_cuda_device_count() == 0:
            raise DeviceError(
                f"device '{name}' was asked for, but this machine has no CUDA device; "
                "use --device cpu or --device auto"
            )
        return "cuda:0" if name == "cuda" else name
    raise DeviceError(f"unknown device '{name}'; allowed: auto, cpu, cuda, cuda:N")


def cpu_threads() -> int:
    """Number of CPU chunks for gather launches (EMBRUN_THREADS or all cores)."""
    global _num_threads
    if _num_threads is None:
        env = os.environ.get("EMBRUN_THREADS")
        _num_threads = max(1, int(env)) if env else max(1, os.cpu_count() or 1)
    return _num_threads


def set_cpu_threads(n: int) -> None:
    """Set the number of CPU chunks used by :func:`launch_gather`."""
    global _num_threads, _pool
    _num_threads = max(1, int(n))
    if _pool is not None:
        _pool.shutdown(wait=True)
        _pool = None


def _get_pool() -> ThreadPoolExecutor:
    global _pool
    if _pool is None:
        _pool = ThreadPoolExecutor(max_workers=cpu_threads(), thread_name_prefix="embrun-cpu")
    return _pool


# Below this many threads a split costs more than it gains.
_MIN_CHUNK = 2048
_launched: set = set()


def launch_gather(kernel: Any, n: int, inputs: list[Any], device: str) -> None:
    """Launch a gather kernel (first parameter ``start: int``) over ``n`` threads.

    On CUDA this is one launch. On the CPU the range is cut into one chunk per
    core and the chunks run concurrently. Only for kernels without atomics.
    """
    if n <= 0:
        return
    threads = cpu_threads() if device == "cpu" else 1
    if threads == 1 or n < 2 * _MIN_CHUNK:
        wp.launch(kernel, dim=n, inputs=[0, *inputs], device=device)
        return
    chunk = (n + threads - 1) // threads
    starts = list(range(0, n, chunk))

    def run(start: int) -> None:
        wp.launch(kernel, dim=min(chunk, n - start), inputs=[start, *inputs], device=device)

    # The first launch of a kernel with given argument types may build an overload and
    # compile its module; run that one alone so concurrent chunks never race to do it.
    key = (kernel, tuple(getattr(a, "dtype", type(a)) for a in inputs))
    if key not in _launched:
        run(starts.pop(0))
        _launched.add(key)
    # the calling thread takes the first chunk itself: one hand-off fewer per launch
    pending = [_get_pool().submit(run, st) for st in starts[1:]]
    if starts:
        run(starts[0])
    for f in pending:
        f.result()
