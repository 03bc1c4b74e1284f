"""Per-step fluid neighbour lists, built together with the fluid density and the
gradient sums that DFSPH's alpha factor needs (one pass over the 27 cells).

For particle i the list holds, for each fluid neighbour j != i within the support H,
the index j and ``m_j grad W_ij`` (precomputed once per step so that solver
iterations only stream the list instead of recomputing it), the gradient stored as
three component planes ``gx, gy, gz`` (not vec3s) so that the loops over a list are
plain float sums the compiler vectorises (see embrun.launch.flags; with vec3s it
cannot). Lists have a fixed stride ``capacity``, a little above the neighbour count of
the rest lattice; when a particle has more, the lists grow and are rebuilt, so
no neighbour is ever dropped.

Kernels take the lists as six plain parameters ``count, index, gx, gy, gz, cap``, declared
once as the group :class:`~embrun.sph.kernel_params.NeighbourLists` (``lists.count``, ...;
launch values ``FluidNeighbours.args``): the entries of particle i are
``i * cap .. i * cap + count[i]``.
Per-particle vec3 arrays that the loops gather from (velocities, positions) are read
through flat float views (``vf[3 j + k]``, ``SPHSolverBase.vf``) for the same reason.
Plain array parameters (declared as a parameter group, :mod:`embrun.param_groups`), not
a struct, and ``while`` loops over a running offset rather than ``range``: Warp
specialises contiguous top-level arrays to constant strides, not arrays inside structs,
and its ``range`` iterator adds work per entry.

On the CPU with the cubic spline the build runs native inner loops instead of
``_build_lists`` (the same lists: :mod:`embrun.sph.native_lists`); the particle itself is
then never written to its list, so its slot is free (the capacity keeps it all the same).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.launch.flags import REASSOCIATE
from embrun.neighbors import CellGrid, GridInfo, cell_coord, nonneg, support_row_range
from embrun.param_groups import flatten_groups
from embrun.sph import native_lists
from embrun.sph.boundary import BOUNDARY_PRESSURE_WEIGHT
from embrun.sph.kernel_params import ListPlanes, ListSums, NeighbourLists
from embrun.sph.kernels import kernel_w, kernel_w_dwr
from embrun.sph.native_lists import build_cubic_lists

wp.set_module_options({"cpu_compiler_flags": REASSOCIATE})


@wp.func
def vec3_at(f: wp.array(dtype=float), i: int) -> wp.vec3:
    """Element i of a vec3 array read through its flat float view f."""
    k = nonneg(3 * i)
    return wp.vec3(f[k], f[k + 1], f[k + 2])


@wp.func
@flatten_groups
def list_sum_pressure(
    lists: NeighbourLists, kappa: wp.array(dtype=float), gb: wp.array(dtype=wp.vec3), i: int
) -> wp.vec3:
    """Symmetric SPH pressure gradient with kappa = p / rho^2 (acceleration = -result):
    sum_j m_j (kappa_i + kappa_j) grad W_ij, plus the boundary mirroring kappa_i (Akinci 2012)."""
    ki = kappa[i]
    ax = wp.float32(0.0)
    ay = wp.float32(0.0)
    az = wp.float32(0.0)
    p = nonneg(i * lists.cap)
    end = p + lists.count[i]
    while p < end:
        w = ki + kappa[nonneg(lists.index[p])]
        ax += w * lists.gx[p]
        ay += w * lists.gy[p]
        az += w * lists.gz[p]
        p += 1
    return wp.vec3(ax, ay, az) + BOUNDARY_PRESSURE_WEIGHT * ki * gb[i]


@wp.func
@flatten_groups
def list_sum_divergence(
    lists: NeighbourLists, vf: wp.array(dtype=float), gb: wp.array(dtype=wp.vec3), i: int
) -> float:
    """Continuity equation: Drho_i/Dt = sum_j m_j (v_i - v_j) . grad W_ij + gb_i . v_i
    (boundary at rest); vf is the flat float view of the velocities."""
    vi = vec3_at(vf, i)
    s = wp.float32(0.0)
    p = nonneg(i * lists.cap)
    end = p + lists.count[i]
    while p < end:
        j = nonneg(3 * lists.index[p])
        s += lists.gx[p] * (vi[0] - vf[j]) + lists.gy[p] * (vi[1] - vf[j + 1]) + lists.gz[p] * (vi[2] - vf[j + 2])
        p += 1
    return s + wp.dot(gb[i], vi)


@wp.kernel
@flatten_groups
def _build_lists(
    start: int,
    x: wp.array(dtype=wp.vec3),
    mass: wp.array(dtype=float),
    grid: GridInfo,
    H: float,
    kind: int,
    capacity: int,
    lists: ListPlanes,
    sums: ListSums,
    vf: wp.array(dtype=float),
    with_divergence: int,
    divergence: wp.array(dtype=float),
):
    # Two passes over particle i's slots. 1: every candidate of the 9 rows of cells is written
    # to the next free slot and the slot is kept only if it is within the support, without a
    # branch (a miss is overwritten by the next candidate: faster than branching on the hit,
    # results bitwise equal). 2: the hits (i itself among them) are compacted and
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
            lists.index[wp.min(base + hits, last)] = j
            hits += wp.where(wp.dot(xij, xij) < H2, 1, 0)
            j += 1
    d = mi * kernel_w(0.0, H, kind)  # density summation, self term
    gs = wp.vec3(0.0)
    sq = wp.float32(0.0)
    div = wp.float32(0.0)
    vi = wp.vec3(0.0)
    if with_divergence != 0:
        vi = vec3_at(vf, i)
    p = base
    end = base + wp.min(hits, capacity)
    q = base
    while p < end:
        j = nonneg(lists.index[p])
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
                div += wp.dot(mg, vi - vec3_at(vf, j))
            lists.index[q] = j
            lists.gx[q] = mg[0]
            lists.gy[q] = mg[1]
            lists.gz[q] = mg[2]
            q += 1
        p += 1
    lists.count[i] = q - base
    sums.total[i] = hits - 1  # fluid neighbours without i (all of them, even past the capacity)
    sums.rho[i] = d
    sums.grad_sum[i] = gs
    sums.grad_sq[i] = sq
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
        #: the native build's SIMD candidate scan where the CPU has AVX-512 (False: its scalar loop)
        self.simd = True
        #: False: Warp's own kernel on the CPU as well (the reference of the native build)
        self.native = True

    def _allocate(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.index = wp.zeros(self.num * self.capacity, dtype=wp.int32, device=self.device)
        size = self.num * self.capacity
        #: m_j grad W_ij, one plane per component
        self.gx = wp.zeros(size, dtype=float, device=self.device)
        self.gy = wp.zeros(size, dtype=float, device=self.device)
        self.gz = wp.zeros(size, dtype=float, device=self.device)

    @property
    def args(self) -> list:
        """``count, index, gx, gy, gz, cap``: the launch arguments of kernels that loop over the lists."""
        return NeighbourLists.pack(count=self.count, index=self.index, gx=self.gx, gy=self.gy, gz=self.gz,
                                   cap=self.capacity)

    def build_args(self, rho: wp.array) -> list:
        """The build's launch arguments ``capacity``, :class:`ListPlanes`, :class:`ListSums`
        (the density into ``rho``)."""
        planes = ListPlanes.pack(count=self.count, index=self.index, gx=self.gx, gy=self.gy, gz=self.gz)
        sums = ListSums.pack(rho=rho, grad_sum=self.grad_sum, grad_sq=self.grad_sq, total=self.total)
        return [self.capacity, *planes, *sums]

    def mass_gradients(self) -> np.ndarray:
        """m_j grad W_ij as an (num, capacity, 3) array (for inspection and tests)."""
        planes = [g.numpy().reshape(self.num, self.capacity) for g in (self.gx, self.gy, self.gz)]
        return np.stack(planes, axis=-1)

    def build(
        self, grid: CellGrid, x: wp.array, mass: wp.array, n: int, H: float, kind: int, rho: wp.array,
        vf: wp.array | None = None,
    ) -> None:
        """Fill the lists of particles sorted by ``grid`` and write their fluid density into rho
        (growing the lists if a particle has more neighbours than they hold). Given the
        velocities' flat float view vf, also the fluid part of the velocity divergence into ``divergence`` (what
        DFSPH's divergence warm start needs, without a pass of its own; without vf it is undefined).
        On the CPU with the cubic spline, the native loops of :mod:`embrun.sph.native_lists`."""
        native = self.native and native_lists.applies(self.device, kind)
        xf = x.view(float).flatten() if native else None  # the native loops read x as flat floats
        while True:
            out = self.build_args(rho)
            if native:  # the same lists, native inner loops (see embrun.sph.native_lists)
                launch(build_cubic_lists, n,
                              [x, xf, xf if vf is None else vf, mass, grid.info, H, *out, self.divergence,
                               int(self.simd)], self.device, gather=True)
            else:
                launch(_build_lists, n,
                              [x, mass, grid.info, H, kind, *out, self.divergence if vf is None else vf,
                               int(vf is not None), self.divergence], self.device, gather=True)
            # the build needs a slot for the particle itself as well
            most = int(self.total.numpy()[:n].max()) + 1 if n else 0
            if most <= self.capacity:
                return
            self._allocate(int(1.25 * most) + 1)
