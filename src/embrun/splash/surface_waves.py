"""The waves of a :class:`~embrun.splash.waves.HeightFieldWaves` on a surface mesh (the meshes of
``embrun surface``): each vertex moves along its normal by the height sampled under it, where
the surface faces up and lies over the calm (active) cells.

Two weights fade the displacement out instead of cutting it, so the mesh gets no crease: the
normal's up component (none at or below ``min_up``, all from ``full_up``, smoothstep between)
and the active mask sampled bilinearly (a ramp one cell wide at the border of the calm region).

:func:`wave_displacement` applies it to the meshes of ``embrun surface`` on a splash output,
from the height field each frame stored (:func:`stored_waves`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from embrun.errors import SceneError
from embrun.io.sequence import Frame
from embrun.io.surface_mesh import SurfaceMesh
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


def up_index(meta: dict) -> int:
    """The index of a Sequence's up axis (its meta's ``up_axis``, y by default)."""
    return {"x": 0, "y": 1, "z": 2}.get(str(meta.get("up_axis", "y")), 1)


def stored_waves(steps: dict[str, np.ndarray], up_axis: int = 1, device: str = "cpu") -> HeightFieldWaves | None:
    """The height field a splash output stored in a frame's ``steps`` (``splash_wave_height``,
    ``splash_wave_grid``, ``splash_wave_active`` where present, else every cell calm), as a
    :class:`HeightFieldWaves` to sample; None when the frame has none."""
    height, grid = steps.get("splash_wave_height"), steps.get("splash_wave_grid")
    if height is None or grid is None:
        return None
    h = np.asarray(height, dtype=np.float64)
    lo, cell = np.asarray(grid[:2], dtype=np.float64), float(grid[2])
    hi = lo + (np.asarray(h.shape) - 0.5) * cell       # the grid of h.shape cells
    waves = HeightFieldWaves(tuple(lo), tuple(hi), cell, 1.0, 0.0, device, up_axis)
    active = steps.get("splash_wave_active")
    active = np.ones(h.shape, dtype=bool) if active is None else np.asarray(active).reshape(h.shape) != 0
    waves.restore({"height": h, "velocity": np.zeros_like(h), "active": active, "clock": np.zeros(3)})
    return waves


def wave_displacement(up_axis: int = 1, device: str = "cpu"):
    """A ``displace`` hook for :func:`embrun.post.surface.mesh_sequence`: each frame's mesh
    moved along its normals by the wave heights stored in the frame (unchanged without)."""

    def displace(mesh: SurfaceMesh, frame: Frame) -> SurfaceMesh:
        waves = stored_waves(frame.steps, up_axis, device)
        if waves is None or mesh.normals is None or len(mesh.vertices) == 0:
            return mesh
        return replace(mesh, vertices=displace_mesh(mesh.vertices, mesh.normals, waves))

    return displace
