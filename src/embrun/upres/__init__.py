"""Up-resing data: the correspondence between two runs of a scene.

- :mod:`~embrun.upres.grid`: the common cell grid of two runs and trilinear sampling on it;
- :mod:`~embrun.upres.sdf`: a frame's liquid as a signed distance field on that grid;
- :mod:`~embrun.upres.flow`: bidirectional multi-scale optical flow between two SDFs;
- :mod:`~embrun.upres.level_projection`: displaced particles projected onto their level of the
  other liquid, on SDFs finer than the flow's grid;
- :mod:`~embrun.upres.align`: key events of a run and the monotone time warp between two;
- :mod:`~embrun.upres.correspondence`: per-particle target displacements of a low-resolution run
  towards a high-resolution one, and the blend of two runs (``interpolate``);
- the Chamfer distance between point sets is :mod:`embrun.metrics` (shared with the splash benchmark).
"""

from embrun.upres.correspondence import correspond, interpolate

__all__ = ["correspond", "interpolate"]
