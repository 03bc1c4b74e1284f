"""Particle <-> grid velocity transfers on the MAC grid.

P2G is a gather: each face sums the trilinear weights w = prod(1 - |x_p - x_f| / h)
of the particles in the 2 x 3 x 3 cells around it (CellGrid ranges), so no atomics:
    u_f = sum_p w (v_p,a + c_p,a . (x_f - x_p)) / sum_p w
with the APIC affine rows c_p,a (Jiang et al. 2015; zero for PIC/FLIP).

G2P: PIC v = u(x); FLIP v += u(x) - u_old(x); the blend mixes them with the FLIP
ratio; APIC v = u(x) and c_a = sum_f u_f grad w_f(x).
"""

from __future__ import annotations

import warp as wp

from embrun.grid.mac import Grid, face_dims, face_position, sample_face, sample_face_gradient, sample_velocity, unflat
from embrun.neighbors import GridInfo, cell_index

MODE_BLEND = 0
MODE_APIC = 1


@wp.kernel
def p2g(
    start: int,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    c: wp.array(dtype=wp.mat33),
    cells: GridInfo,
    g: Grid,
    axis: int,
    apic: int,
    u: wp.array(dtype=float),
    valid: wp.array(dtype=wp.int32),
):
    t = wp.tid() + start
    f = unflat(t, face_dims(g, axis))
    xf = face_position(g, axis, f)
    lo = wp.vec3i(0)
    hi = wp.vec3i(0)
    for d in range(3):
        lo[d] = wp.max(f[d] - 1, 0)
        top = f[d] + 1
        if d == axis:
            top = f[d]
        hi[d] = wp.min(top, g.dims[d] - 1)
    inv_h = 1.0 / g.h
    wsum = wp.float32(0.0)
    s = wp.float32(0.0)
    for ck in range(lo[2], hi[2] + 1):
        for cj in range(lo[1], hi[1] + 1):
            for ci in range(lo[0], hi[0] + 1):
                cell = cell_index(wp.vec3i(ci, cj, ck), cells)
                for q in range(cells.cell_start[cell], cells.cell_end[cell]):
                    r = xf - x[q]
                    w = (
                        wp.max(1.0 - wp.abs(r[0]) * inv_h, 0.0)
                        * wp.max(1.0 - wp.abs(r[1]) * inv_h, 0.0)
                        * wp.max(1.0 - wp.abs(r[2]) * inv_h, 0.0)
                    )
                    if w > 0.0:
                        val = v[q][axis]
                        if apic != 0:
                            val += wp.dot(wp.vec3(c[q][axis, 0], c[q][axis, 1], c[q][axis, 2]), r)
                        wsum += w
                        s += w * val
    if wsum > 0.0:
        u[t] = s / wsum
        valid[t] = 1
    else:
        u[t] = 0.0
        valid[t] = 0


@wp.func
def affine_from_grid(
    u: wp.array(dtype=float), v: wp.array(dtype=float), w: wp.array(dtype=float), g: Grid, x: wp.vec3
) -> wp.mat33:
    gu = sample_face_gradient(u, g, 0, x)
    gv = sample_face_gradient(v, g, 1, x)
    gw = sample_face_gradient(w, g, 2, x)
    return wp.mat33(gu[0], gu[1], gu[2], gv[0], gv[1], gv[2], gw[0], gw[1], gw[2])


@wp.kernel
def g2p(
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
    g: Grid,
    mode: int,
    flip_ratio: float,
):
    i = wp.tid() + start
    p = x[i]
    new = sample_velocity(u, uv, uw, g, p)
    if mode == MODE_APIC:
        v[i] = new
        c[i] = affine_from_grid(u, uv, uw, g, p)
    else:
        old = sample_velocity(u0, uv0, uw0, g, p)
        v[i] = flip_ratio * (v[i] + new - old) + (1.0 - flip_ratio) * new


__all__ = ["p2g", "g2p", "affine_from_grid", "sample_face", "MODE_APIC", "MODE_BLEND"]
