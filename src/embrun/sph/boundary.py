"""Akinci et al. 2012 boundary particles: static samples of walls and obstacles.

Each boundary particle b carries the rest-density-weighted volume
``psi_b = rho0 / sum_k W_bk`` (sum over boundary neighbours, itself included),
which acts as its mass in the fluid's density sum and pressure force. Boundary
particles never move; their contributions to a fluid particle i that stay the
same during a step are gathered once per step by :func:`boundary_sums`:

- density:  rho_i += sum_b psi_b W_ib
- gradient: gb_i   = sum_b psi_b grad W_ib  (for the pressure force -p_i/rho_i^2 gb_i,
  i.e. the boundary pressure mirrored from the fluid particle, and for DFSPH's
  alpha factor and source terms, Bender & Koschier 2017)
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.backend import launch_gather
from embrun.neighbors import CellGrid, GridInfo, cell_coord, cell_index, cell_inside
from embrun.sph.kernels import kernel_grad, kernel_w, w_numpy


@wp.kernel
def _boundary_volume(
    start: int,
    xb: wp.array(dtype=wp.vec3),
    grid: GridInfo,
    H: float,
    kind: int,
    rho0: float,
    psi: wp.array(dtype=float),
):
    # Akinci 2012, Eq. 4-5: psi_b = rho0 / sum_k W_bk
    i = wp.tid() + start
    xi = xb[i]
    c = cell_coord(xi, grid)
    s = wp.float32(0.0)
    for dz in range(-1, 2):
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                cc = c + wp.vec3i(dx, dy, dz)
                if cell_inside(cc, grid):
                    ci = cell_index(cc, grid)
                    for k in range(grid.cell_start[ci], grid.cell_end[ci]):
                        s += kernel_w(wp.length(xi - xb[k]), H, kind)
    psi[i] = rho0 / s


@wp.kernel
def _boundary_sums(
    start: int,
    x: wp.array(dtype=wp.vec3),
    grid: GridInfo,
    xb: wp.array(dtype=wp.vec3),
    psi: wp.array(dtype=float),
    H: float,
    kind: int,
    rho: wp.array(dtype=float),
    gb: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
):
    i = wp.tid() + start
    xi = x[i]
    c = cell_coord(xi, grid)
    d = wp.float32(0.0)
    g = wp.vec3(0.0)
    nb = wp.int32(0)
    H2 = H * H
    for dz in range(-1, 2):
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                cc = c + wp.vec3i(dx, dy, dz)
                if cell_inside(cc, grid):
                    ci = cell_index(cc, grid)
                    for k in range(grid.cell_start[ci], grid.cell_end[ci]):
                        xik = xi - xb[k]
                        if wp.dot(xik, xik) < H2:
                            d += psi[k] * kernel_w(wp.length(xik), H, kind)
                            g += psi[k] * kernel_grad(xik, H, kind)
                            nb += 1
    rho[i] = rho[i] + d
    gb[i] = g
    count[i] = count[i] + nb


def _flat_wall_density(offset: float, spacing: float, H: float, kernel: str, mass: float, rho0: float):
    """Density of the first fluid layer (spacing/2 above a flat wall) with one Akinci layer
    ``offset`` below the wall."""
    m = int(np.ceil(H / spacing)) + 1
    k = np.arange(-m, m + 1) * spacing
    fx, fy, fz = np.meshgrid(k, k, np.arange(0, m + 1) * spacing, indexing="ij")
    fluid = mass * w_numpy(np.sqrt(fx**2 + fy**2 + fz**2), H, kernel).sum()
    px, py = np.meshgrid(k, k, indexing="ij")
    psi = rho0 / w_numpy(np.sqrt(px**2 + py**2), H, kernel).sum()
    bx, by = np.meshgrid(k + 0.5 * spacing, k + 0.5 * spacing, indexing="ij")
    dz = 0.5 * spacing + offset
    return fluid + psi * w_numpy(np.sqrt(bx**2 + by**2 + dz**2), H, kernel).sum()


def wall_offset(spacing: float, H: float, kernel: str, particle_mass: float, rho0: float) -> float:
    """How far to push the boundary layer into the solid so that fluid sampled spacing/2
    from a flat wall is at rest density.

    One Akinci layer on the wall surface over-counts the density of fluid half a
    spacing away by about half the rest density (the fluid would start with a
    pressure blast and settle with a gap). Moving the layer outwards by this offset
    (bisection on the flat-wall density) keeps Akinci's full repulsion and makes the
    sampled state a rest state.
    """
    lo, hi = 0.0, H
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if _flat_wall_density(mid, spacing, H, kernel, particle_mass, rho0) > rho0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def boundary_points(scene, spacing: float, offset: float) -> np.ndarray:
    """Boundary samples: obstacle surfaces moved ``offset`` inwards along their normals, and
    (with walls) the faces of the domain grown by ``offset`` (so its edges stay covered)."""
    from embrun.geometry.sampling import sample_domain_walls, sample_obstacles
    from embrun.geometry.sdf import signed_distance

    parts = []
    if scene.obstacles:
        obstacles = sample_obstacles(scene.model_copy(update={"domain": scene.domain.model_copy(
            update={"walls": False})}), spacing)
        if scene.domain.walls and len(obstacles):
            obstacles = obstacles[signed_distance(scene.domain, obstacles) > -0.5 * spacing]
        parts.append(offset_into_solids(scene, obstacles, offset, spacing))
    if scene.domain.walls:
        lo = np.asarray(scene.domain.min) - offset
        hi = np.asarray(scene.domain.max) + offset
        grown = scene.domain.model_copy(update={"min": tuple(lo), "max": tuple(hi)})
        parts.append(sample_domain_walls(grown, spacing))
    if not parts:
        return np.zeros((0, 3), dtype=np.float32)
    return np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)


def offset_into_solids(scene, points: np.ndarray, offset: float, spacing: float) -> np.ndarray:
    """Move points ``offset`` along the inward normal of the scene's solids (SDF gradient)."""
    from embrun.geometry.sdf import combined_solid_distance

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0 or offset <= 0:
        return pts.astype(np.float32)
    h = 0.1 * spacing
    grad = np.zeros_like(pts)
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        grad[:, a] = combined_solid_distance(scene, pts + e) - combined_solid_distance(scene, pts - e)
    norm = np.linalg.norm(grad, axis=1, keepdims=True)
    normal = np.where(norm > 0, grad / np.maximum(norm, 1e-30), 0.0)
    return (pts - offset * normal).astype(np.float32)


