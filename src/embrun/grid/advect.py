"""Particle advection through the grid velocity: RK2 (midpoint) with CFL sub-steps,
then projection out of solids along the solid level set gradient and into the domain."""

from __future__ import annotations

import warp as wp

from embrun.grid.mac import Grid, sample_cell, sample_velocity

#: most sub-steps one particle takes in one step
MAX_SUBSTEPS = 16


@wp.func
def push_out(p: wp.vec3, solid_phi: wp.array(dtype=float), g: Grid, margin: float) -> wp.vec3:
    """Move p along grad(solid phi) until solid phi >= margin (two Newton steps)."""
    q = p
    for _ in range(2):
        d = sample_cell(solid_phi, g, q)
        if d < margin:
            e = 0.25 * g.h
            ex = wp.vec3(e, 0.0, 0.0)
            ey = wp.vec3(0.0, e, 0.0)
            ez = wp.vec3(0.0, 0.0, e)
            grad = wp.vec3(
                sample_cell(solid_phi, g, q + ex) - sample_cell(solid_phi, g, q - ex),
                sample_cell(solid_phi, g, q + ey) - sample_cell(solid_phi, g, q - ey),
                sample_cell(solid_phi, g, q + ez) - sample_cell(solid_phi, g, q - ez),
            )
            n = wp.length(grad)
            if n > 0.0:
                q = q + (margin - d) * grad / n
    return q


@wp.kernel
def advect(
    start: int,
    x: wp.array(dtype=wp.vec3),
    u: wp.array(dtype=float),
    v: wp.array(dtype=float),
    w: wp.array(dtype=float),
    solid_phi: wp.array(dtype=float),
    g: Grid,
    dt: float,
    cfl_cells: float,
    margin: float,
    lo: wp.vec3,
    hi: wp.vec3,
):
    i = wp.tid() + start
    p = x[i]
    speed = wp.length(sample_velocity(u, v, w, g, p))
    n = wp.clamp(int(wp.ceil(speed * dt / (cfl_cells * g.h))), 1, MAX_SUBSTEPS)
    ds = dt / float(n)
    for _ in range(n):
        k1 = sample_velocity(u, v, w, g, p)
        k2 = sample_velocity(u, v, w, g, p + 0.5 * ds * k1)
        p = p + ds * k2
    p = push_out(p, solid_phi, g, margin)
    x[i] = wp.vec3(
        wp.clamp(p[0], lo[0] + margin, hi[0] - margin),
        wp.clamp(p[1], lo[1] + margin, hi[1] - margin),
        wp.clamp(p[2], lo[2] + margin, hi[2] - margin),
    )
