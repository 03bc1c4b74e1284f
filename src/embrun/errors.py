"""Every error embrun raises on purpose, in one module that all layers import.

Bad input (:class:`SceneError`, :class:`SequenceError`, :class:`DeviceError`,
:class:`OutputExistsError`) is refused with one message that names the field, file or
parameter; the CLI turns it into exit code 2. :class:`SolverError` and
:class:`BlowUpError` stop a run that cannot go on.

Messages name library parameters as a Python caller writes them (``end_time``,
``force=True``): an error built with ``param`` and ``switches`` keeps them apart from the
rest of the text, so that a front end with its own names for them (the CLI's options)
can render the same message with :meth:`EmbrunError.render`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from typing import Any


def python_name(param: str, switch: bool) -> str:
    """How a Python caller writes a parameter: ``end_time``, or ``force=True`` for a switch."""
    return f"{param}=True" if switch else param


class EmbrunError(Exception):
    """Base of embrun's errors.

    ``param``: the parameter the message is about; the message starts with it
    ("end_time: must be > 0, got -1.0"). ``switches``: boolean parameters that would fix
    it, each with what it does ({"force": "replace it"}), appended as
    "; pass force=True to replace it".
    """

    def __init__(self, problem: str, *, param: str | None = None, switches: Mapping[str, str] | None = None) -> None:
        self.problem = problem
        self.param = param
        self.switches = dict(switches or {})
        super().__init__(self.render())

    def render(self, name: Callable[[str, bool], str] = python_name) -> str:
        """The message, with each parameter written by ``name(param, switch)``."""
        text = f"{name(self.param, False)}: {self.problem}" if self.param else self.problem
        if self.switches:
            fixes = " or ".join(f"{name(p, True)} to {what}" for p, what in self.switches.items())
            text += f"; pass {fixes}"
        return text


class SceneError(EmbrunError, ValueError):
    """A scene that cannot be run: malformed file, bad field, impossible geometry."""


class GeometryError(SceneError):
    """A mesh or shape that cannot be used: missing, malformed, not closed, misplaced."""


class SequenceError(EmbrunError, ValueError):
    """A Sequence folder that cannot be read: missing metadata, missing or corrupt frame."""


class OutputCollisionError(SequenceError):
    """An output path exists and was not written by embrun."""


class OutputExistsError(EmbrunError, ValueError):
    """The output folder holds a run already and neither force nor resume was given."""


class OutputError(EmbrunError, OSError):
    """An output cannot be written: no space left, a read-only or forbidden folder, a file
    where a folder belongs, a name too long for the file system. ``errno`` is the failed
    write's (``errno.ENOSPC``, ...)."""

    def __init__(self, problem: str, *, errno: int | None = None, param: str | None = None,
                 switches: Mapping[str, str] | None = None) -> None:
        super().__init__(problem, param=param, switches=switches)
        self.errno = errno


class DeviceError(EmbrunError, ValueError):
    """The requested compute device (or CPU thread setting) does not exist on this machine."""


class SolverError(EmbrunError, RuntimeError):
    """A solver cannot go on (e.g. a setup that produces no particles)."""


class ModelError(EmbrunError, ValueError):
    """A trained model file that cannot be used: missing, not a model, another format or version."""


class MissingExtraError(EmbrunError, RuntimeError):
    """A feature needs an optional extra (``pip install 'embrun[batch]'``) that is not installed."""


class BlowUpError(EmbrunError, RuntimeError):
    """The simulation produced NaN or particles faster than the time step allows."""


# -- arguments of the Python API: the documented error types, not a TypeError from deep inside


def _given(value: Any) -> str:
    return f"got {type(value).__name__} {value!r}"[:120]


def path_argument(value: Any, param: str, error: type[EmbrunError]) -> str | os.PathLike:
    """``value`` when it is a path (str or os.PathLike, not empty); else ``error`` naming ``param``."""
    if isinstance(value, os.PathLike) or (isinstance(value, str) and value):
        return value
    raise error(f"expected a path (str or pathlib.Path), {_given(value)}", param=param)


def switch_argument(value: Any, param: str, error: type[EmbrunError]) -> bool:
    """``value`` when it is True or False; else ``error`` naming ``param``."""
    if isinstance(value, bool):
        return value
    raise error(f"expected True or False, {_given(value)}", param=param)


def positive_argument(value: Any, param: str, error: type[EmbrunError]) -> float:
    """``value`` as a float when it is a finite number > 0; else ``error`` naming ``param``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise error(f"expected a number, {_given(value)}", param=param)
    if not (math.isfinite(value) and value > 0):
        raise error(f"must be finite and > 0, got {value}", param=param)
    return float(value)


def instance_argument(value: Any, kind: type, param: str, error: type[EmbrunError], how: str) -> Any:
    """``value`` when it is a ``kind``; else ``error`` naming ``param`` and ``how`` to get one."""
    if isinstance(value, kind):
        return value
    raise error(f"expected a {kind.__name__} ({how}), {_given(value)}", param=param)
