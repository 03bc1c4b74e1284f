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
"""

from __future__ import annotations

import warp as wp

from embrun.launch import launch
from embrun.neighbors import GridInfo, cell_coord, support_row_range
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
