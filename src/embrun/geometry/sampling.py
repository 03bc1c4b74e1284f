"""Particle sampling of shape volumes (fluid) and surfaces (boundary particles).

``spacing`` is the particle diameter 2r. Volumes are filled with a cubic lattice
(one particle per spacing^3); surfaces get a single layer of points about
``spacing`` apart with no hole wider than ``spacing`` (Akinci et al. 2012
boundary particles: fluid must never leak through).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import warp as wp

from embrun.backend import init
from embrun.errors import GeometryError
from embrun.geometry.mesh import TriangleMesh, load_shape_mesh
from embrun.geometry.sdf import signed_distance
from embrun.geometry.shapes import BoxShape, Domain, MeshShape, SphereShape

if TYPE_CHECKING:
    from embrun.scene import Scene

_TOL = 1e-4  # relative tolerance (fraction of spacing) for "on the boundary" tests


def _check_spacing(spacing: float) -> float:
    spacing = float(spacing)
    if not spacing > 0:
        raise GeometryError(f"sampling spacing must be positive, got {spacing}")
    return spacing


def shape_bounds(shape) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (lo, hi) of a box, sphere, mesh shape or Domain."""
    if isinstance(shape, MeshShape):
        return load_shape_mesh(shape).bounds()
    if isinstance(shape, Domain):
        return np.asarray(shape.min, dtype=np.float64), np.asarray(shape.max, dtype=np.float64)
    lo, hi = shape.bounds()
    return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)


def lattice(lo, hi, spacing: float) -> np.ndarray:
    """Cubic lattice lo + spacing/2 + k*spacing, round((hi-lo)/spacing) points per axis."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    n = np.maximum(np.round((hi - lo) / spacing).astype(np.int64), 1)
    axes = [lo[a] + spacing * (0.5 + np.arange(n[a])) for a in range(3)]
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([x.reshape(-1) for x in g], axis=1)


def sample_volume(shape, spacing: float, jitter: float = 0.0, seed: int = 0) -> np.ndarray:
    """Lattice points (N,3) float32 inside a shape, one per spacing^3.

    Boxes get exactly the lattice filling the box. Spheres and meshes get the
    lattice covering their bounds (ceil(extent/spacing) points per axis,
    centred on the bounds; the box lattice for box-like meshes) whose points
    have negative signed distance. ``jitter`` moves each
    point by up to ``jitter * spacing / 2`` per axis (seeded, deterministic).
    """
    spacing = _check_spacing(spacing)
    if isinstance(shape, BoxShape):
        pts = lattice(shape.min, shape.max, spacing)
    else:
        lo, hi = shape_bounds(shape)
        n = np.maximum(np.ceil((hi - lo) / spacing - _TOL), 1)
        c = 0.5 * (lo + hi)
        pts = lattice(c - 0.5 * n * spacing, c + 0.5 * n * spacing, spacing)
        pts = pts[signed_distance(shape, pts) < 0.0]
    if jitter > 0 and len(pts):
        rng = np.random.default_rng(seed)
        pts = pts + rng.uniform(-0.5, 0.5, pts.shape) * (jitter * spacing)
        if isinstance(shape, BoxShape):
            pts = np.clip(pts, shape.min, shape.max)
    return np.ascontiguousarray(pts, dtype=np.float32)


# --------------------------------------------------------------------------- surfaces


def _box_surface(lo, hi, spacing: float) -> np.ndarray:
    """Regular grid on the six faces (edges and corners once), neighbours <= spacing apart."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    n = np.maximum(np.ceil((hi - lo) / spacing - _TOL).astype(np.int64), 1)
    coords = [lo[a] + (hi[a] - lo[a]) * np.arange(n[a] + 1) / n[a] for a in range(3)]
    inner = [c[1:-1] for c in coords]
    parts = []
    # faces normal to x take every (y, z); faces normal to y skip x ends; faces normal to z skip both
    for axis, (u, v) in ((0, (coords[1], coords[2])), (1, (inner[0], coords[2])), (2, (inner[0], inner[1]))):
        uu, vv = np.meshgrid(u, v, indexing="ij")
        uu, vv = uu.reshape(-1), vv.reshape(-1)
        others = [a for a in range(3) if a != axis]
        for w in (coords[axis][0], coords[axis][-1]):
            p = np.empty((len(uu), 3))
            p[:, axis], p[:, others[0]], p[:, others[1]] = w, uu, vv
            parts.append(p)
    return np.concatenate(parts)


