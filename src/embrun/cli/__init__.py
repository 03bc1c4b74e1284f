"""The `embrun` command. Each sub-module registers its commands on the shared app."""

from embrun.cli import export, importer, info, render, run, splash, surface, wedge  # noqa: F401  (register commands)
from embrun.cli.common import app

__all__ = ["app"]
