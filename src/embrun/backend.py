"""Warp device choice and the CPU multi-core launch helper.

Warp runs one CPU launch on one thread. Gather-style kernels (each thread writes
only its own outputs) can be split into chunks that run on several threads at once.
Kernels that use atomics must never be split: CPU atomics are not atomic across threads.

Convention for splittable kernels: the first parameter is ``start: int`` and the
thread index is ``i = wp.tid() + start``. Use :func:`launch_gather` to launch them.

How a split launch is kept cheap:
  * the arguments are packed once (:mod:`embrun.cpu_launch`, or ``wp.launch(...,
    record_cmd=True)`` for what it does not pack); each chunk runs on a copy with its own
    ``start`` and size;
  * the chunks run on native worker threads (:mod:`embrun.cpu_pool`: pthreads taking
    chunks from an atomic counter, without the GIL; on 2 cores a split launch of an
    8-argument kernel costs 17 us, one unsplit launch 8 us);
    where those are not available, on persistent Python threads woken with plain locks
    (Warp releases the GIL during a CPU launch; about 120 us a split launch);
  * the calling thread and the workers take chunks from one shared list: a worker that
    wakes late (or whose core is busy) finds the work done, and the caller waits only
    for a chunk a worker has started;
  * whether to split at all is measured per kernel and size (log2 bucket): the first
    launches of a key alternate single and split runs, then the faster way is kept
    (:class:`_Tuner`). Outputs are bitwise the same either way, since the threads of a
    gather kernel only write their own outputs.
"""

from __future__ import annotations

import copy
import itertools
import os
import threading
import time
from collections import deque
from typing import Any

import warp as wp

from embrun import cpu_launch, cpu_pool
from embrun.errors import DeviceError

_VALID_DEVICES = ("auto", "cpu", "cuda")
_num_threads: int | None = None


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
                f"'{name}' was asked for, but this machine has no CUDA device; use 'cpu' or 'auto'",
                param="device",
            )
        return "cuda:0" if name == "cuda" else name
    raise DeviceError(f"unknown device '{name}'; allowed: auto, cpu, cuda, cuda:N")


def cpu_threads() -> int:
    """Number of CPU threads for gather launches (EMBRUN_THREADS or all cores)."""
    global _num_threads
    if _num_threads is None:
        env = os.environ.get("EMBRUN_THREADS")
        if env and not (env.strip().isdigit() and int(env) >= 1):
            raise DeviceError(f"EMBRUN_THREADS={env!r}: give a whole number of CPU threads, 1 or more")
        _num_threads = int(env) if env else max(1, os.cpu_count() or 1)
    return _num_threads


#: how long a native worker spins for the next launch before it sleeps, in microseconds
#: (the Python between two launches of a step takes 20-200 us)
SPIN_US = 300.0


def cpu_spin_us() -> float:
    """The native workers' spin time: EMBRUN_SPIN_US or :data:`SPIN_US` (0 where several
    runs share the cores: the workers then sleep at once, as OpenMP's passive wait)."""
    env = os.environ.get("EMBRUN_SPIN_US")
    if env is None:
        return SPIN_US
    try:
        value = float(env)
    except ValueError:
        value = -1.0
    if not 0.0 <= value <= 1e6:
        raise DeviceError(f"EMBRUN_SPIN_US={env!r}: give the CPU workers' spin time in microseconds, 0 to 1000000")
    return value


#: on/off switches of the CPU launch machinery (unset: on)
CPU_SWITCHES = ("EMBRUN_NATIVE_POOL", "EMBRUN_DIRECT_LAUNCH")


def check_cpu_switches() -> None:
    """Refuse a CPU switch set to anything but 0 (off) or 1 (on): a misspelt "off" would
    otherwise leave it on without a word."""
    for name in CPU_SWITCHES:
        env = os.environ.get(name)
        if env is not None and env not in ("0", "1"):
            raise DeviceError(f"{name}={env!r}: give 0 (off) or 1 (on)")


def set_cpu_threads(n: int) -> None:
    """Set the number of CPU threads used by :func:`launch_gather`."""
    global _num_threads, _workers
    _num_threads = max(1, int(n))
    if _workers is not None:
        _workers.shutdown()
        _workers = None
    with _splitting:  # not while a split launch runs
        cpu_pool.resize_started(_num_threads - 1)
    _tuner.reset()