def _sphere_surface(center, radius: float, spacing: float) -> np.ndarray:
    """Fibonacci spiral lattice with hexagonal density: area per point = (sqrt 3 / 2) spacing^2."""
    n = max(4, int(math.ceil(4.0 * math.pi * radius**2 / (0.5 * math.sqrt(3.0) * spacing**2))))
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.asarray(center) + radius * np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def _dense_mesh_points(mesh: TriangleMesh, step: float) -> np.ndarray:
    """Vertices, then edge points, then a barycentric grid inside each triangle, about ``step`` apart."""
    tri = mesh.triangles()
    edge_len = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)
    n_tri = np.maximum(np.ceil(edge_len.max(axis=1) / step).astype(np.int64), 1)
    parts = [mesh.vertices[np.unique(mesh.faces)]]
    # unique undirected edges, each subdivided
    f = mesh.faces.astype(np.int64)
    edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    a, b = mesh.vertices[edges[:, 0]], mesh.vertices[edges[:, 1]]
    n_e = np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(np.int64)
    for m in np.unique(n_e[n_e > 1]):
        sel = n_e == m
        t = (np.arange(1, m) / m)[None, :, None]
        parts.append((a[sel, None] + t * (b[sel, None] - a[sel, None])).reshape(-1, 3))
    # interior barycentric grid, grouped by subdivision count
    for m in np.unique(n_tri[n_tri > 2]):
        i, j = np.meshgrid(np.arange(1, m), np.arange(1, m), indexing="ij")
        keep = i + j < m
        bu, bv = (i[keep] / m)[None, :, None], (j[keep] / m)[None, :, None]
        t = tri[n_tri == m]
        parts.append((t[:, None, 0] + bu * (t[:, None, 1] - t[:, None, 0]) + bv * (t[:, None, 2] - t[:, None, 0]))
                     .reshape(-1, 3))  # fmt: skip
    return np.concatenate(parts)


@wp.func
def _far_from_kept(
    i: int,
    points: wp.array(dtype=wp.vec3),
    cell_of: wp.array(dtype=int),
    cell_start: wp.array(dtype=int),
    by_cell: wp.array(dtype=int),
    neighbours: wp.array2d(dtype=int),
    r2: float,
    kept: wp.array(dtype=int),
) -> int:
    p = points[i]
    c = cell_of[i]
    for n in range(27):
        nc = neighbours[c, n]
        if nc >= 0:
            for s in range(cell_start[nc], cell_start[nc + 1]):
                q = by_cell[s]
                if kept[q] == 1 and wp.length_sq(points[q] - p) < r2:
                    return 0
    return 1


@wp.kernel
def _poisson_thin_serial(
    points: wp.array(dtype=wp.vec3),
    cell_of: wp.array(dtype=int),
    cell_start: wp.array(dtype=int),
    by_cell: wp.array(dtype=int),
    neighbours: wp.array2d(dtype=int),
    r2: float,
    kept: wp.array(dtype=int),
):
    """Greedy Poisson-disk thinning, one thread in input order (inherently sequential)."""
    for i in range(points.shape[0]):
        kept[i] = _far_from_kept(i, points, cell_of, cell_start, by_cell, neighbours, r2, kept)


