"""Non-pressure accelerations and time integration shared by the SPH solvers."""

from __future__ import annotations

import warp as wp

from embrun.launch.flags import REASSOCIATE
from embrun.neighbors import GridInfo, cell_coord, nonneg, support_row_range
from embrun.sph.fluid_neighbours import vec3_at
from embrun.sph.kernels import kernel_grad

wp.set_module_options({"cpu_compiler_flags": REASSOCIATE})


@wp.func
def non_pressure(
    i: int,
    xf: wp.array(dtype=float),
    vf: wp.array(dtype=float),
    rho: wp.array(dtype=float),
    count: wp.array(dtype=wp.int32),
    index: wp.array(dtype=wp.int32),
    gx: wp.array(dtype=float),
    gy: wp.array(dtype=float),
    gz: wp.array(dtype=float),
    cap: int,
    bgrid: GridInfo,
    xb: wp.array(dtype=wp.vec3),
    psi: wp.array(dtype=float),
    nb: int,
    H: float,
    kind: int,
    rho0: float,
    nu: float,
    nu_b: float,
    gravity: wp.vec3,
) -> wp.vec3:
    """Gravity + Laplacian viscosity (Monaghan 2005 / Morris 1997 form) of particle i:
    a_i = 2(d+2) nu sum_j (m_j/rho_j) (v_ij . x_ij) / (|x_ij|^2 + 0.01 h^2) grad W_ij,
    boundary particles as neighbours at rest with volume psi_b / rho0 (viscosity nu_b);
    xf and vf are the flat float views of positions and velocities."""
    a = gravity
    if nu > 0.0:
        xi = vec3_at(xf, i)
        vi = vec3_at(vf, i)
        eps = 0.01 * 0.25 * H * H
        sx = wp.float32(0.0)
        sy = wp.float32(0.0)
        sz = wp.float32(0.0)
        sb = wp.vec3(0.0)
        p = nonneg(i * cap)
        end = p + count[i]
        while p < end:
            j = nonneg(index[p])
            k = nonneg(3 * j)
            dx = xi[0] - xf[k]
            dy = xi[1] - xf[k + 1]
            dz = xi[2] - xf[k + 2]
            f = ((vi[0] - vf[k]) * dx + (vi[1] - vf[k + 1]) * dy + (vi[2] - vf[k + 2]) * dz) / (
                (dx * dx + dy * dy + dz * dz + eps) * rho[j])
            sx += f * gx[p]
            sy += f * gy[p]
            sz += f * gz[p]
            p += 1
        s = wp.vec3(sx, sy, sz)
        if nb > 0 and nu_b > 0.0:
            c = cell_coord(xi, bgrid)
            for row in range(9):
                slots = support_row_range(xi, c, row, bgrid, H)
                b = slots[0]
                while b < slots[1]:
                    xib = xi - xb[b]
                    r2 = wp.dot(xib, xib)
                    if r2 < H * H:
                        sb += (psi[b] / rho0 * wp.dot(vi, xib) / (r2 + eps)) * kernel_grad(
                            xib, H, kind
                        )
                    b += 1
        a += (10.0 * nu) * s + (10.0 * nu_b) * sb
    return a


@wp.kernel
def non_pressure_accel(
    start: int,
    xf: wp.array(dtype=float),
    vf: wp.array(dtype=float),
    rho: wp.array(dtype=float),
    count: wp.array(dtype=wp.int32),
    index: wp.array(dtype=wp.int32),
    gx: wp.array(dtype=float),
    gy: wp.array(dtype=float),
    gz: wp.array(dtype=float),
    cap: int,
    rho0: float,
    bgrid: GridInfo,
    xb: wp.array(dtype=wp.vec3),
    psi: wp.array(dtype=float),
    nb: int,
    H: float,
    kind: int,
    nu: float,
    nu_b: float,
    gravity: wp.vec3,
    accel: wp.array(dtype=wp.vec3),
):
    i = wp.tid() + start
    accel[i] = non_pressure(i, xf, vf, rho, count, index, gx, gy, gz, cap, bgrid, xb, psi, nb, H, kind, rho0, nu,
                            nu_b, gravity)


@wp.kernel
def kick(start: int, v: wp.array(dtype=wp.vec3), accel: wp.array(dtype=wp.vec3), dt: float):
    # symplectic Euler, velocity half: v += dt a
    i = wp.tid() + start
    v[i] = v[i] + dt * accel[i]


@wp.kernel
def drift(
    start: int,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    dt: float,
    lo: wp.vec3,
    hi: wp.vec3,
):
    # symplectic Euler, position half: x += dt v, then a safety clamp into the domain
    # (the boundary particles do the physical work; this only catches rare leaks)
    i = wp.tid() + start
    p = x[i] + dt * v[i]
    u = v[i]
    for a in range(3):
        if p[a] < lo[a]:
            p[a] = lo[a]
            u[a] = wp.max(u[a], 0.0)
        if p[a] > hi[a]:
            p[a] = hi[a]
            u[a] = wp.min(u[a], 0.0)
    x[i] = p
    v[i] = u