class _Job:
    """One split launch: chunk starts taken from one list by every thread. Each thread
    runs its chunks through its own copy of the recorded Launch, setting ``start`` (and
    the size of a short last chunk) before each."""

    __slots__ = ("base", "n", "size", "starts", "count", "tickets", "done", "error")

    def __init__(self, base: Any, n: int, size: int) -> None:
        self.base, self.n, self.size = base, n, size
        self.starts = list(range(0, n, size))[::-1]  # taken from the end: chunk 0 first
        self.count = len(self.starts)
        self.tickets = itertools.count(1)  # next() is atomic: exactly one thread draws count
        self.done = threading.Lock()
        self.done.acquire()
        self.error: BaseException | None = None

    def own_launch(self) -> Any:
        """A copy of the recorded launch with its own packed ``start`` and bounds."""
        launch = copy.copy(self.base)
        launch.params = list(self.base.params)
        launch.fwd_args = list(self.base.fwd_args)
        launch.set_param_at_index(0, 0)
        return launch

    def work(self, launch: Any) -> bool:
        """Run chunks until none is left; True if this thread completed the last one."""
        last, dim = False, None
        while True:
            try:
                start = self.starts.pop()
            except IndexError:
                return last
            try:
                if dim != min(self.size, self.n - start):
                    dim = min(self.size, self.n - start)
                    launch.set_dim(dim)
                launch.set_param_at_index_from_ctype(0, start)  # in place: this thread's own
                launch.launch()
            except BaseException as e:  # re-raised by the calling thread
                self.error = e
            last = next(self.tickets) == self.count


class _Workers:
    """Persistent worker threads, each woken by its own lock (released = a wake token)."""

    def __init__(self, count: int) -> None:
        self.job: _Job | None = None
        self.stopping = False
        self.wake = [threading.Lock() for _ in range(count)]
        for lock in self.wake:
            lock.acquire()
        self.threads = [
            threading.Thread(target=self._loop, args=(lock,), name=f"embrun-cpu-{k}", daemon=True)
            for k, lock in enumerate(self.wake)
        ]
        for t in self.threads:
            t.start()

    def _loop(self, wake: threading.Lock) -> None:
        while True:
            wake.acquire()
            if self.stopping:
                return
            job = self.job  # the current job (maybe a later one than woke us), or None
            if job is not None and job.starts and job.work(job.own_launch()):
                job.done.release()

    def _wake_all(self) -> None:
        # only the calling thread releases the wake locks, so check-then-release is safe
        for lock in self.wake:
            if lock.locked():
                lock.release()

    def run(self, job: _Job) -> None:
        self.job = job
        self._wake_all()
        # the caller runs its chunks through the recorded launch itself
        if not job.work(job.base):  # a worker is running the last chunk
            job.done.acquire()
        self.job = None
        if job.error is not None:
            raise job.error

    def shutdown(self) -> None:
        self.stopping = True
        self._wake_all()
        for t in self.threads:
            t.join()


_workers: _Workers | None = None
#: held while the workers run a split launch (they serve one caller at a time)
_splitting = threading.Lock()


def _get_workers() -> _Workers:
    global _workers
    if _workers is None:
        _workers = _Workers(cpu_threads() - 1)
    return _workers


#: chunks per thread: small enough that the threads finish together when one starts late
CHUNKS_PER_THREAD = 4
#: fewest threads in a chunk
MIN_CHUNK = 256


