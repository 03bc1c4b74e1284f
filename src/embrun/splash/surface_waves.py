"""The waves of a :class:`~embrun.splash.waves.HeightFieldWaves` on a surface mesh (the meshes of
``embrun surface``): each vertex moves along its normal by the height sampled under it, where
the surface faces up and lies over the calm (active) cells.

Two weights fade the displacement out instead of cutting it, so the mesh gets no crease: the
normal's up component (none at or below ``min_up``, all from ``full_up``, smoothstep between)
and the active mask sampled bilinearly (a ramp one cell wide at the border of the calm region).
"""

from __future__ import annotations

import numpy as np

from embrun.errors import SceneError
from embrun.splash.waves import HeightFieldWaves


def displace_mesh(
    vertices: np.ndarray,
    normals: np.ndarray,
    waves: HeightFieldWaves,
    min_up: float = 0.5,
    full_up: float = 0.8,
) -> np.ndarray:
    """``vertices`` (V, 3) moved along their ``normals`` (V, 3; any length, normalised here) by
    ``h * w_up * w_active``; a new array of the vertices' dtype."""
    v = np.asarray(vertices)
    n = np.asarray(normals, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise SceneError(f"must be a (V, 3) array, got shape {v.shape}", param="vertices")
    if n.shape != v.shape:
        raise SceneError(f"must have the vertices' shape {v.shape}, got {n.shape}", param="normals")
    if not np.all(np.isfinite(v)):
        raise SceneError("must be finite", param="vertices")
    if not np.all(np.isfinite(n)):
        raise SceneError("must be finite", param="normals")
    if not -1.0 <= min_up < full_up <= 1.0:
        raise SceneError(f"must lie in [min_up, 1] above min_up = {min_up}, got {full_up}", param="full_up")
    length = np.linalg.norm(n, axis=1)
    unit = np.divide(n, length[:, None], out=np.zeros_like(n), where=length[:, None] > 0)
    t = np.clip((unit[:, waves.up_axis] - min_up) / (full_up - min_up), 0.0, 1.0)
    w_up = t * t * (3.0 - 2.0 * t)
    xz = v[:, list(waves.horizontal_axes)].astype(np.float64)
    d = waves.sample(xz) * w_up * waves.active_weight(xz)
    return (v.astype(np.float64) + unit * d[:, None]).astype(v.dtype)
