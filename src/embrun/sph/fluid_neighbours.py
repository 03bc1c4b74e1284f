"""Per-step fluid neighbour lists, built together with the fluid density and the
gradient sums that DFSPH's alpha factor needs (one pass over the 27 cells).

For particle i the list holds, for each fluid neighbour j != i within the support H,
the index j and ``m_j grad W_ij`` (precomputed once per step so that solver
iterations only stream the list; measured 2.5x faster per solver iteration than
recomputing it). Lists have a fixed stride ``capacity``, a little above the neighbour
count of the rest lattice; when a particle has more, the lists grow and are rebuilt, so
no neighbour is ever dropped.

Kernels take the lists as four plain parameters ``count, index, mgrad, cap``
(``FluidNeighbours.args``): the entries of particle i are ``i * cap .. i * cap + count[i]``.
Plain array parameters, not a struct, and ``while`` loops over a running offset rather
than ``range``: Warp specialises contiguous top-level arrays to constant strides, not
arrays inside structs, and its ``range`` iterator adds work per entry. Measured on the
59k-particle dam break (one core): 29 % less time per pressure-apply pass, 36 % less per
stiffness-update pass.
"""

from __future__ import annotations

import warp as wp

from embrun.backend import launch_gather
from embrun.neighbors import CellGrid, GridInfo, cell_coord, nonneg, support_row_range
from embrun.sph.boundary import BOUNDARY_PRESSURE_WEIGHT
from embrun.sph.kernels import kernel_w, kernel_w_dwr


@wp.func
def list_sum_pressure(
    count: wp.array(dtype=wp.int32),
    index: wp.array(dtype=wp.int32),
    mgrad: wp.array(dtype=wp.vec3),
    cap: int,
    kappa: wp.array(dtype=float),
    gb: wp.array(dtype=wp.vec3),
    i: int,
) -> wp.vec3:
    """Symmetric SPH pressure gradient with kappa = p / rho^2 (acceleration = -result):
    sum_j m_j (kappa_i + kappa_j) grad W_ij, plus the boundary mirroring kappa_i (Akinci 2012)."""
    ki = kappa[i]
    a = BOUNDARY_PRESSURE_WEIGHT * ki * gb[i]
    p = nonneg(i * cap)
    end = p + count[i]
    while p < end:
        a += (ki + kappa[nonneg(index[p])]) * mgrad[p]
        p += 1
    return a


@wp.func
def list_sum_divergence(
    count: wp.array(dtype=wp.int32),
    index: wp.array(dtype=wp.int32),
    mgrad: wp.array(dtype=wp.vec3),
    cap: int,
    v: wp.array(dtype=wp.vec3),
    gb: wp.array(dtype=wp.vec3),
    i: int,
) -> float:
    """Continuity equation: Drho_i/Dt = sum_j m_j (v_i - v_j) . grad W_ij + gb_i . v_i
    (boundary at rest)."""
    vi = v[i]
    s = wp.dot(gb[i], vi)
    p = nonneg(i * cap)
    end = p + count[i]
    while p < end:
        s += wp.dot(mgrad[p], vi - v[nonneg(index[p])])
        p += 1
    return s


