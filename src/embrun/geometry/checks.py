"""Scene geometry checks run at load time (scene.scene_from_dict): meshes, placement, overlaps.

Cheap tests first (mesh loading, bounds), then exact tests for box/sphere pairs
and a lattice sample test for anything involving a mesh.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from embrun.errors import GeometryError, SceneError
from embrun.geometry.sampling import lattice, shape_bounds
from embrun.geometry.sdf import signed_distance
from embrun.geometry.shapes import BoxShape, MeshShape, SphereShape

if TYPE_CHECKING:
    from embrun.scene import Scene

_EPS = 1e-9
#: most points in one overlap sample test
_MAX_SAMPLES = 40_000


def _label(section: str, k: int, shape) -> str:
    return f"{section}.{k} ({shape.shape})"


def _boxes_overlap(alo, ahi, blo, bhi, tol: float) -> bool:
    """Open intersection (positive volume, beyond ``tol``)."""
    return bool(np.all(np.minimum(ahi, bhi) - np.maximum(alo, blo) > tol))


def _analytic_overlap(a, b, tol: float) -> bool | None:
    """Exact interior overlap for box/sphere pairs, None for other pairs."""
    if isinstance(a, BoxShape) and isinstance(b, BoxShape):
        return _boxes_overlap(a.min, a.max, b.min, b.max, tol)
    if isinstance(a, SphereShape) and isinstance(b, SphereShape):
        gap = np.linalg.norm(np.subtract(a.center, b.center)) - a.radius - b.radius
        return bool(gap < -tol)
    if isinstance(a, SphereShape) and isinstance(b, BoxShape):
        a, b = b, a
    if isinstance(a, BoxShape) and isinstance(b, SphereShape):
        d = float(signed_distance(a, np.array([b.center]))[0])
        return bool(d < b.radius - tol)
    return None


def _sampled_overlap(fluid, solid, lo, hi, spacing: float) -> bool:
    """Lattice points in the bounds intersection that are inside both shapes."""
    extent = np.maximum(hi - lo, 0.0)
    h = min(spacing, float(extent.max()) / 4.0)
    # keep the sample count bounded for fine resolutions
    h = max(h, float(np.prod(np.maximum(extent, h))) ** (1 / 3) / _MAX_SAMPLES ** (1 / 3))
    pts = lattice(lo, hi, h)
    tol = 1e-6 * h
    for s in (fluid, solid):
        if len(pts):
            pts = pts[signed_distance(s, pts) < -tol]
    return len(pts) > 0


def check_scene_geometry(scene: Scene, source: str = "scene") -> None:
    """Refuse a scene whose meshes or placement cannot be simulated (one clear message).

    Refused: a mesh file that is missing, malformed or not closed; a mesh fluid
    outside the domain; a fluid volume overlapping an obstacle; an obstacle
    entirely outside the domain.
    """
    dlo, dhi = np.asarray(scene.domain.min, dtype=float), np.asarray(scene.domain.max, dtype=float)
    scale = float((dhi - dlo).max())
    tol = _EPS * scale
    spacing = scene.solver.spacing(scene.domain)  # the run's resolution

    def bounds_of(section: str, k: int, shape):
        try:
            return shape_bounds(shape)
        except GeometryError as e:
            raise GeometryError(f"{source}: {_label(section, k, shape)}: {e}") from None

    fluid_bounds = [bounds_of("fluids", k, f) for k, f in enumerate(scene.fluids)]
    obstacle_bounds = [bounds_of("obstacles", k, o) for k, o in enumerate(scene.obstacles)]

    for k, (f, (lo, hi)) in enumerate(zip(scene.fluids, fluid_bounds, strict=True)):
        if isinstance(f, MeshShape) and (np.any(lo < dlo - tol) or np.any(hi > dhi + tol)):
            raise SceneError(
                f"{source}: {_label('fluids', k, f)}, bounds {tuple(np.round(lo, 6))}.."
                f"{tuple(np.round(hi, 6))}, lies outside the domain {scene.domain.min}..{scene.domain.max}"
            )

    for k, (o, (lo, hi)) in enumerate(zip(scene.obstacles, obstacle_bounds, strict=True)):
        if not _boxes_overlap(lo, hi, dlo, dhi, tol):
            raise SceneError(
                f"{source}: {_label('obstacles', k, o)}, bounds {tuple(np.round(lo, 6))}.."
                f"{tuple(np.round(hi, 6))}, lies entirely outside the domain "
                f"{scene.domain.min}..{scene.domain.max}"
            )

    for i, (f, (flo, fhi)) in enumerate(zip(scene.fluids, fluid_bounds, strict=True)):
        for j, (o, (olo, ohi)) in enumerate(zip(scene.obstacles, obstacle_bounds, strict=True)):
            if not _boxes_overlap(flo, fhi, olo, ohi, tol):
                continue
            overlap = _analytic_overlap(f, o, tol)
            if overlap is None:
                overlap = _sampled_overlap(f, o, np.maximum(flo, olo), np.minimum(fhi, ohi), spacing)
            if overlap:
                raise SceneError(
                    f"{source}: {_label('fluids', i, f)} overlaps {_label('obstacles', j, o)}; "
                    "liquid must not start inside a solid"
                )
