"""Native worker threads for split CPU launches (the chunks of a gather kernel).

Why native: a split launch from Python threads costs about 100 us on 2 cores (each chunk
packs its arguments and takes the GIL; a sleeping worker takes tens of microseconds to
wake), so only kernels of a millisecond or more were worth splitting, and most of a
pressure solve's sweeps were not. Here the arguments are packed once, the worker threads
are plain pthreads that spin briefly between launches before they sleep on a futex, and
the chunks are taken from one atomic counter by the workers and the calling thread,
without the GIL (the ctypes call releases it).

The threads run a Warp kernel's compiled CPU entry point ``<kernel>_cpu_forward(bounds,
args)`` on copies of the launch bounds and the argument struct with their own ``start``
(the kernel's first parameter) and size, as :mod:`embrun.backend` documents for split
kernels. The C++ below is compiled once per source and Warp version by Warp's own clang
(there is no compiler to install) and cached beside Warp's kernels. Anything that fails
(a Warp without these internals, a compile error) leaves :func:`get` returning None, and
the backend falls back to its Python worker threads. Linux on x86-64 only (futexes and
the time-stamp counter); elsewhere the Python workers split.

Measured on 2 cores (this project's VM): a split launch of a trivial 17-argument kernel
126 us -> 45 us (one unsplit launch: 28 us); the FLIP benchmark's steps 18 % faster at 64^3
(108 / 116 -> 87 / 97 ms) and at 128^3 (567 / 542 -> 462 / 453 ms); a DFSPH step of the
SPlisHSPlasH dam break 13 % faster (62 / 67 -> 54 / 58 ms). Results are bitwise the same.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import threading
import time
from collections.abc import Callable
from typing import Any

_SOURCE = r"""
// Freestanding (Warp's clang, no system headers): declarations of what is used.
typedef unsigned long size_t;
typedef unsigned long pthread_t;
extern "C" int pthread_create(pthread_t*, const void*, void* (*)(void*), void*);
extern "C" int pthread_detach(pthread_t);
extern "C" long syscall(long, ...);
extern "C" void* memcpy(void*, const void*, size_t);

#define SYS_FUTEX 202
#define FUTEX_WAIT_PRIVATE 128
#define FUTEX_WAKE_PRIVATE 129
#define SEQ __ATOMIC_SEQ_CST

typedef void (*kernel_fn)(void*, void*);
enum { MAX_BOUNDS = 64, MAX_ARGS = 16384 };

struct Job {
    kernel_fn fn;
    const char* bounds; long bounds_size, shape_offset, size_offset;
    const char* args; long args_size, start_offset;
    long n, chunk, chunks;
};

static Job job;
static unsigned gen;       // even: the job is ready to take (or there is none); odd: being written
static int active;         // workers inside the job
static int alive;          // worker threads running
static int sleepers;       // workers waiting on the futex
static int stopping;
static long next_chunk;    // chunks taken
static long done_chunks;   // chunks finished
static unsigned long spin_cycles;

static void take_chunks() {
    char b[MAX_BOUNDS];
    char a[MAX_ARGS];
    memcpy(b, job.bounds, job.bounds_size);
    memcpy(a, job.args, job.args_size);
    for (;;) {
        long k = __atomic_fetch_add(&next_chunk, 1, SEQ);
        if (k >= job.chunks)
            return;
        long start = k * job.chunk;
        long dim = job.n - start < job.chunk ? job.n - start : job.chunk;
        *(int*)(a + job.start_offset) = (int)start;
        *(unsigned int*)(b + job.shape_offset) = (unsigned int)dim;
        *(size_t*)(b + job.size_offset) = (size_t)dim;
        job.fn(b, a);
        __atomic_fetch_add(&done_chunks, 1, SEQ);
    }
}

static void* worker(void*) {
    unsigned seen = __atomic_load_n(&gen, SEQ);
    for (;;) {
        unsigned g;
        unsigned long t0 = __builtin_ia32_rdtsc();
        for (;;) {
            if (__atomic_load_n(&stopping, SEQ)) {
                __atomic_fetch_sub(&alive, 1, SEQ);
                return 0;
            }
            g = __atomic_load_n(&gen, SEQ);
            if (g != seen && (g & 1) == 0)
                break;
            if (__builtin_ia32_rdtsc() - t0 < spin_cycles) {
                __builtin_ia32_pause();
                continue;
            }
            // announce the sleep, then sleep only if no job was published meanwhile
            __atomic_fetch_add(&sleepers, 1, SEQ);
            if (__atomic_load_n(&gen, SEQ) == g && !__atomic_load_n(&stopping, SEQ))
                syscall(SYS_FUTEX, &gen, FUTEX_WAIT_PRIVATE, g, (void*)0, (void*)0, 0);
            __atomic_fetch_sub(&sleepers, 1, SEQ);
            t0 = __builtin_ia32_rdtsc();
        }
        // enter the job; back out if the caller began writing the next one meanwhile
        __atomic_fetch_add(&active, 1, SEQ);
        if (__atomic_load_n(&gen, SEQ) != g) {
            __atomic_fetch_sub(&active, 1, SEQ);
            continue;
        }
        seen = g;
        take_chunks();
        __atomic_fetch_sub(&active, 1, SEQ);
    }
}

