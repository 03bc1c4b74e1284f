"""Jobs on Ray: the part every batch command shares (``wedge``, ``dataset``).

Ray (the ``batch`` extra) is imported only here and by the commands' orchestration, when a
job runs. Without an address a local Ray of ``workers * cpus_per_run`` CPUs is started for
the job and shut down after it; an address (``auto``, ``ray://host:10001``) submits to a
running cluster. A Ray already initialised in this process is used as it is.

A job is one record of the index and the Ray tasks that make it (one run for a wedge
sample; two runs and the correspondence after them for a dataset sample): the result of its
last task updates the record. At most ``workers`` jobs are in flight; on an interruption
every task of the running jobs is cancelled (their folders resume later) and the jobs are
marked ``interrupted``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from embrun.errors import DeviceError, MissingExtraError

#: called with every record at the start of a job and after each of its jobs ends
Progress = Callable[[list[dict[str, Any]]], None]

#: how long an interrupted job waits for its cancelled tasks' workers to end
_CANCEL_WAIT_S = 60.0


@dataclass(frozen=True)
class Job:
    """One record (by index) and how to start its tasks: ``submit()`` returns their object
    references, the last one's result (a dict) updating the record."""

    index: int
    submit: Callable[[], list[Any]]


@dataclass
class JobResult:
    """What a batch command did: every record, and which ran in this call or were kept."""

    out: Path
    records: list[dict[str, Any]]
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r["status"] == "failed"]


def import_ray():
    """The ray module; MissingExtraError naming the extra when it is not installed."""
    # workers run this process's Python: Ray's `uv run` hook would instead package the working
    # folder and build an environment for every worker
    os.environ.setdefault("RAY_ENABLE_UV_RUN_RUNTIME_ENV", "0")
    # a Ray started here runs its workers at this process's priority (Ray's default puts them 15
    # nicer, so on a machine shared with other work they get a sliver of the CPU); nice the
    # command to make a job yield
    os.environ.setdefault("RAY_worker_niceness", "0")
    try:
        import ray
    except ImportError:
        raise MissingExtraError("this command runs on Ray, which is not installed: install embrun's 'batch' extra "
                                "(pip install 'embrun[batch]', or uv sync --extra batch)") from None
    return ray


def check_counts(workers: int | None, cpus_per_run: int) -> None:
    """DeviceError naming ``cpus_per_run`` or ``workers`` when one is below 1."""
    if cpus_per_run < 1:
        raise DeviceError(f"give 1 or more CPU threads per run, got {cpus_per_run}", param="cpus_per_run")
    if workers is not None and workers < 1:
        raise DeviceError(f"give 1 or more workers, got {workers}", param="workers")


def default_workers(workers: int | None, address: str | None, cpus_per_run: int) -> int | None:
    """The workers of a job: as given; locally the cores / ``cpus_per_run``; on a cluster
    every job may run at once (None)."""
    if workers is None and address is None:
        return max(1, (os.cpu_count() or 1) // cpus_per_run)
    return workers


def remote(ray, fn: Callable[..., Any], cpus_per_run: int):
    """``fn`` as a Ray task of ``cpus_per_run`` CPUs, never retried (a failure is recorded)."""
    return ray.remote(fn).options(num_cpus=cpus_per_run, max_retries=0)


def run_jobs(ray, jobs: list[Job], records: list[dict[str, Any]], address: str | None, workers: int | None,
             cpus_per_run: int, save: Callable[[], None], changed: Callable[[], None]) -> None:
    """Run ``jobs`` on Ray, at most ``workers`` at once, updating their records as each ends
    (``changed()`` after each); on an interruption the running ones are cancelled and marked
    ``interrupted`` (``save()``), and the interruption goes on."""
    started = not ray.is_initialized()
    if started:
        if address is None:
            ray.init(num_cpus=workers * cpus_per_run, include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False)
    limit = workers or len(jobs)
    queue = list(jobs)
    running: dict[Any, tuple[Job, list[Any]]] = {}
    try:
        while queue or running:
            while queue and len(running) < limit:
                job = queue.pop(0)
                refs = job.submit()
                running[refs[-1]] = (job, refs)
                records[job.index]["status"] = "running"
            changed()
            (ref,), _ = ray.wait(list(running), num_returns=1)
            job, _ = running.pop(ref)
            try:
                records[job.index].update(ray.get(ref))
            except ray.exceptions.RayError as e:  # a worker died (out of memory, killed)
                records[job.index].update(status="failed", error=f"{type(e).__name__}: {e}")
    except BaseException:
        every = [r for _, refs in running.values() for r in refs]
        for r in every:
            ray.cancel(r, force=True)
        for job, _ in running.values():
            records[job.index]["status"] = "interrupted"
        # until the killed workers are gone their run locks hold the folders: wait for them
        if every:
            ray.wait(every, num_returns=len(every), timeout=_CANCEL_WAIT_S)
        save()
        raise
    finally:
        if started:
            ray.shutdown()
    changed()
