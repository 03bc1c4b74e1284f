"""Surface tension and adhesion of the SPH solvers (Akinci, Akinci & Teschner 2013,
"Versatile surface tension and adhesion for SPH fluids"), as steps over given state (see
:mod:`embrun.sph.steps`).

Two passes over the fluid neighbour lists:

1. the SPH surface normals n_i = H sum_j (m_j / rho_j) grad W_ij (H the kernel support), of
   every particle: zero in the bulk, pointing out of the liquid at its surface, their length
   growing with the curvature;
2. the acceleration of the span's particles, added to the non-pressure acceleration:
   a_i = -gamma sum_j K_ij (m_j C(|x_ij|) x_ij / |x_ij| + n_i - n_j),  K_ij = 2 rho0 / (rho_i + rho_j),
   the cohesion term (C: :func:`~embrun.sph.kernels.cohesion_kernel`) and the curvature term
   (which shrinks the surface), each divided by m_i. K_ij is 1 at rest density and above 1 for
   particles with a deficient neighbourhood, which strengthens the pull at the surface.

The lists hold m_j grad W_ij already, so the normals read them as they are; the cohesion term
needs the distance, read from the positions. Over a :class:`~embrun.sph.steps.Span` the normals
are still of all particles (the span's sums read their neighbours'); only the span's
accelerations change.

Adhesion, a separate pass over the boundary particles b within the support:
a_i = -beta sum_b psi_b A(|x_ib|) x_ib / |x_ib| (A: :func:`~embrun.sph.kernels.adhesion_kernel`,
psi_b the boundary particle's rest mass, Akinci 2012), which pulls liquid within H of a
solid, but not closer than H / 2, towards it.
"""

from __future__ import annotations

import warp as wp

from embrun.launch.flags import REASSOCIATE
from embrun.neighbors import cell_coord, nonneg, support_row_range
from embrun.param_groups import flatten_groups
from embrun.sph.boundary import Boundary
from embrun.sph.fluid_neighbours import FluidNeighbours, vec3_at
from embrun.sph.kernel_params import Adhesion, BoundaryParticles, NeighbourLists, SPHParams, SurfaceTension
from embrun.sph.kernels import adhesion_kernel, cohesion_kernel
from embrun.sph.steps import Span, SPHFields, launch_span

wp.set_module_options({"cpu_compiler_flags": REASSOCIATE})


@wp.func
@flatten_groups
def surface_normal(lists: NeighbourLists, rho: wp.array(dtype=float), H: float, i: int) -> wp.vec3:
    """Akinci 2013 surface normal: n_i = H sum_j (m_j / rho_j) grad W_ij (the lists hold m_j grad W_ij)."""
    sx = wp.float32(0.0)
    sy = wp.float32(0.0)
    sz = wp.float32(0.0)
    p = nonneg(i * lists.cap)
    end = p + lists.count[i]
    while p < end:
        w = 1.0 / rho[nonneg(lists.index[p])]
        sx += w * lists.gx[p]
        sy += w * lists.gy[p]
        sz += w * lists.gz[p]
        p += 1
    return H * wp.vec3(sx, sy, sz)


@wp.func
def pair_tension(xij: wp.vec3, mj: float, ni: wp.vec3, nj: wp.vec3, H: float) -> wp.vec3:
    """Akinci 2013 cohesion + curvature of the pair (i, j) per unit gamma and m_i, before K_ij:
    m_j C(r) x_ij / r + n_i - n_j (the acceleration is minus this)."""
    f = ni - nj
    r = wp.length(xij)
    if r > 1.0e-9 * H:
        f += xij * (mj * cohesion_kernel(r, H) / r)
    return f


@wp.kernel
@flatten_groups
def _surface_normals(
    start: int,
    rho: wp.array(dtype=float),
    lists: NeighbourLists,
    H: float,
    normal: wp.array(dtype=wp.vec3),
):
    i = wp.tid() + start
    normal[i] = surface_normal(lists, rho, H, i)


