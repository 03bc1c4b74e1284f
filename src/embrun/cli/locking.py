"""Commands that write into a run folder hold its lock (embrun.io.lock) while they run."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

from embrun.io.lock import post_process_lock, run_lock

F = TypeVar("F", bound=Callable[..., Any])


def _command(fn: Callable[..., Any], kwargs: dict[str, Any]) -> str:
    return f"embrun {fn.__name__}" + (" --resume" if kwargs.get("resume") else "")


def writes_run(folder: str) -> Callable[[F], F]:
    """The command writes the run folder given as its argument ``folder`` (run, demo)."""

    def decorate(fn: F) -> F:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            with run_lock(kwargs[folder], _command(fn, kwargs)):
                return fn(*args, **kwargs)

        return wrapper  # type: ignore[return-value]

    return decorate


def writes_into_run(run: str, output: str | None = None) -> Callable[[F], F]:
    """The command post-processes the run given as argument ``run`` into its argument
    ``output`` (None or absent: a folder inside the run); it holds the run's lock when it
    writes inside the run."""

    def decorate(fn: F) -> F:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            target = kwargs.get(output) if output else None
            with post_process_lock(kwargs[run], target, _command(fn, kwargs)):
                return fn(*args, **kwargs)

        return wrapper  # type: ignore[return-value]

    return decorate