static void wake_all() {
    if (__atomic_load_n(&sleepers, SEQ) > 0)
        syscall(SYS_FUTEX, &gen, FUTEX_WAKE_PRIVATE, 0x7fffffff, (void*)0, (void*)0, 0);
}

extern "C" unsigned long embrun_pool_rdtsc() { return __builtin_ia32_rdtsc(); }

// start `count` worker threads (after embrun_pool_stop); returns how many started
extern "C" int embrun_pool_start(int count, unsigned long spin) {
    spin_cycles = spin;
    int started = 0;
    for (int i = 0; i < count; ++i) {
        pthread_t t;
        __atomic_fetch_add(&alive, 1, SEQ);
        if (pthread_create(&t, (void*)0, worker, (void*)0) != 0) {
            __atomic_fetch_sub(&alive, 1, SEQ);
            break;
        }
        pthread_detach(t);
        ++started;
    }
    return started;
}

// stop the workers and wait until they have left
extern "C" void embrun_pool_stop() {
    __atomic_store_n(&stopping, 1, SEQ);
    while (__atomic_load_n(&alive, SEQ) > 0) {
        syscall(SYS_FUTEX, &gen, FUTEX_WAKE_PRIVATE, 0x7fffffff, (void*)0, (void*)0, 0);
        __builtin_ia32_pause();
    }
    __atomic_store_n(&stopping, 0, SEQ);
}

// a forked child has none of the parent's threads
extern "C" void embrun_pool_after_fork() {
    alive = active = sleepers = stopping = 0;
}

// run fn over n threads in chunks of `chunk` on the workers and the calling thread
extern "C" void embrun_pool_run(kernel_fn fn, const char* bounds, long bounds_size, long shape_offset,
                                long size_offset, const char* args, long args_size, long start_offset,
                                long n, long chunk) {
    unsigned g = __atomic_load_n(&gen, SEQ);  // only the calling thread writes gen (it wraps)
    __atomic_store_n(&gen, g + 1, SEQ);
    while (__atomic_load_n(&active, SEQ) != 0)
        __builtin_ia32_pause();
    job.fn = fn;
    job.bounds = bounds; job.bounds_size = bounds_size;
    job.shape_offset = shape_offset; job.size_offset = size_offset;
    job.args = args; job.args_size = args_size; job.start_offset = start_offset;
    job.n = n; job.chunk = chunk; job.chunks = (n + chunk - 1) / chunk;
    __atomic_store_n(&next_chunk, 0, SEQ);
    __atomic_store_n(&done_chunks, 0, SEQ);
    __atomic_store_n(&gen, g + 2, SEQ);
    wake_all();
    take_chunks();
    while (__atomic_load_n(&done_chunks, SEQ) < job.chunks)
        __builtin_ia32_pause();
}
"""

#: the argument struct of the C entry point is at most this large (see MAX_ARGS)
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
        """A launch packed by :mod:`embrun.cpu_launch` (``n`` threads) in chunks of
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


def _build(spin_us: float) -> NativePool:
    import warp as wp
    from warp._src import build, context

    wp.init()
    runtime = context.runtime
    tag = hashlib.sha1((_SOURCE + wp.config.version).encode()).hexdigest()[:12]
    cache = os.path.join(wp.config.kernel_cache_dir, f"embrun_pool_{tag}")
    os.makedirs(cache, exist_ok=True)
    obj = os.path.join(cache, "pool.o")
    if not os.path.exists(obj):
        src = os.path.join(cache, f"pool_{os.getpid()}.cpp")
        tmp = os.path.join(cache, f"pool_{os.getpid()}.o")
        with open(src, "w") as f:
            f.write(_SOURCE)
        build.build_cpu(tmp, src)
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
    return (os.environ.get("EMBRUN_NATIVE_POOL", "1") != "0" and platform.system() == "Linux"
            and platform.machine().lower() in ("x86_64", "amd64"))


def get(spin_us: float | Callable[[], float]) -> NativePool | None:
    """The native pool, built on first use with workers that spin ``spin_us`` microseconds
    (or what the callable returns, asked only then) for the next launch before they
    sleep; None where it is not available or cannot be built (the backend's Python
    workers split then)."""
    global _pool, _tried
    if _tried:
        return _pool
    with _lock:
        if not _tried:
            if available():
                try:
                    _pool = _build(spin_us() if callable(spin_us) else spin_us)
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
