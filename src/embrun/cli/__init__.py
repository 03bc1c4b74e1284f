"""The `embrun` command. Each sub-module registers its commands on the shared app."""

from embrun.cli import export, importer, info, interpolate, render, run, surface  # noqa: F401  (register commands)
from embrun.cli.common import app

__all__ = ["app"]