def _launch_split(kernel: Any, n: int, inputs: list[Any], device: str, min_chunk: int) -> None:
    """The arguments packed once, then the chunks on all threads."""
    chunks = max(1, min(cpu_threads() * CHUNKS_PER_THREAD, n // min_chunk))
    if chunks == 1 or not _splitting.acquire(blocking=False):  # or another thread splits now
        _launch_single(kernel, n, inputs, device)
        return
    try:
        size = (n + chunks - 1) // chunks
        args = [0, *inputs]
        pool = cpu_pool.get(cpu_spin_us)  # the spin time is read only when the pool is built
        packed = cpu_launch.pack(kernel, n, args) if pool is not None else None
        base = None
        if packed is None:  # no native pool, or what cpu_launch leaves to wp.launch: Warp packs it
            base = wp.launch(kernel, dim=n, inputs=args, device=device, record_cmd=True)
            if base is None:  # nothing to run (wp.launch would run nothing)
                return
            packed = cpu_launch.from_recorded(base) if pool is not None else None
        if packed is not None:
            pool.resize(cpu_threads() - 1)
            if pool.run(packed, n, size):
                return
        if base is None:  # packed directly, but too large for the native copies
            base = wp.launch(kernel, dim=n, inputs=args, device=device, record_cmd=True)
        _get_workers().run(_Job(base, n, size))
    finally:
        _splitting.release()


def _launch_single(kernel: Any, n: int, inputs: list[Any], device: str) -> None:
    launch(kernel, n, [0, *inputs], device)


def launch(kernel: Any, n: int, inputs: list[Any], device: str) -> None:
    """One launch of ``kernel`` over ``n`` threads (``inputs``: all its parameters): on
    the CPU with the arguments packed directly (:mod:`embrun.cpu_launch`, about 10 us
    instead of 25 us), else through ``wp.launch``."""
    if device == "cpu":
        cpu_launch.launch(kernel, n, inputs)
    else:
        wp.launch(kernel, dim=n, inputs=inputs, device=device)


class _Choice:
    """Recent timings (seconds per thread) of one key, single and split, and the choice."""

    __slots__ = ("single", "split", "use_split", "budget")

    def __init__(self, samples: int) -> None:
        self.single: deque[float] = deque(maxlen=samples)
        self.split: deque[float] = deque(maxlen=samples)
        self.use_split = False
        #: seconds of launches the chosen way before the next one the other way
        self.budget = 0.0


class _Tuner:
    """Split or not, per key (kernel, log2 size, and the argument types of a generic kernel).

    The first launch of a key runs single and untimed (it may compile the module or
    build the overload). The next ones alternate split and single until each way has
    SAMPLES timings; from then on the way with the lower least time per thread over its
    last SAMPLES runs is used. One launch runs the other way whenever the chosen way
    has run EXPLORE times the time that exploring loses (the difference of the two), so
    that a choice made while the cores were busy with other work is revisited at a cost
    of at most 1 / EXPLORE of the time.
    """

    SAMPLES = 3
    EXPLORE = 50

    def __init__(self) -> None:
        self.choices: dict[tuple, _Choice] = {}

    def reset(self) -> None:
        self.choices.clear()

    def launch(self, kernel: Any, n: int, inputs: list[Any], device: str, min_chunk: int) -> None:
        key = (kernel, n.bit_length())
        if kernel.is_generic:
            key += tuple(getattr(a, "dtype", type(a)) for a in inputs)
        c = self.choices.get(key)
        if c is None:
            self.choices[key] = _Choice(self.SAMPLES)
            _launch_single(kernel, n, inputs, device)
            return
        warm = len(c.single) == len(c.split) == self.SAMPLES
        explore = warm and c.budget <= 0.0
        use_split = c.use_split != explore if warm else len(c.split) <= len(c.single)
        t0 = time.perf_counter()
        if use_split:
            _launch_split(kernel, n, inputs, device, min_chunk)
        else:
            _launch_single(kernel, n, inputs, device)
        dt = time.perf_counter() - t0
        (c.split if use_split else c.single).append(dt / n)
        if not warm or explore:
            if len(c.single) == len(c.split) == self.SAMPLES:
                best_split, best_single = min(c.split), min(c.single)
                c.use_split = best_split < best_single
                c.budget = self.EXPLORE * abs(best_split - best_single) * n
        else:
            c.budget -= dt
            c.use_split = min(c.split) < min(c.single)


_tuner = _Tuner()


def launch_gather(
    kernel: Any, n: int, inputs: list[Any], device: str, split: bool | None = None, min_chunk: int | None = None
) -> None:
    """Launch a gather kernel (first parameter ``start: int``) over ``n`` threads.

    On CUDA this is one launch. On the CPU with several threads the range is split
    into chunks that run concurrently, where that was measured to be faster for this
    kernel and size (``split`` forces one way). Only for kernels without atomics.
    ``min_chunk``: fewest threads in a chunk (default :data:`MIN_CHUNK`; fewer for
    kernels whose threads each do a block of work, as the reductions' partial passes).
    """
    if n <= 0:
        return
    min_chunk = MIN_CHUNK if min_chunk is None else max(1, int(min_chunk))
    if device != "cpu" or cpu_threads() == 1 or split is False:
        _launch_single(kernel, n, inputs, device)
        return
    if split:
        _launch_split(kernel, n, inputs, device, min_chunk)
        return
    if n < 2 * min_chunk:
        _launch_single(kernel, n, inputs, device)
        return
    _tuner.launch(kernel, n, inputs, device, min_chunk)
