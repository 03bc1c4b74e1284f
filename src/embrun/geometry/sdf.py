"""Signed distance to scene shapes (negative inside), at points or on grids.

Boxes and spheres are analytic; meshes use a Warp BVH closest-point query with
the generalized winding number for a robust inside/outside sign
(``wp.mesh_query_point_sign_winding_number``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import warp as wp

from embrun.backend import init
from embrun.errors import GeometryError
from embrun.geometry.mesh import load_shape_mesh, warp_mesh
from embrun.geometry.shapes import BoxShape, Domain, MeshShape, SphereShape
from embrun.launch import launch

if TYPE_CHECKING:
    from embrun.scene import Scene

# shape kinds understood by shape_sdf
KIND_BOX = 0
KIND_SPHERE = 1
KIND_MESH = 2
KIND_WALLS = 3  # inside-out box: distance to the walls, negative outside the domain


@wp.func
def sdf_box(p: wp.vec3, lo: wp.vec3, hi: wp.vec3) -> float:
    """Exact box SDF: length(max(q, 0)) + min(max_component(q), 0), q = |p - c| - h."""
    c = 0.5 * (lo + hi)
    h = 0.5 * (hi - lo)
    d = p - c
    q = wp.vec3(wp.abs(d[0]) - h[0], wp.abs(d[1]) - h[1], wp.abs(d[2]) - h[2])
    outside = wp.vec3(wp.max(q[0], 0.0), wp.max(q[1], 0.0), wp.max(q[2], 0.0))
    return wp.length(outside) + wp.min(wp.max(q[0], wp.max(q[1], q[2])), 0.0)


@wp.func
def sdf_sphere(p: wp.vec3, c: wp.vec3, r: float) -> float:
    return wp.length(p - c) - r


@wp.func
def sdf_mesh(p: wp.vec3, mesh: wp.uint64) -> float:
    """Distance to the closest mesh point, signed by the winding number (< 0 inside)."""
    q = wp.mesh_query_point_sign_winding_number(mesh, p, 1.0e6, 2.0, 0.5)
    if q.result:
        cp = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        return q.sign * wp.length(p - cp)
    return 1.0e6


@wp.func
def shape_sdf(kind: int, a: wp.vec3, b: wp.vec3, r: float, mesh: wp.uint64, p: wp.vec3) -> float:
    """One SDF for every kind: box (a=lo, b=hi), sphere (a=c, r), mesh (id), walls (a=lo, b=hi)."""
    if kind == 0:
        return sdf_box(p, a, b)
    if kind == 1:
        return sdf_sphere(p, a, r)
    if kind == 2:
        return sdf_mesh(p, mesh)
    return -sdf_box(p, a, b)


@wp.kernel
def _sdf_points(
    start: int,
    kind: int,
    a: wp.vec3,
    b: wp.vec3,
    r: float,
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    out: wp.array(dtype=float),
):
    i = wp.tid() + start
    out[i] = shape_sdf(kind, a, b, r, mesh, points[i])


@wp.kernel
def _sdf_grid_min(
    start: int,
    kind: int,
    a: wp.vec3,
    b: wp.vec3,
    r: float,
    mesh: wp.uint64,
    origin: wp.vec3,
    h: float,
    nx: int,
    ny: int,
    nz: int,
    out: wp.array3d(dtype=float),
):
    """out[i,j,k] = min(out, sdf(origin + (ijk + 0.5) h)); gather over flat cell index."""
    t = wp.tid() + start
    k = t % nz
    j = (t // nz) % ny
    i = t // (ny * nz)
    p = origin + h * wp.vec3(float(i) + 0.5, float(j) + 0.5, float(k) + 0.5)
    out[i, j, k] = wp.min(out[i, j, k], shape_sdf(kind, a, b, r, mesh, p))


def shape_params(shape, device: str) -> tuple[int, wp.vec3, wp.vec3, float, int, object]:
    """(kind, a, b, r, mesh id, keep-alive) for a scene shape or a Domain (walls)."""
    zero = wp.vec3(0.0, 0.0, 0.0)
    if isinstance(shape, Domain):
        return KIND_WALLS, wp.vec3(*shape.min), wp.vec3(*shape.max), 0.0, 0, None
    if isinstance(shape, BoxShape):
        return KIND_BOX, wp.vec3(*shape.min), wp.vec3(*shape.max), 0.0, 0, None
    if isinstance(shape, SphereShape):
        return KIND_SPHERE, wp.vec3(*shape.center), zero, float(shape.radius), 0, None
    if isinstance(shape, MeshShape):
        wm = warp_mesh(load_shape_mesh(shape), device)
        return KIND_MESH, zero, zero, 0.0, wm.id, wm
    raise GeometryError(f"no signed distance for shape {type(shape).__name__}")


def signed_distance(shape, points: np.ndarray, device: str = "cpu") -> np.ndarray:
    """Signed distance (N,) float32 from ``points`` (N,3) to a shape (negative inside).

    ``shape`` is a BoxShape/SphereShape/MeshShape (or a Fluid* variant), or a
    Domain, whose "shape" is its walls: positive inside the domain.
    """
    init()
    pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros(0, dtype=np.float32)
    kind, a, b, r, mid, keep = shape_params(shape, device)
    p_wp = wp.array(pts, dtype=wp.vec3, device=device)
    out = wp.empty(len(pts), dtype=float, device=device)
    launch(_sdf_points, len(pts), [kind, a, b, r, wp.uint64(mid), p_wp, out], device, gather=True)
    del keep
    return out.numpy()


def _grid_min_into(out: wp.array, shape, origin, cell_size: float, dims, device: str) -> None:
    kind, a, b, r, mid, keep = shape_params(shape, device)
    nx, ny, nz = (int(d) for d in dims)
    inputs = [kind, a, b, r, wp.uint64(mid), wp.vec3(*map(float, origin)), float(cell_size), nx, ny, nz, out]
    launch(_sdf_grid_min, nx * ny * nz, inputs, device, gather=True)
    del keep


def _empty_grid(dims, device: str) -> wp.array:
    init()
    return wp.full(tuple(int(d) for d in dims), value=1.0e6, dtype=float, device=device)


def sdf_grid(shape, origin, cell_size: float, dims, device: str = "cpu") -> wp.array:
    """SDF sampled at cell centres origin + (i + 0.5) * cell_size, as wp.array3d(float)."""
    out = _empty_grid(dims, device)
    _grid_min_into(out, shape, origin, cell_size, dims, device)
    return out


def solid_shapes(scene: Scene) -> list:
    """The solids of a scene: its obstacles and, with walls, the Domain."""
    return list(scene.obstacles) + ([scene.domain] if scene.domain.walls else [])


def combined_solid_sdf(scene: Scene, origin, cell_size: float, dims, device: str = "cpu",
                       shapes: list | None = None) -> wp.array:
    """Solid level set on cell centres: min over obstacles and (with walls) the domain walls
    (or over ``shapes``, a subset of :func:`solid_shapes`).

    Without any solid every value is 1e6 (far outside any solid).
    """
    out = _empty_grid(dims, device)
    for s in solid_shapes(scene) if shapes is None else shapes:
        _grid_min_into(out, s, origin, cell_size, dims, device)
    return out


def combined_solid_distance(scene: Scene, points: np.ndarray, device: str = "cpu") -> np.ndarray:
    """Signed distance (N,) from points to the union of a scene's solids (1e6 when none)."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    d = np.full(len(pts), 1.0e6, dtype=np.float32)
    for s in solid_shapes(scene):
        d = np.minimum(d, signed_distance(s, pts, device))
    return d