def poisson_thin(points: np.ndarray, radius: float) -> np.ndarray:
    """Greedy Poisson-disk thinning in input order: keep a point when no kept one is within ``radius``.

    Every input point ends up within ``radius`` of a kept point, and kept points
    are at least ``radius`` apart. Runs as one sequential Warp thread on the CPU.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return pts
    init()
    cells = np.floor((pts - pts.min(axis=0)) / radius).astype(np.int64) + 1  # >= 1: room for -1 neighbours
    dims = cells.max(axis=0) + 2
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    uniq, cell_of = np.unique(keys, return_inverse=True)
    cell_of = cell_of.reshape(-1)
    by_cell = np.argsort(cell_of, kind="stable")
    cell_start = np.searchsorted(cell_of[by_cell], np.arange(len(uniq) + 1))
    off = np.array([(i * dims[1] + j) * dims[2] + k for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])
    nkeys = uniq[:, None] + off[None, :]
    pos = np.minimum(np.searchsorted(uniq, nkeys), len(uniq) - 1)
    neighbours = np.where(uniq[pos] == nkeys, pos, -1)
    kept = wp.zeros(len(pts), dtype=int, device="cpu")
    wp.launch(
        _poisson_thin_serial,
        dim=1,
        inputs=[
            wp.array(pts.astype(np.float32), dtype=wp.vec3, device="cpu"),
            wp.array(cell_of.astype(np.int32), dtype=int, device="cpu"),
            wp.array(cell_start.astype(np.int32), dtype=int, device="cpu"),
            wp.array(by_cell.astype(np.int32), dtype=int, device="cpu"),
            wp.array(neighbours.astype(np.int32), dtype=int, device="cpu"),
            float(radius * radius),
            kept,
        ],
        device="cpu",
    )
    return pts[kept.numpy().astype(bool)]


def _mesh_surface(mesh: TriangleMesh, spacing: float) -> np.ndarray:
    # dense points spacing/4 apart, thinned at 0.75 spacing: kept points are >= 0.75 spacing
    # apart and every surface point is within ~0.75 + 0.15 spacing of one
    return poisson_thin(_dense_mesh_points(mesh, 0.25 * spacing), 0.75 * spacing)


def sample_surface(shape, spacing: float) -> np.ndarray:
    """Points (N,3) float32 on a shape's surface, neighbours about ``spacing`` apart."""
    spacing = _check_spacing(spacing)
    if isinstance(shape, Domain):
        pts = _box_surface(shape.min, shape.max, spacing)
    elif isinstance(shape, BoxShape):
        pts = _box_surface(shape.min, shape.max, spacing)
    elif isinstance(shape, SphereShape):
        pts = _sphere_surface(shape.center, shape.radius, spacing)
    elif isinstance(shape, MeshShape):
        pts = _mesh_surface(load_shape_mesh(shape), spacing)
    elif isinstance(shape, TriangleMesh):
        pts = _mesh_surface(shape, spacing)
    else:
        raise GeometryError(f"cannot sample the surface of {type(shape).__name__}")
    return np.ascontiguousarray(pts, dtype=np.float32)


def sample_domain_walls(domain: Domain, spacing: float, layers: int = 1) -> np.ndarray:
    """Points on the six faces of the domain box; extra ``layers`` go outwards, spacing apart."""
    spacing = _check_spacing(spacing)
    lo, hi = np.asarray(domain.min, dtype=np.float64), np.asarray(domain.max, dtype=np.float64)
    parts = [_box_surface(lo - k * spacing, hi + k * spacing, spacing) for k in range(max(1, int(layers)))]
    return np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)


def sample_obstacles(scene: Scene, spacing: float) -> np.ndarray:
    """Boundary points of all obstacles plus the domain walls (when ``scene.domain.walls``).

    Obstacle points outside the walled domain or buried deeper than spacing/2
    inside another obstacle are dropped (they can never touch fluid).
    """
    spacing = _check_spacing(spacing)
    parts = []
    for k, obs in enumerate(scene.obstacles):
        pts = sample_surface(obs, spacing)
        if scene.domain.walls:
            pts = pts[signed_distance(scene.domain, pts) > -_TOL * spacing]
        for j, other in enumerate(scene.obstacles):
            if j != k and len(pts):
                pts = pts[signed_distance(other, pts) > -0.5 * spacing]
        parts.append(pts)
    if scene.domain.walls:
        parts.append(sample_domain_walls(scene.domain, spacing))
    if not parts:
        return np.zeros((0, 3), dtype=np.float32)
    return np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)


def sample_fluids(scene: Scene, spacing: float, jitter: float = 0.0, seed: int = 0):
    """Fluid particles (positions (N,3) float32, velocities (N,3) float32) of all scene fluids.

    Points outside the domain, inside an obstacle or closer than spacing/2 to one
    (or to a wall) are removed, and where fluid volumes overlap the later one
    keeps only points at least spacing/2 outside the earlier ones.
    """
    spacing = _check_spacing(spacing)
    margin = 0.5 * spacing * (1.0 - _TOL)
    pos_parts, vel_parts = [], []
    for k, fluid in enumerate(scene.fluids):
        pts = sample_volume(fluid, spacing, jitter=jitter, seed=seed + k)
        d_dom = signed_distance(scene.domain, pts)
        pts = pts[d_dom >= (margin if scene.domain.walls else 0.0)]
        for obs in scene.obstacles:
            if len(pts):
                pts = pts[signed_distance(obs, pts) >= margin]
        for earlier in scene.fluids[:k]:
            if len(pts):
                pts = pts[signed_distance(earlier, pts) >= margin]
        pos_parts.append(pts)
        vel_parts.append(np.broadcast_to(np.asarray(fluid.velocity, dtype=np.float32), pts.shape))
    pos = np.ascontiguousarray(np.concatenate(pos_parts), dtype=np.float32)
    vel = np.ascontiguousarray(np.concatenate(vel_parts), dtype=np.float32)
    return pos, vel