@wp.kernel
def _build_lists(
    start: int,
    x: wp.array(dtype=wp.vec3),
    mass: wp.array(dtype=float),
    grid: GridInfo,
    H: float,
    kind: int,
    capacity: int,
    nbr_count: wp.array(dtype=wp.int32),
    nbr_index: wp.array(dtype=wp.int32),
    nbr_mgrad: wp.array(dtype=wp.vec3),
    rho: wp.array(dtype=float),
    grad_sum: wp.array(dtype=wp.vec3),
    grad_sq: wp.array(dtype=float),
    total_count: wp.array(dtype=wp.int32),
    v: wp.array(dtype=wp.vec3),
    with_divergence: int,
    divergence: wp.array(dtype=float),
):
    # Two passes over particle i's slots. 1: every candidate of the 9 rows of cells is written
    # to the next free slot and the slot is kept only if it is within the support, without a
    # branch (a miss is overwritten by the next candidate; measured 11 % faster than branching
    # on the hit, results bitwise equal). 2: the hits (i itself among them) are compacted and
    # get their kernel values: density summation, m_j grad W_ij, the alpha factor's sums.
    i = wp.tid() + start
    xi = x[i]
    mi = mass[i]
    c = cell_coord(xi, grid)
    base = nonneg(i * capacity)
    last = base + capacity - 1
    H2 = H * H
    hits = wp.int32(0)
    for row in range(9):
        slots = support_row_range(xi, c, row, grid, H)
        j = slots[0]
        while j < slots[1]:
            xij = xi - x[j]
            nbr_index[wp.min(base + hits, last)] = j
            hits += wp.where(wp.dot(xij, xij) < H2, 1, 0)
            j += 1
    d = mi * kernel_w(0.0, H, kind)  # density summation, self term
    gs = wp.vec3(0.0)
    sq = wp.float32(0.0)
    div = wp.float32(0.0)
    vi = v[i]
    p = base
    end = base + wp.min(hits, capacity)
    q = base
    while p < end:
        j = nonneg(nbr_index[p])
        if j != i:
            xij = xi - x[j]
            r2 = wp.dot(xij, xij)
            mj = mass[j]
            g = wp.vec3(0.0)
            if r2 > 1.0e-18 * H2:
                wd = kernel_w_dwr(wp.sqrt(r2), H, kind)
                d += mj * wd[0]
                g = xij * wd[1]
            else:
                d += mj * kernel_w(0.0, H, kind)
            mg = mj * g
            gs += mg
            sq += mi * mj * wp.dot(g, g)
            if with_divergence != 0:
                div += wp.dot(mg, vi - v[j])
            nbr_index[q] = j
            nbr_mgrad[q] = mg
            q += 1
        p += 1
    nbr_count[i] = q - base
    total_count[i] = hits - 1  # fluid neighbours without i (all of them, even past capacity)
    rho[i] = d
    grad_sum[i] = gs
    grad_sq[i] = sq
    if with_divergence != 0:
        divergence[i] = div


class FluidNeighbours:
    """Neighbour lists of up to ``num`` fluid particles, ``capacity`` neighbours each."""

    def __init__(self, num: int, capacity: int, device: str) -> None:
        self.device = device
        self.num = max(1, num)
        n = self.num
        self.count = wp.zeros(n, dtype=wp.int32, device=device)
        #: fluid plus boundary neighbours (fluid part not cut at capacity)
        self.total = wp.zeros(n, dtype=wp.int32, device=device)
        self._allocate(capacity)
        #: sum_j m_j grad W_ij and sum_j m_i m_j |grad W_ij|^2 over fluid neighbours
        self.grad_sum = wp.zeros(n, dtype=wp.vec3, device=device)
        self.grad_sq = wp.zeros(n, dtype=float, device=device)
        #: sum_j m_j (v_i - v_j) . grad W_ij over fluid neighbours, when build() is given v
        self.divergence = wp.zeros(n, dtype=float, device=device)

    def _allocate(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.index = wp.zeros(self.num * self.capacity, dtype=wp.int32, device=self.device)
        self.mgrad = wp.zeros(self.num * self.capacity, dtype=wp.vec3, device=self.device)

    @property
    def args(self) -> list:
        """``count, index, mgrad, cap``: the launch arguments of kernels that loop over the lists."""
        return [self.count, self.index, self.mgrad, self.capacity]

    def build(
        self, grid: CellGrid, x: wp.array, mass: wp.array, n: int, H: float, kind: int, rho: wp.array,
        v: wp.array | None = None,
    ) -> None:
        """Fill the lists of particles sorted by ``grid`` and write their fluid density into rho
        (growing the lists if a particle has more neighbours than they hold). Given the
        velocities v, also the fluid part of the velocity divergence into ``divergence`` (what
        DFSPH's divergence warm start needs, without a pass of its own)."""
        while True:
            launch_gather(
                _build_lists,
                n,
                [x, mass, grid.info, H, kind, self.capacity, self.count, self.index, self.mgrad,
                 rho, self.grad_sum, self.grad_sq, self.total, x if v is None else v, int(v is not None),
                 self.divergence],
                self.device,
            )
            # the build needs a slot for the particle itself as well
            most = int(self.total.numpy()[:n].max()) + 1 if n else 0
            if most <= self.capacity:
                return
            self._allocate(int(1.25 * most) + 1)
