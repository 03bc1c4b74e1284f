"""One progress bar for a batch job (wedge, dataset), with a line for each sample as it ends."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from embrun.cli.common import console, err_console

#: exit code of a job where one or more samples failed (the others finished; see its index)
EXIT_SAMPLES_FAILED = 1

_MARK = {"failed": "[red]failed[/]", "interrupted": "[yellow]interrupted[/]"}


class JobBar:
    """Drives the bar from the job's records: ``label`` names the job, records are named by
    their ``name_key`` and a finished one has status ``ok``."""

    def __init__(self, bar: Progress, label: str, name_key: str, ok: str) -> None:
        self.bar, self.label, self.name_key, self.ok = bar, label, name_key, ok
        self.task, self.shown = None, set()

    def __call__(self, records: list[dict[str, Any]]) -> None:
        counts = {s: sum(r["status"] == s for r in records) for s in (self.ok, "failed", "running", "pending")}
        if self.task is None:
            self.task = self.bar.add_task(self.label, total=len(records))
            self.shown = {r[self.name_key] for r in records if r["status"] == self.ok}  # kept from an earlier run
        for r in records:
            if r["status"] in (self.ok, "failed") and r[self.name_key] not in self.shown:
                self.shown.add(r[self.name_key])
                why = f": {r['error']}" if r["error"] else ""
                wall = self.wall(r)
                mark = _MARK.get(r["status"], f"[green]{self.ok}[/]")
                self.bar.console.print(f"{mark} {r[self.name_key]}{wall}{why}", highlight=False, soft_wrap=True)
        self.bar.update(self.task, completed=counts[self.ok] + counts["failed"],
                        description=f"{self.label}: {counts[self.ok]} {self.ok}, {counts['failed']} failed, "
                                    f"{counts['running']} running, {counts['pending']} waiting")

    @staticmethod
    def wall(r: dict[str, Any]) -> str:
        """The sample's wall time: the wedge's ``wall_time``, or the sum of a dataset's ``wall_s``."""
        t = r.get("wall_time")
        if t is None and isinstance(r.get("wall_s"), dict):
            parts = [v for v in r["wall_s"].values() if v is not None]
            t = sum(parts) if parts else None
        return f" ({t:.1f} s)" if t is not None else ""


@contextmanager
def job_bar(label: str, name_key: str, ok: str, enabled: bool):
    """A :class:`JobBar` on stderr for the length of the job (hidden when not ``enabled``)."""
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=err_console, transient=False, disable=not enabled) as bar:
        yield JobBar(bar, label, name_key, ok)


def report(result: Any, ok: str, name_key: str, where: str) -> None:
    """The job's last lines: how many samples are ``ok`` (and kept from before), ``where``
    its outputs are; the failed ones named, exit code EXIT_SAMPLES_FAILED."""
    n, failed = len(result.records), len(result.failed)
    kept = f", {len(result.skipped)} kept from before" if result.skipped else ""
    console.print(f"{n - failed} of {n} samples {ok}{kept}; {where}", highlight=False, soft_wrap=True)
    if failed:
        err_console.print(f"[bold red]{failed} of {n} samples failed:[/] "
                          + ", ".join(r[name_key] for r in result.failed), soft_wrap=True)
        raise typer.Exit(EXIT_SAMPLES_FAILED)
