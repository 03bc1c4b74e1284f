"""The `embrun` command. Each sub-module registers its commands on the shared app."""

from embrun.cli import (  # noqa: F401  (each registers its commands)
    dataset,
    export,
    importer,
    info,
    interpolate,
    render,
    run,
    splash,
    surface,
    train,
    upres,
    wedge,
)
from embrun.cli.common import app

__all__ = ["app"]
