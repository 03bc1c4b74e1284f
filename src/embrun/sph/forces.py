"""Non-pressure accelerations and time integration shared by the SPH solvers."""

from __future__ import annotations

import warp as wp

from embrun.neighbors import GridInfo, cell_coord, nonneg, support_row_range
from embrun.sph.kernels import kernel_grad


@wp.func
def non_pressure(
    i: int,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    rho: wp.array(dtype=float),
    count: wp.array(dtype=wp.int32),
    index: wp.array(dtype=wp.int32),
    mgrad: wp.array(dtype=wp.vec3),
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
    boundary particles as neighbours at rest with volume psi_b / rho0 (viscosity nu_b)."""
    a = gravity
    if nu > 0.0:
        xi = x[i]
        vi = v[i]
        eps = 0.01 * 0.25 * H * H
        s = wp.vec3(0.0)
        sb = wp.vec3(0.0)
        p = nonneg(i * cap)
        end = p + count[i]
        while p < end:
            j = nonneg(index[p])
            xij = xi - x[j]
            s += (wp.dot(vi - v[j], xij) / ((wp.dot(xij, xij) + eps) * rho[j])) * mgrad[p]
            p += 1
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
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    rho: wp.array(dtype=float),
    count: wp.array(dtype=wp.int32),
    index: wp.array(dtype=wp.int32),
    mgrad: wp.array(dtype=wp.vec3),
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
    accel[i] = non_pressure(i, x, v, rho, count, index, mgrad, cap, bgrid, xb, psi, nb, H, kind, rho0, nu, nu_b,
                            gravity)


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
