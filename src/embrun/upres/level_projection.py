"""Per-particle projection of displaced particles onto their level of the other liquid.

The flow (:mod:`embrun.upres.flow`) solves phi_B(x + u(x)) = phi_A(x) on its grid, smoothed
over several cells: where B's liquid has features thinner than a few flow cells (sheets,
droplets, a front's tip) a particle of A carried by u lands off its level. This step moves
each particle near A's surface onto it, on SDFs ``refine`` times finer than the flow's grid:
a particle at depth z = phi_A(x) under A's surface is moved, by Newton steps along the
gradient of phi_B (the normal of B's surface), towards the point y where phi_B(y) = z,

    c <- c - w (phi_B(x + u + c) - z) grad phi_B / max(|grad phi_B|^2, 1/4),

the correction c capped at ``reach`` flow cells (where |grad phi_B| is small, at B's medial
axis, the step is bounded) and weighted by w = max(0, 1 - |z| / (band LR spacings)), so deep
particles keep the flow's displacement. After each step the correction is blended, by
``blend``, with its mean over the particle's neighbours in A (within ``radius`` particle
spacings, the particle included), which keeps neighbouring displacements alike. Gather
kernels over the particles sorted by cell: the result does not depend on the threads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.neighbors import CellGrid, GridInfo, cell_coord, support_row_range
from embrun.upres.checks import check_integer, check_number
from embrun.upres.grid import CellGrid3, central_gradient, trilinear

#: |grad phi|^2 below which a Newton step is bounded (phi a distance: |grad phi| is 1 elsewhere)
MIN_GRADIENT2 = 0.25


@dataclass
class ProjectionParams:
    """The projection of displaced particles onto their level (module notes)."""

    #: Newton steps (0: the flow's displacement as it is)
    steps: int = 3
    #: the projection's SDFs have this many times the flow grid's cells along each side
    refine: int = 2
    #: particles deeper than this under A's surface (in A's particle spacings) are not moved
    band: float = 3.0
    #: the largest correction, in flow cells
    reach: float = 1.0
    #: weight of the neighbours' mean correction after each step (0: none, 1: only it)
    blend: float = 0.5
    #: the neighbourhood of a particle, in A's particle spacings
    radius: float = 1.5

    def check(self) -> None:
        check_integer("steps", self.steps, 0, 100)
        check_integer("refine", self.refine, 1, 8)
        for name in ("band", "reach", "radius"):
            check_number(name, getattr(self, name), 0, strict=True)
        check_number("blend", self.blend, 0, 1)

    def sdf_reach(self, spacing: float, flow_h: float, h: float) -> float:
        """How far (in cells of size h) the projection reads the SDFs: the band plus the
        largest correction, and two cells for the gradient's stencil."""
        return math.ceil((self.band * spacing + self.reach * flow_h) / h) + 2.0


@wp.kernel
def _level_step(start: int, pos: wp.array(dtype=wp.vec3), disp: wp.array(dtype=wp.vec3),
                corr: wp.array(dtype=wp.vec3), depth: wp.array(dtype=float), weight: wp.array(dtype=float),
                phi_b: wp.array(dtype=float), dims: wp.vec3i, origin: wp.vec3, inv_h: float, cap: float,
                out: wp.array(dtype=wp.vec3)):
    # one Newton step of phi_B(x + u + c) = phi_A(x) along grad phi_B (module notes)
    i = wp.tid() + start
    c = corr[i]
    q = (pos[i] + disp[i] + c - origin) * inv_h - wp.vec3(0.5)
    g = central_gradient(phi_b, dims, q) * inv_h
    r = trilinear(phi_b, dims, q, wp.float32(0.0)) - depth[i]
    c = c - (weight[i] * r / wp.max(wp.dot(g, g), MIN_GRADIENT2)) * g
    n = wp.length(c)
    if n > cap:
        c = c * (cap / n)
    out[i] = c


@wp.kernel
def _neighbour_blend(start: int, cells: GridInfo, pos: wp.array(dtype=wp.vec3), corr: wp.array(dtype=wp.vec3),
                     radius: float, blend: float, out: wp.array(dtype=wp.vec3)):
    # the correction blended with its mean over the neighbours within radius (itself included)
    i = wp.tid() + start
    x = pos[i]
    c = cell_coord(x, cells)
    r2 = radius * radius
    s = wp.vec3(0.0)
    n = wp.int32(0)
    for row in range(9):
        slots = support_row_range(x, c, row, cells, radius)
        k = slots[0]
        while k < slots[1]:
            d = pos[k] - x
            if wp.dot(d, d) < r2:
                s += corr[k]
                n += 1
            k += 1
    out[i] = (1.0 - blend) * corr[i] + blend * s / float(wp.max(n, 1))


def project_levels(position: np.ndarray, displacement: np.ndarray, depth: np.ndarray, phi_b: np.ndarray,
                   grid: CellGrid3, spacing: float, flow_h: float, params: ProjectionParams,
                   device: str = "cpu") -> np.ndarray:
    """The displacement (N, 3) of the particles at ``position`` (A's, particle spacing
    ``spacing``) after the projection of the module notes: ``depth`` is phi_A at the particles
    (N,), ``phi_b`` B's SDF (m) on ``grid``, ``flow_h`` the flow grid's cell (m); float32."""
    n = len(position)
    d = np.ascontiguousarray(displacement, dtype=np.float32).reshape(-1, 3)
    if params.steps == 0 or n == 0:
        return d
    x = np.ascontiguousarray(position, dtype=np.float32).reshape(-1, 3)
    radius = params.radius * spacing
    cells = CellGrid(x.min(0) - radius, x.max(0) + radius, radius, n, device)
    src = wp.array(x, dtype=wp.vec3, device=device)
    cells.build(src, n)
    order = cells.order.numpy()[:n]
    weight = np.clip(1.0 - np.abs(depth.astype(np.float64)) / (params.band * spacing), 0.0, 1.0)
    pos = wp.array(x[order], dtype=wp.vec3, device=device)
    disp = wp.array(d[order], dtype=wp.vec3, device=device)
    z = wp.array(np.ascontiguousarray(depth[order], dtype=np.float32), dtype=float, device=device)
    w = wp.array(weight[order].astype(np.float32), dtype=float, device=device)
    phi = wp.array(np.ascontiguousarray(phi_b, dtype=np.float32).ravel(), dtype=float, device=device)
    corr, tmp = wp.zeros(n, dtype=wp.vec3, device=device), wp.empty(n, dtype=wp.vec3, device=device)
    step_inputs = [pos, disp, None, z, w, phi, wp.vec3i(*grid.dims), wp.vec3(*grid.origin), 1.0 / grid.h,
                   float(params.reach * flow_h), None]
    for _ in range(params.steps):
        step_inputs[2], step_inputs[-1] = corr, tmp
        launch(_level_step, n, step_inputs, device, gather=True)
        corr, tmp = tmp, corr
        if params.blend > 0:
            launch(_neighbour_blend, n, [cells.info, pos, corr, float(radius), float(params.blend), tmp], device,
                   gather=True)
            corr, tmp = tmp, corr
    out = np.empty_like(d)
    out[order] = d[order] + corr.numpy()
    return out
