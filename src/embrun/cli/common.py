"""What every `embrun` command shares: the app, bad-input handling (exit code 2), consoles."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console

from embrun.errors import (
    DeviceError,
    EmbrunError,
    MissingExtraError,
    ModelError,
    OutputError,
    OutputExistsError,
    SceneError,
    SequenceError,
    SolverError,
)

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


BAD_INPUT = (SceneError, SequenceError, DeviceError, UsageError, OutputExistsError, OutputError, SolverError,
             MissingExtraError, ModelError)


#: library parameters whose option is not ``--`` and the parameter with dashes
_OPTION_OF = {"overrides": "--set", "fmt": "--format", "out_dir": "--output", "zip_values": "--zip",
              "steps": "--project-steps"}


def option_name(param: str, switch: bool) -> str:
    """The command-line option that gives the library parameter ``param``."""
    return _OPTION_OF.get(param, "--" + param.replace("_", "-"))


def message_of(e: Exception) -> str:
    """The error's message, naming the options that give the parameters it names."""
    return e.render(option_name) if isinstance(e, EmbrunError) else str(e)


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

            err_console.print(f"[bold red]error:[/] {escape(message_of(e))}", soft_wrap=True)
            raise typer.Exit(EXIT_BAD_INPUT) from None
        except OSError as e:  # the file system refused a path the user gave (read or written)
            from rich.markup import escape

            from embrun.io.atomic import os_error_reason

            where = f"'{e.filename}': " if e.filename else ""
            err_console.print(f"[bold red]error:[/] {escape(where + os_error_reason(e, e.filename))}",
                              soft_wrap=True)
            raise typer.Exit(EXIT_BAD_INPUT) from None
        except KeyboardInterrupt:
            err_console.print("interrupted; complete frames are kept (continue with --resume)")
            sys.exit(130)

    return wrapper  # type: ignore[return-value]
