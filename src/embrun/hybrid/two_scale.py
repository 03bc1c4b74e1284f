"""The band particles' sums over the fictitious particles (two-scale SPH).

Fictitious particles may be heavier than band particles (mass m_f, support h_f); every
pair uses the symmetrised support h_if = (H + h_f) / 2 (Desbrun & Cani's non-homogeneous
kernels, as Solenthaler & Gross 2011 use them for two resolutions). A band particle i gets

- density:  rho_i += sum_f m_f W(x_if, h_if)
- gradient: gb_i  += sum_f m_f grad W(x_if, h_if)  (the pressure mirrored onto them,
  as on Akinci boundary particles: they carry the bulk's pressure up into the band)
- the moving-boundary part of the continuity equation, sum_f m_f v_f . grad W(x_if, h_if)
  (``src``): the fictitious particles move with the grid, so the band's predicted density
  after dt changes by -dt src_i even where the band stands still
  (:func:`fold_moving_boundary` puts it into the density the constant-density solve reads).

The other way (:func:`floor_reaction`, for ``band_to_grid = "floor_reaction"``): the push the
band's pressure gives each fictitious particle over the step, the reaction of the boundary
term that pushed the band.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.neighbors import GridInfo, cell_coord, support_row_range
from embrun.sph.boundary import BOUNDARY_PRESSURE_WEIGHT
from embrun.sph.kernels import kernel_w_dwr


@wp.kernel
def _fictitious_sums(
    start: int,
    x: wp.array(dtype=wp.vec3),
    grid: GridInfo,
    xf: wp.array(dtype=wp.vec3),
    vf: wp.array(dtype=wp.vec3),
    mf: wp.array(dtype=float),
    hf: wp.array(dtype=float),
    H: float,
    reach: float,
    kind: int,
    rho: wp.array(dtype=float),
    gb: wp.array(dtype=wp.vec3),
    total: wp.array(dtype=wp.int32),
    src: wp.array(dtype=float),
    count: wp.array(dtype=wp.int32),
):
    # two-scale density, gradient and moving-boundary sums with h_if = (H + h_f) / 2
    i = wp.tid() + start
    xi = x[i]
    c = cell_coord(xi, grid)
    d = wp.float32(0.0)
    g = wp.vec3(0.0)
    s = wp.float32(0.0)
    nb = wp.int32(0)
    for row in range(9):
        slots = support_row_range(xi, c, row, grid, reach)
        k = slots[0]
        while k < slots[1]:
            xik = xi - xf[k]
            r2 = wp.dot(xik, xik)
            h = 0.5 * (H + hf[k])
            if r2 < h * h and r2 > 1.0e-18 * h * h:
                wd = kernel_w_dwr(wp.sqrt(r2), h, kind)
                d += mf[k] * wd[0]
                gk = mf[k] * wd[1] * xik
                g += gk
                s += wp.dot(gk, vf[k])
                nb += 1
            k += 1
    rho[i] = rho[i] + d
    gb[i] = gb[i] + g
    total[i] = total[i] + nb
    src[i] = s
    count[i] = nb


@wp.kernel
def _fold(start: int, rho: wp.array(dtype=float), src: wp.array(dtype=float), dt: float,
          out: wp.array(dtype=float)):
    # predicted density of the moving boundary: rho_i - dt sum_f m_f v_f . grad W_if
    i = wp.tid() + start
    out[i] = rho[i] - dt * src[i]


def add_fictitious_sums(x: wp.array, n: int, layer, H: float, kind: int, rho: wp.array, gb: wp.array,
                        total: wp.array, src: wp.array, count: wp.array, device: str) -> None:
    """Add the fictitious particles of ``layer`` (a :class:`~embrun.hybrid.fictitious.FictitiousLayer`,
    sorted in its cell grid) to the band's density, gradient sum and neighbour count; the
    moving-boundary sum into ``src``, the number of fictitious neighbours into ``count``."""
    if layer.n == 0:
        src.zero_()
        count.zero_()
        return
    launch(_fictitious_sums, n,
           [x, layer.cells.info, layer.x, layer.v, layer.mass, layer.h, float(H), layer.reach(H), int(kind),
            rho, gb, total, src, count], device, gather=True)


def fold_moving_boundary(rho: wp.array, src: wp.array, n: int, dt: float, out: wp.array, device: str) -> None:
    """out = rho - dt src: the density the constant-density solve predicts from, with the
    fictitious particles' motion over the step in it."""
    launch(_fold, n, [rho, src, float(dt), out], device, gather=True)


@wp.kernel
def _floor_reaction(
    start: int,
    xf: wp.array(dtype=wp.vec3),
    hf: wp.array(dtype=float),
    grid: GridInfo,
    x: wp.array(dtype=wp.vec3),
    m: wp.array(dtype=float),
    kappa: wp.array(dtype=float),
    H: float,
    reach: float,
    kind: int,
    dt: float,
    dv: wp.array(dtype=wp.vec3),
):
    # the band's mirrored pressure on a fictitious particle (Newton's third law of the boundary
    # term of the DFSPH pressure, Akinci 2012): dv_f = w dt sum_i m_i kappa_i grad_i W(x_if, h_if),
    # w the boundary pressure weight
    k = wp.tid() + start
    xk = xf[k]
    c = cell_coord(xk, grid)
    acc = wp.vec3(0.0)
    h = 0.5 * (H + hf[k])
    for row in range(9):
        slots = support_row_range(xk, c, row, grid, reach)
        j = slots[0]
        while j < slots[1]:
            xjk = x[j] - xk
            r2 = wp.dot(xjk, xjk)
            if r2 < h * h and r2 > 1.0e-18 * h * h:
                wd = kernel_w_dwr(wp.sqrt(r2), h, kind)
                acc += (m[j] * kappa[j] * wd[1]) * xjk
            j += 1
    dv[k] = (BOUNDARY_PRESSURE_WEIGHT * dt) * acc


def floor_reaction(layer, x: wp.array, mass: wp.array, kappa: wp.array, cells, H: float, kind: int, dt: float,
                   device: str) -> np.ndarray:
    """Velocity change (host (n_f, 3)) of the fictitious particles of ``layer`` from the band's
    pressure over this step's solve (final ``kappa``): the reaction of the push the floor gave
    the band, for the grid's transfer. ``cells``: the band particles' cell grid (``x`` sorted in
    it, support H)."""
    if layer.n == 0:
        return np.zeros((0, 3))
    dv = wp.zeros(layer.n, dtype=wp.vec3, device=device)
    launch(_floor_reaction, layer.n, [layer.x, layer.h, cells.info, x, mass, kappa, float(H), layer.reach(H),
                                      int(kind), float(dt), dv], device, gather=True)
    return dv.numpy().astype(np.float64)
