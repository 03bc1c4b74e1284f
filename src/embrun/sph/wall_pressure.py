"""The hydrostatic part of the walls' pressure (``solver.wall_pressure = "hydrostatic"``).

Akinci et al. (2012) mirror the pressure onto the boundary particles, p_b = p_i. Next to a
side wall that drops the pressure's variation along the wall: a boundary particle below a
fluid particle pushes no harder than one above it, so the fluid at a wall holds up only the
share of its weight that its fluid neighbours carry, sinks along the wall and rises in the
middle: a resting tank keeps circulating (median speed 0.15 m/s after 2 s in a 16 x 24 x 16
diameter pool at r = 0.01). With p_b = p_i + rho0 g.(x_b - x_i), the hydrostatic pressure
continued into the wall (as Adami et al. 2012 and Band et al. 2018 extrapolate it), the
boundary term of the symmetric pressure force gains

    a_i = -(1 / rho_i) sum_b psi_b (g.(x_b - x_i)) grad W_ib,

taken here along the wall only: its component along the wall's normal (the direction of
sum_b psi_b grad W_ib) is left out, because across the wall the pressure solve already
balances the liquid (a floor holds its liquid by the density it keeps). It does not change
during a step, so it is a non-pressure force, added after gravity and viscosity.
"""

from __future__ import annotations

import warp as wp

from embrun.neighbors import GridInfo, cell_coord, support_row_range
from embrun.sph.kernels import kernel_grad
from embrun.sph.steps import Span, SPHFields, SPHParams, launch_span


@wp.func
def hydrostatic_wall_accel(xi: wp.vec3, rho_i: float, bgrid: GridInfo, xb: wp.array(dtype=wp.vec3),
                           psi: wp.array(dtype=float), H: float, kind: int, gravity: wp.vec3) -> wp.vec3:
    """The along-the-wall hydrostatic boundary pressure acceleration of a particle at xi
    (module notes); zero away from walls."""
    h = wp.vec3(0.0)
    n = wp.vec3(0.0)
    c = cell_coord(xi, bgrid)
    for row in range(9):
        slots = support_row_range(xi, c, row, bgrid, H)
        b = slots[0]
        while b < slots[1]:
            xib = xi - xb[b]
            if wp.dot(xib, xib) < H * H:
                gw = kernel_grad(xib, H, kind)
                h += (psi[b] * wp.dot(gravity, -xib)) * gw
                n += psi[b] * gw
            b += 1
    n2 = wp.dot(n, n)
    if n2 > 0.0:
        h = h - (wp.dot(h, n) / n2) * n
    return -h / rho_i


@wp.kernel
def _add_hydrostatic_walls(start: int, x: wp.array(dtype=wp.vec3), rho: wp.array(dtype=float), bgrid: GridInfo,
                           xb: wp.array(dtype=wp.vec3), psi: wp.array(dtype=float), H: float, kind: int,
                           gravity: wp.vec3, accel: wp.array(dtype=wp.vec3)):
    i = wp.tid() + start
    accel[i] = accel[i] + hydrostatic_wall_accel(x[i], rho[i], bgrid, xb, psi, H, kind, gravity)


def add_hydrostatic_walls(particles, span: Span, boundary, params: SPHParams, fields: SPHFields, device: str) -> None:
    """accel += the walls' hydrostatic pressure acceleration over the span, where the solver
    has it on (``params.hydrostatic``) and there are walls."""
    if params.hydrostatic and boundary.n > 0:
        launch_span(_add_hydrostatic_walls, span,
                    [particles.x, fields.rho, boundary.grid.info, boundary.x, boundary.psi, params.H, params.kind,
                     params.gravity, fields.accel], device)