class Boundary:
    """Boundary particles sorted in their own cell grid, with their psi values."""

    def __init__(
        self,
        points: np.ndarray,
        lo,
        hi,
        H: float,
        kind: int,
        rest_density: float,
        device: str,
    ) -> None:
        pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        self.n = len(pts)
        self.H = float(H)
        self.kind = int(kind)
        self.device = device
        self.grid = CellGrid(lo, hi, H, max(1, self.n), device)
        self.x = wp.array(pts if self.n else np.zeros((1, 3), np.float32), dtype=wp.vec3, device=device)
        self.psi = wp.zeros(max(1, self.n), dtype=float, device=device)
        if self.n:
            self.grid.build(self.x, self.n)
            self.grid.reorder(self.x)
            launch_gather(
                _boundary_volume,
                self.n,
                [self.x, self.grid.info, self.H, self.kind, float(rest_density), self.psi],
                device,
            )

    def add_sums(self, x: wp.array, n: int, rho: wp.array, gb: wp.array, count: wp.array) -> None:
        """rho_i += sum_b psi_b W_ib, gb_i = sum_b psi_b grad W_ib, count_i += #boundary neighbours."""
        if self.n == 0:
            gb.zero_()
            return
        launch_gather(
            _boundary_sums,
            n,
            [x, self.grid.info, self.x, self.psi, self.H, self.kind, rho, gb, count],
            self.device,
        )
