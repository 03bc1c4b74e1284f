"""embrun: liquid animation for computer graphics.

Python entry points::

    scene = embrun.load_scene("scenes/dam_break.json")
    embrun.simulate(scene, "out/dam_break")
    seq = embrun.read_sequence("out/dam_break")
"""

__version__ = "0.1.0"

import warp as _wp  # noqa: E402

_wp.config.log_level = _wp.LOG_ERROR  # Warp banners and module-load lines stay out of embrun output
_wp.config.enable_backward = False  # no autodiff in the solvers: faster builds

from embrun.io.sequence import Frame, Sequence, read_sequence  # noqa: E402
from embrun.scene import Scene, SceneError, load_scene  # noqa: E402
from embrun.simulation import RunSummary, simulate  # noqa: E402

__all__ = [
    "Frame",
    "RunSummary",
    "Scene",
    "SceneError",
    "Sequence",
    "__version__",
    "load_scene",
    "read_sequence",
    "simulate",
]
