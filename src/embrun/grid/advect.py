"""Grid-to-particle transfer and particle advection in one pass (they share the grid
velocity at the particle): RK2 (midpoint) with CFL sub-steps,
plus the density correction's shift, then projection out of solids along the solid level
set gradient and into the domain.

This pass is bound by the latency of each particle's chain (stencil, loads, blends, the
midpoint, its stencil, ...), not by the number of instructions: the CPU overlaps little
of one particle with the next. What is written for it: the midpoint of the usual single
sub-step does not wait for the sub-step count, the blends are one subtraction and one
multiply-add each (:func:`embrun.grid.mac.trilinear`), the stencil corner is a truncation
(:func:`embrun.grid.mac.stencil_corner`), and the module contracts multiply-adds
(:data:`embrun.launch.flags.CONTRACT`). Without obstacles the push-out is skipped (every cell
is far from a solid there).

:func:`transfer_and_advect_particles` is the step: it takes the particles, the grid (its
velocities after the projection and after P2G, its solid level set), the density shift and
dt, and holds nothing."""

from __future__ import annotations

import warp as wp

from embrun.grid.mac import Grid, MACGrid, flat, sample_cell, sample_velocity
from embrun.grid.transfer import grid_to_particle
from embrun.launch import launch
from embrun.launch.flags import CONTRACT

wp.set_module_options({"cpu_compiler_flags": CONTRACT})

#: most sub-steps one particle takes in one step
MAX_SUBSTEPS = 16
#: largest particle displacement per advection sub-step, in cells (RK2 midpoint): at the
#: default CFL of 1.5 cells per step one RK2 step per time step, as mantaflow; sub-steps
#: only where the grid is faster than the fastest particle was (smaller sub-steps cost
#: advection time)
ADVECT_CELLS = 1.5


@wp.func
def push_out(p: wp.vec3, solid_phi: wp.array(dtype=float), g: Grid, margin: float) -> wp.vec3:
    """Move p along grad(solid phi) until solid phi >= margin (two Newton steps)."""
    q = p
    # far from solids (the nearest cell centre more than h + margin away; |grad phi| <= 1)
    # the trilinear samples are skipped
    c = wp.vec3i(
        wp.clamp(int(wp.floor((p[0] - g.origin[0]) / g.h)), 0, g.dims[0] - 1),
        wp.clamp(int(wp.floor((p[1] - g.origin[1]) / g.h)), 0, g.dims[1] - 1),
        wp.clamp(int(wp.floor((p[2] - g.origin[2]) / g.h)), 0, g.dims[2] - 1),
    )
    if solid_phi[flat(c, g.dims)] > g.h + margin:
        return q
    for _ in range(2):
        d = sample_cell(solid_phi, g, q)
        if d >= margin:
            break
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


@wp.func
def midpoint_step(u: wp.array(dtype=float), uv: wp.array(dtype=float), uw: wp.array(dtype=float), g: Grid,
                  p: wp.vec3, k1: wp.vec3, ds: float) -> wp.vec3:
    """One RK2 (midpoint) step of ds from p, k1 the grid velocity at p."""
    return p + ds * sample_velocity(u, uv, uw, g, p + 0.5 * ds * k1)


@wp.func
def in_domain(q: wp.vec3, margin: float, lo: wp.vec3, hi: wp.vec3):
    """q clamped into the domain, ``margin`` clear of its walls."""
    return wp.vec3(
        wp.clamp(q[0], lo[0] + margin, hi[0] - margin),
        wp.clamp(q[1], lo[1] + margin, hi[1] - margin),
        wp.clamp(q[2], lo[2] + margin, hi[2] - margin),
    )


@wp.kernel
def transfer_and_advect(
    start: int,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    c: wp.array(dtype=wp.mat33),
    u: wp.array(dtype=float),
    uv: wp.array(dtype=float),
    uw: wp.array(dtype=float),
    u0: wp.array(dtype=float),
    uv0: wp.array(dtype=float),
    uw0: wp.array(dtype=float),
    mode: int,
    flip_ratio: float,
    du: wp.array(dtype=float),
    dv: wp.array(dtype=float),
    dw: wp.array(dtype=float),
    max_shift: float,
    solids: int,
    solid_phi: wp.array(dtype=float),
    g: Grid,
    dt: float,
    cfl_cells: float,
    margin: float,
    lo: wp.vec3,
    hi: wp.vec3,
):
    """G2P, then RK2 through u, v, w (the first stage is G2P's grid velocity), plus the
    density correction's shift (du, dv, dw) sampled at the start (at most ``max_shift``
    metres; 0: none), then out of the solids (``solids`` 0: there are none, solid_phi is
    not read) and into the domain."""
    i = wp.tid() + start
    p = x[i]
    k1, shift = grid_to_particle(i, p, v, c, u, uv, uw, u0, uv0, uw0, du, dv, dw, g, mode, flip_ratio)
    if max_shift > 0.0:
        # the square root only where the shift is cut (see the sub-steps below)
        if wp.dot(shift, shift) > max_shift * max_shift:
            shift = shift * (max_shift / wp.length(shift))
    else:  # (du, dv, dw) hold no shift
        shift = wp.vec3(0.0)
    n = wp.clamp(int(wp.ceil(wp.length(k1) * dt / (cfl_cells * g.h))), 1, MAX_SUBSTEPS)
    if n == 1:
        # nearly every particle: the midpoint does not wait for n (a square root, two
        # divisions and a rounding), the branch is predicted (the same positions)
        p = midpoint_step(u, uv, uw, g, p, k1, dt)
    else:
        ds = dt / float(n)
        for s in range(n):
            if s > 0:
                k1 = sample_velocity(u, uv, uw, g, p)
            p = midpoint_step(u, uv, uw, g, p, k1, ds)
    p = p + shift
    if solids != 0:
        p = push_out(p, solid_phi, g, margin)
    x[i] = in_domain(p, margin, lo, hi)


def transfer_and_advect_particles(particles, grid: MACGrid, mode: int, flip_ratio: float, shift, max_shift: float,
                                  solids: bool, dt: float, margin: float, lo: wp.vec3, hi: wp.vec3,
                                  cfl_cells: float = ADVECT_CELLS) -> None:
    """G2P and advection of the first ``particles.n`` particles (x, v, c) through ``grid``
    (``vel`` now, ``vel_old`` after P2G; the PIC/FLIP blend of ``flip_ratio`` or APIC by
    ``mode``), plus the density shift (three face arrays, at most ``max_shift`` metres; 0:
    none), out of the solids of ``grid.solid_phi`` (``solids`` False: there are none) and
    into the box lo .. hi, ``margin`` clear of its walls, in RK2 sub-steps of at most
    ``cfl_cells`` cells."""
    p, g = particles, grid
    inputs = [p.x, p.v, p.c, *g.vel, *g.vel_old, mode, flip_ratio, *shift, max_shift, int(solids), g.solid_phi,
              g.info, float(dt), cfl_cells, margin, lo, hi]
    launch(transfer_and_advect, p.n, inputs, g.device, gather=True)
