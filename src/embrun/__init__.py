"""embrun: liquid animation for computer graphics.

Python entry points::

    scene = embrun.load_scene("scenes/dam_break.json")
    embrun.simulate(scene, "out/dam_break")
    seq = embrun.read_sequence("out/dam_break")
"""

import warp as _wp

from embrun.version import __version__

_wp.config.log_level = _wp.LOG_ERROR  # Warp banners and module-load lines stay out of embrun output
_wp.config.enable_backward = False  # no autodiff in the solvers: faster builds

from embrun.errors import (  # noqa: E402
    BlowUpError,
    DeviceError,
    EmbrunError,
    GeometryError,
    OutputError,
    OutputExistsError,
    SceneError,
    SequenceError,
    SolverError,
)
from embrun.io.importer import import_points  # noqa: E402
from embrun.io.sequence import Frame, Sequence, read_sequence  # noqa: E402
from embrun.scene import Scene, load_scene  # noqa: E402
from embrun.simulation import RunSummary, simulate  # noqa: E402

__all__ = [
    "BlowUpError",
    "DeviceError",
    "EmbrunError",
    "Frame",
    "GeometryError",
    "OutputError",
    "OutputExistsError",
    "RunSummary",
    "Scene",
    "SceneError",
    "Sequence",
    "SequenceError",
    "SolverError",
    "__version__",
    "import_points",
    "load_scene",
    "read_sequence",
    "simulate",
]
