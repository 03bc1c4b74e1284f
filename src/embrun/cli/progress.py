"""A rich progress bar (frames, frames/s, ETA) that library callbacks can drive."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from embrun.cli.common import err_console


class _Rate(TextColumn):
    def __init__(self, unit: str = "frames") -> None:
        super().__init__("")
        self.unit = unit

    def render(self, task):  # type: ignore[override]
        speed = task.finished_speed or task.speed
        return f"{speed:.2f} {self.unit}/s" if speed else f"- {self.unit}/s"


@contextmanager
def frame_progress(description: str, unit: str = "frames") -> Iterator[Callable[..., None]]:
    """Yield ``update(done, total, *_)`` for a library ``progress`` callback. The bar shows
    from the first update on, so input refused before any work prints its error alone."""
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), _Rate(unit),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    bar = Progress(*columns, console=err_console, transient=False)
    task = bar.add_task(description, total=None)
    started = False

    def update(done: int, total: int, *_: object) -> None:
        nonlocal started
        if not started:
            bar.start()
            started = True
        bar.update(task, completed=done, total=total)

    try:
        yield update
    finally:
        if started:
            bar.stop()