@wp.kernel
@flatten_groups
def _surface_tension_accel(
    start: int,
    xf: wp.array(dtype=float),
    mass: wp.array(dtype=float),
    rho: wp.array(dtype=float),
    normal: wp.array(dtype=wp.vec3),
    lists: NeighbourLists,
    st: SurfaceTension,
    accel: wp.array(dtype=wp.vec3),
):
    # Akinci 2013 surface tension: a_i += -gamma sum_j K_ij (cohesion + curvature),
    # K_ij = 2 rho0 / (rho_i + rho_j)
    i = wp.tid() + start
    xi = vec3_at(xf, i)
    ni = normal[i]
    rho_i = rho[i]
    a = wp.vec3(0.0)
    p = nonneg(i * lists.cap)
    end = p + lists.count[i]
    while p < end:
        j = nonneg(lists.index[p])
        k_ij = 2.0 * st.rho0 / (rho_i + rho[j])
        a += k_ij * pair_tension(xi - vec3_at(xf, j), mass[j], ni, normal[j], st.H)
        p += 1
    accel[i] = accel[i] - st.gamma * a


@wp.kernel
@flatten_groups
def _adhesion_accel(start: int, x: wp.array(dtype=wp.vec3), ad: Adhesion, accel: wp.array(dtype=wp.vec3)):
    # Akinci 2013 adhesion: a_i += -beta sum_b psi_b A(|x_ib|) x_ib / |x_ib|
    i = wp.tid() + start
    xi = x[i]
    c = cell_coord(xi, ad.b.bgrid)
    a = wp.vec3(0.0)
    for row in range(9):
        slots = support_row_range(xi, c, row, ad.b.bgrid, ad.H)
        k = slots[0]
        while k < slots[1]:
            xik = xi - ad.b.xb[k]
            r = wp.length(xik)
            if r > 1.0e-9 * ad.H:
                a += xik * (ad.b.psi[k] * adhesion_kernel(r, ad.H) / r)
            k += 1
    accel[i] = accel[i] - ad.beta * a


def surface_normals(particles, nbrs: FluidNeighbours, params: SPHParams, fields: SPHFields, normals: wp.array,
                    device: str) -> None:
    """Akinci's surface normals of all particles into ``normals`` (needs this step's lists and density)."""
    launch_span(_surface_normals, Span.all(particles.n), [fields.rho, *nbrs.args, params.H, normals], device)


def add_surface_tension(particles, span: Span, nbrs: FluidNeighbours, params: SPHParams, fields: SPHFields,
                        gamma: float, normals: wp.array, device: str) -> None:
    """fields.accel += the surface tension acceleration (coefficient ``gamma``) of the span's
    particles; ``normals`` (one vec3 per particle) is the normals' scratch."""
    surface_normals(particles, nbrs, params, fields, normals, device)
    st = SurfaceTension.pack(H=params.H, rho0=params.rho0, gamma=float(gamma))
    launch_span(_surface_tension_accel, span,
                [particles.xf, particles.mass, fields.rho, normals, *nbrs.args, *st, fields.accel], device)


def add_adhesion(particles, span: Span, boundary: Boundary, params: SPHParams, fields: SPHFields, beta: float,
                 device: str) -> None:
    """fields.accel += the adhesion (coefficient ``beta``) of the span's particles to the boundary."""
    if boundary.n == 0:
        return
    particles_b = BoundaryParticles.pack(bgrid=boundary.grid.info, xb=boundary.x, psi=boundary.psi, nb=boundary.n)
    ad = Adhesion.pack(b=particles_b, H=params.H, beta=float(beta))
    launch_span(_adhesion_accel, span, [particles.x, *ad, fields.accel], device)


def add_surface_forces(particles, span: Span, nbrs: FluidNeighbours, boundary: Boundary, params: SPHParams,
                       fields: SPHFields, gamma: float, beta: float, normals: wp.array | None, device: str) -> None:
    """fields.accel += the surface tension (``gamma``) and the adhesion (``beta``) of the span's
    particles, each only where its coefficient is above 0 (Akinci 2013)."""
    if gamma > 0:
        add_surface_tension(particles, span, nbrs, params, fields, gamma, normals, device)
    if beta > 0:
        add_adhesion(particles, span, boundary, params, fields, beta, device)
