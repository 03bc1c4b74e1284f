"""Particle <-> grid velocity transfers on the MAC grid.

P2G is a gather over the grid nodes of the liquid's band: node (i, j, k) sums, over the
particles of the 3 x 3 x 3 cells around cell (i, j, k) (nine contiguous slot ranges of
the row-sorted CellGrid, so no atomics), the trilinear weights
w = prod(1 - |x_p - x_f| / h) of its three faces (i, j, k):
    u_f = sum_p w (v_p,a + c_p,a . (x_f - x_p)) / sum_p w
with the APIC affine rows c_p,a (Jiang et al. 2015; zero for PIC/FLIP). The same pass
gives the Zhu-Bridson liquid level set of cell (i, j, k) (:mod:`embrun.grid.levelset`),
whose kernel radius (2 spacings = h at 8 particles per cell) reaches the same cells.
In cell units d = (x_p - origin) / h - (i, j, k), the 1-D weights are a node weight
max(0, 1 - |d|) along the face's axis and a centre weight max(0, 1 - |d - 1/2|) across.

G2P: PIC v = u(x); FLIP v += u(x) - u_old(x); the blend mixes them with the FLIP
ratio; APIC v = u(x) and c_a = sum_f u_f grad w_f(x).
"""

from __future__ import annotations

import warp as wp

from embrun.grid.levelset import OCCUPIED_DEPTH, zhu_bridson_phi, zhu_bridson_weight
from embrun.grid.mac import (
    Grid,
    face_dims,
    face_exists,
    flat,
    inside,
    node_dims,
    sample_face,
    sample_face_gradient,
    sample_velocity,
    unflat,
)
from embrun.neighbors import GridInfo, cell_index

MODE_BLEND = 0
MODE_APIC = 1


@wp.func
def hat(d: float) -> float:
    return wp.max(1.0 - wp.abs(d), 0.0)


@wp.func
def affine_part(c: wp.mat33, axis: int, r: wp.vec3) -> float:
    return c[axis, 0] * r[0] + c[axis, 1] * r[1] + c[axis, 2] * r[2]


@wp.func
def store_face(u: wp.array(dtype=float), valid: wp.array(dtype=wp.int32), g: Grid, axis: int, f: wp.vec3i,
               s: float, wsum: float):
    """u = s / wsum and valid = 1 on a weighted face."""
    # faces without weight keep the zero velocity and flag the caller cleared
    if wsum > 0.0 and face_exists(g, axis, f):
        t = flat(f, face_dims(g, axis))
        u[t] = s / wsum
        valid[t] = 1


@wp.kernel
def p2g(
    start: int,
    ids: wp.array(dtype=wp.int32),
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    c: wp.array(dtype=wp.mat33),
    cells: GridInfo,
    g: Grid,
    apic: int,
    radius: float,
    offset: float,
    u: wp.array(dtype=float),
    uv: wp.array(dtype=float),
    uw: wp.array(dtype=float),
    valid_u: wp.array(dtype=wp.int32),
    valid_v: wp.array(dtype=wp.int32),
    valid_w: wp.array(dtype=wp.int32),
    phi: wp.array(dtype=float),
):
    f = unflat(ids[wp.tid() + start], node_dims(g))
    nf = wp.vec3(float(f[0]), float(f[1]), float(f[2]))
    inv_h = 1.0 / g.h
    # d = x / h - (origin / h + f), e = d - 1/2: a multiply-add per axis
    base = wp.cw_mul(g.origin, wp.vec3(inv_h)) + nf
    base_e = base + wp.vec3(0.5)
    k_scale = g.h * g.h / (radius * radius)
    ws = wp.vec3(0.0)  # weight sums of the u, v, w faces
    ss = wp.vec3(0.0)  # weighted velocity sums
    kw = wp.float32(0.0)  # Zhu-Bridson kernel sum and weighted positions
    kx = wp.vec3(0.0)
    x0 = wp.max(f[0] - 1, 0)
    x1 = wp.min(f[0] + 1, g.dims[0] - 1)
    for row in range(9):
        cy = f[1] + row % 3 - 1
        cz = f[2] + row // 3 - 1
        if cy >= 0 and cz >= 0 and cy < g.dims[1] and cz < g.dims[2] and x0 <= x1:
            q0 = cells.cell_start[cell_index(wp.vec3i(x0, cy, cz), cells)]
            q1 = cells.cell_end[cell_index(wp.vec3i(x1, cy, cz), cells)]
            for q in range(q0, q1):
                # branch-free: measured slower with skips of the zero weights (mispredictions)
                xq = x[q]
                xs = xq * inv_h
                d = xs - base
                e = xs - base_e  # from the cell centre
                n = wp.vec3(hat(d[0]), hat(d[1]), hat(d[2]))
                m = wp.vec3(hat(e[0]), hat(e[1]), hat(e[2]))
                w = wp.vec3(n[0] * m[1] * m[2], m[0] * n[1] * m[2], m[0] * m[1] * n[2])
                vq = v[q]
                if apic != 0:
                    cq = c[q]
                    vq = vq + g.h * wp.vec3(
                        affine_part(cq, 0, wp.vec3(0.0, 0.5, 0.5) - d),
                        affine_part(cq, 1, wp.vec3(0.5, 0.0, 0.5) - d),
                        affine_part(cq, 2, wp.vec3(0.5, 0.5, 0.0) - d),
                    )
                ws += w
                ss += wp.cw_mul(w, vq)
                k = zhu_bridson_weight(k_scale * wp.dot(e, e))
                kw += k
                kx += k * xq
    store_face(u, valid_u, g, 0, f, ss[0], ws[0])
    store_face(uv, valid_v, g, 1, f, ss[1], ws[1])
    store_face(uw, valid_w, g, 2, f, ss[2], ws[2])
    if inside(f, g.dims):
        t = flat(f, g.dims)
        occupied = cells.cell_end[t] > cells.cell_start[t]
        if kw > 0.0 or occupied:  # else phi stays h, as the caller set it
            val = zhu_bridson_phi(g.origin + g.h * (nf + wp.vec3(0.5)), kx, kw, offset, g.h)
            if occupied:
                val = wp.min(val, -OCCUPIED_DEPTH * g.h)
            phi[t] = val


@wp.func
def affine_from_grid(
    u: wp.array(dtype=float), v: wp.array(dtype=float), w: wp.array(dtype=float), g: Grid, x: wp.vec3
) -> wp.mat33:
    gu = sample_face_gradient(u, g, 0, x)
    gv = sample_face_gradient(v, g, 1, x)
    gw = sample_face_gradient(w, g, 2, x)
    return wp.mat33(gu[0], gu[1], gu[2], gv[0], gv[1], gv[2], gw[0], gw[1], gw[2])


@wp.func
def grid_to_particle(
    i: int,
    p: wp.vec3,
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
) -> wp.vec3:
    """G2P of particle i at p (v, and c for APIC); returns the grid velocity u(p)."""
    new = sample_velocity(u, uv, uw, g, p)
    if mode == MODE_APIC:
        v[i] = new
        c[i] = affine_from_grid(u, uv, uw, g, p)
    else:
        old = sample_velocity(u0, uv0, uw0, g, p)
        v[i] = flip_ratio * (v[i] + new - old) + (1.0 - flip_ratio) * new
    return new


__all__ = ["p2g", "grid_to_particle", "affine_from_grid", "sample_face", "MODE_APIC", "MODE_BLEND"]
