"""Python worker threads for split CPU launches, where the native pool is not available.

Warp releases the GIL while a CPU launch runs, so persistent Python threads, woken with
plain locks, can run the chunks of a gather kernel at once. Each runs its chunks through
its own copy of the launch Warp recorded (``wp.launch(..., record_cmd=True)``), setting
``start`` and the size of a short last chunk before each. The calling thread and the
workers take chunks from one shared list: a worker that wakes late (or whose core is busy)
finds the work done, and the caller waits only for a chunk a worker has started.
"""

from __future__ import annotations

import copy
import itertools
import threading
from typing import Any


class Job:
    """One split launch: chunk starts taken from one list by every thread."""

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


class Workers:
    """Persistent worker threads, each woken by its own lock (released = a wake token)."""

    def __init__(self, count: int) -> None:
        self.job: Job | None = None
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

    def run(self, job: Job) -> None:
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


_workers: Workers | None = None


def run(base: Any, n: int, size: int, threads: int) -> None:
    """The recorded launch ``base`` over ``n`` threads in chunks of ``size``, on ``threads``
    threads (the calling one and workers started on first use)."""
    global _workers
    if _workers is None:
        _workers = Workers(threads - 1)
    _workers.run(Job(base, n, size))


def shutdown() -> None:
    """Stop the workers (the next split launch starts them at the current thread count)."""
    global _workers
    if _workers is not None:
        _workers.shutdown()
        _workers = None
