"""What every `embrun` command shares: the app, bad-input handling (exit code 2), consoles."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console

from embrun.backend import DeviceError
from embrun.io.sequence import SequenceError
from embrun.scene import SceneError
from embrun.simulation import OutputExistsError
from embrun.solver import SolverError

app = typer.Typer(
    name="embrun",
    help="Liquid animation for computer graphics: simulate, post-process, mesh, render, export.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console()
err_console = Console(stderr=True)

#: Exit code for bad input (malformed scene, impossible parameter, missing or corrupt frame).
EXIT_BAD_INPUT = 2

F = TypeVar("F", bound=Callable[..., Any])


class UsageError(ValueError):
    """Bad command-line input that is not a scene or a sequence problem."""


BAD_INPUT = (SceneError, SequenceError, DeviceError, UsageError, OutputExistsError, SolverError)


def fail(message: str) -> None:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, markup=True, soft_wrap=True)
    raise typer.Exit(EXIT_BAD_INPUT)


def handles_bad_input(fn: F) -> F:
    """Turn bad-input exceptions into one clear message and exit code 2 (no traceback)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except BAD_INPUT as e:
            from rich.markup import escape

            err_console.print(f"[bold red]error:[/] {escape(str(e))}", soft_wrap=True)
            raise typer.Exit(EXIT_BAD_INPUT) from None
        except KeyboardInterrupt:
            err_console.print("interrupted; complete frames are kept (continue with --resume)")
            sys.exit(130)

    return wrapper  # type: ignore[return-value]
