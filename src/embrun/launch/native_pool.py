"""Native worker threads for split CPU launches (the chunks of a gather kernel).

Why native: from Python threads every chunk packs its arguments and takes the GIL, and a
sleeping worker is slow to wake, so only long kernels are worth splitting. Here the
arguments are packed once, the worker threads are plain pthreads that spin briefly
between launches before they sleep on a futex, and the chunks are taken from one atomic
counter by the workers and the calling thread, without the GIL (the ctypes call releases
it).

The threads run a Warp kernel's compiled CPU entry point ``<kernel>_cpu_forward(bounds,
args)`` on copies of the launch bounds and the argument struct with their own ``start``
(the kernel's first parameter) and size. The C++ (``native_pool.cpp``) is compiled once
per source and Warp version by Warp's own clang (there is no compiler to install) and
cached beside Warp's kernels. Anything that fails (a Warp whose internals
:mod:`embrun.launch.warp_internals` found changed, a compile error) leaves :func:`get`
returning None, and the split falls back to the Python workers. Linux on x86-64 only
(futexes and the time-stamp counter); elsewhere the Python workers split.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from embrun.launch import settings, warp_internals

#: the argument struct of the C entry point is at most this large (MAX_ARGS in the C++)
MAX_ARGS = 16384
MAX_BOUNDS = 64


class NativePool:
    """The loaded native pool: ``run`` splits one packed Warp CPU launch."""

    def __init__(self, lookup, spin_us: float) -> None:
        u64, i64, ptr = ctypes.c_uint64, ctypes.c_long, ctypes.c_void_p
        self._rdtsc = ctypes.CFUNCTYPE(u64)(lookup("embrun_pool_rdtsc"))
        self._start = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_int, u64)(lookup("embrun_pool_start"))
        self._stop = ctypes.CFUNCTYPE(None)(lookup("embrun_pool_stop"))
        self._after_fork = ctypes.CFUNCTYPE(None)(lookup("embrun_pool_after_fork"))
        self._run = ctypes.CFUNCTYPE(None, ptr, ptr, i64, i64, i64, ptr, i64, i64, i64, i64)(lookup("embrun_pool_run"))
        self.workers = 0
        self._spin = int(spin_us * 1e-6 * self._tsc_hz())

    def _tsc_hz(self) -> float:
        t0, c0 = time.perf_counter(), self._rdtsc()
        time.sleep(0.02)
        t1, c1 = time.perf_counter(), self._rdtsc()
        return (c1 - c0) / (t1 - t0)

    def resize(self, workers: int) -> None:
        """Run ``workers`` threads beside the calling one."""
        if workers == self.workers:
            return
        self._stop()
        self.workers = self._start(workers, self._spin) if workers > 0 else 0

    def after_fork(self) -> None:
        self._after_fork()
        self.workers = 0

    def run(self, packed: Any, n: int, chunk: int) -> bool:
        """A launch packed by :mod:`embrun.launch.packing` (``n`` threads) in chunks of
        ``chunk``; False (nothing run) where its first parameter is no ``start: int`` or
        its bounds or arguments do not fit the native copies."""
        args, bounds = packed.args, packed.bounds
        if packed.start_offset < 0 or ctypes.sizeof(args) > MAX_ARGS or ctypes.sizeof(bounds) > MAX_BOUNDS:
            return False
        btype = type(bounds)
        fn = ctypes.cast(packed.forward, ctypes.c_void_p).value
        self._run(fn, ctypes.addressof(bounds), ctypes.sizeof(bounds), btype.shape.offset, btype.size.offset,
                  ctypes.addressof(args), ctypes.sizeof(args), packed.start_offset, n, chunk)
        return True


_pool: NativePool | None = None
_tried = False
_lock = threading.Lock()


def _build(wi: warp_internals.Internals, spin_us: float) -> NativePool:
    import warp as wp

    source = Path(__file__).with_name("native_pool.cpp").read_text()
    runtime = wi.context.runtime
    tag = hashlib.sha1((source + wp.config.version).encode()).hexdigest()[:12]
    cache = os.path.join(wp.config.kernel_cache_dir, f"embrun_pool_{tag}")
    os.makedirs(cache, exist_ok=True)
    obj = os.path.join(cache, "pool.o")
    if not os.path.exists(obj):
        src = os.path.join(cache, f"pool_{os.getpid()}.cpp")
        tmp = os.path.join(cache, f"pool_{os.getpid()}.o")
        with open(src, "w") as f:
            f.write(source)
        wi.build_cpu(tmp, src)
        os.replace(tmp, obj)  # whole or not at all, for other processes sharing the cache
        os.remove(src)
    handle = f"embrun_pool_{tag}_{os.getpid()}".encode()
    if runtime.llvm.wp_load_obj(obj.encode(), handle, wp.config.legacy_cpu_linker) != 0:
        raise RuntimeError("the native pool's object did not load")

    def lookup(name: str) -> int:
        addr = runtime.llvm.wp_lookup(handle, name.encode())
        if not addr:
            raise RuntimeError(f"{name} missing from the native pool")
        return addr

    return NativePool(lookup, spin_us)


def available() -> bool:
    """Linux on x86-64 (futexes, the time-stamp counter), unless EMBRUN_NATIVE_POOL=0."""
    return (settings.native_pool_enabled() and platform.system() == "Linux"
            and platform.machine().lower() in ("x86_64", "amd64"))


def get(spin_us: float | Callable[[], float]) -> NativePool | None:
    """The native pool, built on first use with workers that spin ``spin_us`` microseconds
    (or what the callable returns, asked only then) for the next launch before they
    sleep; None where it is not available or cannot be built (the Python workers split
    then)."""
    global _pool, _tried
    if _tried:
        return _pool
    wi = warp_internals.get()  # outside the lock: its check launches Warp kernels
    with _lock:
        if not _tried:
            if available() and wi is not None:
                try:
                    _pool = _build(wi, spin_us() if callable(spin_us) else spin_us)
                except Exception:  # any failure: the Python workers split instead
                    _pool = None
            _tried = True
    return _pool


def resize_started(workers: int) -> None:
    """Resize the pool if it was started (a later split starts it at the right size)."""
    if _pool is not None:
        _pool.resize(workers)


def _after_fork_in_child() -> None:
    if _pool is not None:
        _pool.after_fork()


os.register_at_fork(after_in_child=_after_fork_in_child)
