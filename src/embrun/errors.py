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

from collections.abc import Callable, Mapping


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


class DeviceError(EmbrunError, ValueError):
    """The requested compute device (or CPU thread setting) does not exist on this machine."""


class SolverError(EmbrunError, RuntimeError):
    """A solver cannot go on (e.g. a setup that produces no particles)."""


class MissingExtraError(EmbrunError, RuntimeError):
    """A feature needs an optional extra (``pip install 'embrun[batch]'``) that is not installed."""


class BlowUpError(EmbrunError, RuntimeError):
    """The simulation produced NaN or particles faster than the time step allows."""
