"""A gather kernel's range split into chunks that run on all CPU threads at once.

The arguments are packed once (:mod:`embrun.launch.packing`, or ``wp.launch(...,
record_cmd=True)`` for what it does not pack); each chunk runs on a copy with its own
``start`` and size, on the native worker threads (:mod:`embrun.launch.native_pool`) or,
where those are not available, on Python ones (:mod:`embrun.launch.python_pool`).
Outputs are bitwise those of one launch: the threads of a gather kernel only write their
own outputs.
"""

from __future__ import annotations

import threading
from typing import Any

import warp as wp

from embrun.launch import native_pool, packing, python_pool, settings

#: chunks per thread: small enough that the threads finish together when one starts late
CHUNKS_PER_THREAD = 4
#: fewest threads in a chunk
MIN_CHUNK = 256

#: held while the workers run a split launch (they serve one caller at a time)
_splitting = threading.Lock()


def launch_whole(kernel: Any, n: int, inputs: list[Any], device: str) -> None:
    """A gather kernel in one launch (``start`` 0; ``inputs``: the parameters after it)."""
    packing.launch_once(kernel, n, [0, *inputs], device)


def launch_split(kernel: Any, n: int, inputs: list[Any], device: str, min_chunk: int) -> None:
    """A gather kernel over ``n`` threads: the arguments packed once, then chunks of at
    least ``min_chunk`` threads on all CPU threads (one launch where that is one chunk,
    or while another Python thread splits)."""
    threads = settings.cpu_threads()
    chunks = max(1, min(threads * CHUNKS_PER_THREAD, n // min_chunk))
    if chunks == 1 or not _splitting.acquire(blocking=False):
        launch_whole(kernel, n, inputs, device)
        return
    try:
        size = (n + chunks - 1) // chunks
        args = [0, *inputs]
        pool = native_pool.get(settings.cpu_spin_us)  # the spin time is read only when the pool is built
        packed = packing.pack(kernel, n, args) if pool is not None else None
        base = None
        if packed is None:  # no native pool, or what packing leaves to wp.launch: Warp packs it
            base = wp.launch(kernel, dim=n, inputs=args, device=device, record_cmd=True)
            if base is None:  # nothing to run (wp.launch would run nothing)
                return
            packed = packing.from_recorded(base) if pool is not None else None
        if packed is not None:
            pool.resize(threads - 1)
            if pool.run(packed, n, size):
                return
        if base is None:  # packed directly, but too large for the native copies
            base = wp.launch(kernel, dim=n, inputs=args, device=device, record_cmd=True)
        python_pool.run(base, n, size, threads)
    finally:
        _splitting.release()


def resize(threads: int) -> None:
    """Run split launches on ``threads`` threads from now on."""
    python_pool.shutdown()
    with _splitting:  # not while a split launch runs
        native_pool.resize_started(threads - 1)
