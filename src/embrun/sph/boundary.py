"""Boundary particles: static samples of walls and obstacles with a per-particle volume
(Akinci et al. 2012).

Each boundary particle b carries ``psi_b = rho0 V_b`` (its rest mass), which stands in
for m_j in the fluid's density sum and pressure force. The solids are sampled as
shells one kernel support deep on the fluid's lattice (``geometry.sampling.sample_solid_shells``),
so a fluid particle at a wall, an edge or a corner sees the same complete neighbourhood
as in the bulk: rest density *and* a balanced kernel-gradient sum at rest. (A single
Akinci layer on the surface can give one or the other, not both: measured here, +54 %
density at the first fluid layer, or, pushed into the solid to fix the density, a 9 %
unbalanced gradient that drives particles out of edges and corners.) V_b is the lattice
cell volume, i.e. Akinci's 1 / sum_k W_bk evaluated in that complete neighbourhood.

Contributions that stay the same during a step are gathered once per step by
:meth:`Boundary.add_sums`:

- density:  rho_i += sum_b psi_b W_ib
- gradient: gb_i   = sum_b psi_b grad W_ib, used with pressure mirroring (p_b = p_i,
  Akinci 2012): a_i -= BOUNDARY_PRESSURE_WEIGHT * (p_i / rho_i^2) gb_i, and in DFSPH's
  alpha factor and source terms (Bender & Koschier 2017)
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.neighbors import CellGrid, GridInfo, cell_coord, cell_index, support_row_range
from embrun.param_groups import flatten_groups
from embrun.sph import native_lists
from embrun.sph.kernel_params import BoundarySums
from embrun.sph.kernels import kernel_w_dwr
from embrun.sph.native_lists import cubic_boundary_sums

#: weight of the mirrored boundary pressure (p_b = p_i): 2 = the symmetric fluid form
BOUNDARY_PRESSURE_WEIGHT = wp.constant(2.0)


@wp.kernel
@flatten_groups
def _boundary_sums(
    start: int,
    x: wp.array(dtype=wp.vec3),
    grid: GridInfo,
    xb: wp.array(dtype=wp.vec3),
    psi: wp.array(dtype=float),
    near: wp.array(dtype=wp.uint8),
    H: float,
    kind: int,
    out: BoundarySums,
):
    i = wp.tid() + start
    xi = x[i]
    c = cell_coord(xi, grid)
    d = wp.float32(0.0)
    g = wp.vec3(0.0)
    nb = wp.int32(0)
    H2 = H * H
    rows = 9
    if near[cell_index(c, grid)] == wp.uint8(0):  # no boundary particle in the 27 cells
        rows = 0
    for row in range(rows):
        slots = support_row_range(xi, c, row, grid, H)
        k = slots[0]
        while k < slots[1]:
            xik = xi - xb[k]
            r2 = wp.dot(xik, xik)
            if r2 < H2:
                wd = kernel_w_dwr(wp.sqrt(r2), H, kind)
                d += psi[k] * wd[0]
                if r2 > 1.0e-18 * H2:  # grad W = x_ik W'(r) / r, zero at r = 0
                    g += psi[k] * wd[1] * xik
                nb += 1
            k += 1
    out.rho[i] = out.rho[i] + d
    out.gb[i] = g
    out.count[i] = out.count[i] + nb


class Boundary:
    """Boundary particles sorted in their own cell grid, with their psi values."""

    def __init__(
        self,
        points: np.ndarray,
        volumes: np.ndarray,
        lo,
        hi,
        H: float,
        kind: int,
        rest_density: float,
        device: str,
    ) -> None:
        pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        self.n = len(pts)
        self.H = float(H)
        self.kind = int(kind)
        self.device = device
        self.grid = CellGrid(lo, hi, H, max(1, self.n), device)
        self.x = wp.array(pts if self.n else np.zeros((1, 3), np.float32), dtype=wp.vec3, device=device)
        psi = (rest_density * np.asarray(volumes, dtype=np.float64)).astype(np.float32)
        self.psi = wp.array(psi if self.n else np.zeros(1, np.float32), dtype=float, device=device)
        if self.n:
            self.grid.build(self.x, self.n)
            self.grid.reorder(self.x, self.psi)
        self.grid.release_sort_buffers()
        #: per cell of the grid: 1 if a boundary particle lies in the 3 x 3 x 3 cells around it.
        #: The boundary is static, so most fluid particles (those away from solids) skip their
        #: 9-row scan of empty cells.
        self.near = wp.array(self._near_cells(), dtype=wp.uint8, device=device)
        #: the boundary positions as flat floats, for the native sums
        self.xf = self.x.view(float).flatten()
        #: False: Warp's own kernel on the CPU as well (the reference of the native sums)
        self.native = True

    def _near_cells(self) -> np.ndarray:
        nx, ny, nz = self.grid.dims
        filled = (self.grid.cell_end.numpy() > self.grid.cell_start.numpy()).reshape(nz, ny, nx)
        padded = np.pad(filled, 1)
        near = np.zeros_like(filled)
        for dz in range(3):
            for dy in range(3):
                for dx in range(3):
                    near |= padded[dz:dz + nz, dy:dy + ny, dx:dx + nx]
        return near.ravel().astype(np.uint8)

    def add_sums(self, x: wp.array, n: int, rho: wp.array, gb: wp.array, count: wp.array) -> None:
        """rho_i += sum_b psi_b W_ib, gb_i = sum_b psi_b grad W_ib, count_i += #boundary neighbours."""
        if self.n == 0:
            gb.zero_()
            return
        out = BoundarySums.pack(rho=rho, gb=gb, count=count)
        if self.native and native_lists.applies(self.device, self.kind):
            inputs = [x, self.grid.info, self.xf, self.psi, self.near, self.H, *out]
            launch(cubic_boundary_sums, n, inputs, self.device, gather=True)  # see embrun.sph.native_lists
            return
        launch(_boundary_sums, n, [x, self.grid.info, self.x, self.psi, self.near, self.H, self.kind, *out],
                      self.device, gather=True)