# --------------------------------------------------------------------------- solid shells


def _axis_coords(lo: float, hi: float, spacing: float, layers: int) -> tuple[np.ndarray, np.ndarray, float]:
    """1D lattice filling [lo, hi] (step h ~ spacing, fitted to the length) continued by
    ``layers`` points beyond each end; returns (coords, outside flags, h)."""
    n = max(1, int(round((hi - lo) / spacing)))
    h = (hi - lo) / n
    inside = lo + h * (0.5 + np.arange(n))
    below = lo - h * (0.5 + np.arange(layers))[::-1]
    above = hi + h * (0.5 + np.arange(layers))
    coords = np.concatenate([below, inside, above])
    outside = np.concatenate([np.ones(layers, bool), np.zeros(n, bool), np.ones(layers, bool)])
    return coords, outside, h


def sample_wall_shell(domain: Domain, spacing: float, thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """Boundary particles of the domain walls: the lattice that fills the domain, continued
    outside it for ``thickness`` (faces, edges and corners), so a fluid particle at a wall
    sees the same neighbourhood as in the bulk. Returns (points (N,3) float32, volumes (N,))."""
    spacing = _check_spacing(spacing)
    layers = max(1, int(math.ceil(thickness / spacing - 0.5 + _TOL)))
    axes = [_axis_coords(domain.min[a], domain.max[a], spacing, layers) for a in range(3)]
    coords = [c for c, _, _ in axes]
    out = [o for _, o, _ in axes]
    # three disjoint slabs (outside in x; inside x, outside y; inside x and y, outside z),
    # so no full lattice of the domain is ever built
    slabs = [(coords[0][out[0]], coords[1], coords[2]),
             (coords[0][~out[0]], coords[1][out[1]], coords[2]),
             (coords[0][~out[0]], coords[1][~out[1]], coords[2][out[2]])]
    parts = []
    for cx, cy, cz in slabs:
        g = np.meshgrid(cx, cy, cz, indexing="ij")
        parts.append(np.stack([x.reshape(-1) for x in g], axis=1).astype(np.float32))
    pts = np.concatenate(parts)
    volume = float(np.prod([h for _, _, h in axes]))
    return np.ascontiguousarray(pts), np.full(len(pts), volume)


def sample_obstacle_shell(shape, spacing: float, thickness: float, origin) -> np.ndarray:
    """Boundary particles of an obstacle: the points of the lattice ``origin + spacing (k + 1/2)``
    inside the solid no deeper than ``thickness`` (one spacing^3 of volume each)."""
    spacing = _check_spacing(spacing)
    lo, hi = shape_bounds(shape)
    origin = np.asarray(origin, dtype=np.float64)
    k0 = np.floor((lo - origin) / spacing - 0.5) - 1
    k1 = np.ceil((hi - origin) / spacing - 0.5) + 1
    axes = [origin[a] + spacing * (0.5 + np.arange(k0[a], k1[a] + 1)) for a in range(3)]
    g = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([x.reshape(-1) for x in g], axis=1)
    d = signed_distance(shape, pts)
    return np.ascontiguousarray(pts[(d < 0.0) & (d >= -thickness)], dtype=np.float32)


def sample_solid_shells(scene: Scene, spacing: float, thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """Boundary particles of the walls (if any) and every obstacle, each a solid shell
    ``thickness`` deep; obstacle points beyond the walls or inside an earlier obstacle are
    dropped so no region is counted twice. Returns (points float32, volumes)."""
    spacing = _check_spacing(spacing)
    pts_parts, vol_parts = [], []
    if scene.domain.walls:
        p, v = sample_wall_shell(scene.domain, spacing, thickness)
        pts_parts.append(p)
        vol_parts.append(v)
    for k, obs in enumerate(scene.obstacles):
        p = sample_obstacle_shell(obs, spacing, thickness, scene.domain.min)
        if scene.domain.walls and len(p):
            p = p[signed_distance(scene.domain, p) > 0.0]
        for earlier in scene.obstacles[:k]:
            if len(p):
                p = p[signed_distance(earlier, p) >= 0.0]
        pts_parts.append(p)
        vol_parts.append(np.full(len(p), spacing**3))
    if not pts_parts:
        return np.zeros((0, 3), dtype=np.float32), np.zeros(0)
    return (np.ascontiguousarray(np.concatenate(pts_parts), dtype=np.float32),
            np.concatenate(vol_parts))
