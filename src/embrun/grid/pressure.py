"""Pressure projection: matrix-free Poisson solve with MGPCG (McAdams et al. 2010).

Unknown: P = (dt / rho) p on fluid cells. With u_new = u - grad P, requiring
div u_new = 0 gives, per fluid cell i (scaled by h^2),

    sum_{open faces to j} (P_i - P_j) = -h^2 div u        (solid faces: Neumann, no term)

Free surface, ghost fluid method (Gibou et al. 2002; Enright et al. 2003): for an
air neighbour j the interface lies at theta = phi_i / (phi_i - phi_j) of the way,
the ghost pressure is P_j = P_i (1 - 1/theta), so the term becomes P_i / theta
(second-order accurate surface position). Coarse multigrid levels use theta = 1.

Solve: conjugate gradients with a geometric multigrid V-cycle preconditioner
(damped Jacobi smoother, trilinear prolongation P and restriction R = P^T / 2;
a coarse cell is air if any child is air, else fluid if any child is fluid, else
solid), or a Jacobi preconditioner. Stops at ||r||_2 <= tol ||b||_2. All scalars
stay on the device; the only host read per iteration is the convergence check.
"""

from __future__ import annotations

import warp as wp

from embrun.backend import launch_gather
from embrun.grid.mac import (
    AIR,
    FLUID,
    SOLID,
    Grid,
    MACGrid,
    cell_flag,
    face_dims,
    face_solid,
    flat,
    inside,
    unflat,
    unit,
)
from embrun.grid.reduce import Reducer

#: smallest interface fraction theta (bounds the ghost-fluid diagonal to 1/THETA_MIN)
THETA_MIN = wp.constant(0.01)
#: damped Jacobi weight of the multigrid smoother
SMOOTH_OMEGA = 0.8
SMOOTH_SWEEPS = 2
COARSEST_SWEEPS = 24
#: stop coarsening at this many cells along the longest axis
COARSEST_DIM = 8

# device scalar slots
_RZ, _DQ, _RZ_NEW, _RR, _BB = 0, 1, 2, 3, 4


@wp.func
def ghost_theta(phi_in: float, phi_out: float) -> float:
    """Fraction of the fluid-air cell distance that lies inside the liquid."""
    den = phi_in - phi_out
    th = wp.float32(1.0)
    if den < 0.0:
        th = phi_in / den
    return wp.clamp(th, THETA_MIN, 1.0)


@wp.func
def neighbor_phi(phi: wp.array(dtype=float), g: Grid, c: wp.vec3i) -> float:
    """Liquid level set at a cell; beyond an open grid boundary the liquid ends at the face."""
    if inside(c, g.dims):
        return phi[flat(c, g.dims)]
    return 0.5 * g.h


@wp.kernel
def _build_operator(
    start: int,
    flags: wp.array(dtype=wp.int32),
    phi: wp.array(dtype=float),
    g: Grid,
    ghost: int,
    diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32),
):
    """Diagonal and fluid-neighbour bit mask (bit 2a + side) of the 7-point operator."""
    t = wp.tid() + start
    c = unflat(t, g.dims)
    dsum = wp.float32(0.0)
    mask = wp.int32(0)
    if flags[t] == FLUID:
        for a in range(3):
            e = unit(a)
            for side in range(2):
                n = c - e
                f = c
                if side == 1:
                    n = c + e
                    f = c + e
                if not face_solid(flags, g, a, f):
                    if cell_flag(flags, g, n) == FLUID:
                        dsum += 1.0
                        mask = mask | (1 << (2 * a + side))
                    elif ghost != 0:
                        dsum += 1.0 / ghost_theta(phi[t], neighbor_phi(phi, g, n))
                    else:
                        dsum += 1.0
    diag[t] = dsum
    nbr[t] = mask


@wp.func
def stencil_sum(x: wp.array(dtype=float), nbr: wp.array(dtype=wp.int32), d: wp.vec3i, t: int, c: wp.vec3i) -> float:
    """Sum of x over the fluid neighbours of cell t."""
    m = nbr[t]
    s = wp.float32(0.0)
    if m != 0:
        for a in range(3):
            e = unit(a)
            if (m >> (2 * a)) & 1 != 0:
                s += x[flat(c - e, d)]
            if (m >> (2 * a + 1)) & 1 != 0:
                s += x[flat(c + e, d)]
    return s


@wp.kernel
def _apply(
    start: int,
    x: wp.array(dtype=float),
    diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32),
    d: wp.vec3i,
    out: wp.array(dtype=float),
):
    t = wp.tid() + start
    out[t] = diag[t] * x[t] - stencil_sum(x, nbr, d, t, unflat(t, d))


@wp.kernel
def _residual(
    start: int,
    x: wp.array(dtype=float),
    b: wp.array(dtype=float),
    diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32),
    d: wp.vec3i,
    out: wp.array(dtype=float),
):
    t = wp.tid() + start
    out[t] = b[t] - (diag[t] * x[t] - stencil_sum(x, nbr, d, t, unflat(t, d)))


@wp.kernel
def _jacobi(
    start: int,
    x: wp.array(dtype=float),
    b: wp.array(dtype=float),
    diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32),
    d: wp.vec3i,
    omega: float,
    out: wp.array(dtype=float),
):
    """Damped Jacobi sweep x <- x + omega D^-1 (b - A x); zero off the fluid."""
    t = wp.tid() + start
    dg = diag[t]
    if dg > 0.0:
        ax = dg * x[t] - stencil_sum(x, nbr, d, t, unflat(t, d))
        out[t] = x[t] + omega * (b[t] - ax) / dg
    else:
        out[t] = 0.0


@wp.kernel
def _jacobi_precondition(start: int, r: wp.array(dtype=float), diag: wp.array(dtype=float), z: wp.array(dtype=float)):
    t = wp.tid() + start
    dg = diag[t]
    z[t] = wp.where(dg > 0.0, r[t] / dg, 0.0)


@wp.kernel
def _coarsen_flags(
    start: int, fine: wp.array(dtype=wp.int32), fd: wp.vec3i, cd: wp.vec3i, coarse: wp.array(dtype=wp.int32)
):
    t = wp.tid() + start
    c = unflat(t, cd)
    any_air = wp.int32(0)
    any_fluid = wp.int32(0)
    for dk in range(2):
        for dj in range(2):
            for di in range(2):
                f = 2 * c + wp.vec3i(di, dj, dk)
                if inside(f, fd):
                    fl = fine[flat(f, fd)]
                    if fl == AIR:
                        any_air = 1
                    elif fl == FLUID:
                        any_fluid = 1
    out = SOLID
    if any_air != 0:
        out = AIR
    elif any_fluid != 0:
        out = FLUID
    coarse[t] = out


@wp.func
def restrict_weight(o: int) -> float:
    # fine offset o = f - 2c in -1..2: weights 1/4, 3/4, 3/4, 1/4 (transpose of trilinear)
    return wp.where(o == -1 or o == 2, 0.25, 0.75)


@wp.kernel
def _restrict(
    start: int,
    r: wp.array(dtype=float),
    fd: wp.vec3i,
    cflags: wp.array(dtype=wp.int32),
    cd: wp.vec3i,
    bc: wp.array(dtype=float),
):
    """b_coarse = (1/2) P^T r: the h^2-scaled residual seen on the 2h grid."""
    t = wp.tid() + start
    if cflags[t] != FLUID:
        bc[t] = 0.0
        return
    c = unflat(t, cd)
    s = wp.float32(0.0)
    for dk in range(-1, 3):
        for dj in range(-1, 3):
            for di in range(-1, 3):
                f = 2 * c + wp.vec3i(di, dj, dk)
                if inside(f, fd):
                    s += restrict_weight(di) * restrict_weight(dj) * restrict_weight(dk) * r[flat(f, fd)]
    bc[t] = 0.5 * s


@wp.kernel
def _prolong_add(
    start: int,
    xc: wp.array(dtype=float),
    cd: wp.vec3i,
    fdiag: wp.array(dtype=float),
    fd: wp.vec3i,
    x: wp.array(dtype=float),
):
    """x_fine += P x_coarse (trilinear: 3/4 from the parent, 1/4 from the next coarse cell)."""
    t = wp.tid() + start
    if fdiag[t] <= 0.0:
        return
    f = unflat(t, fd)
    p = wp.vec3i(f[0] // 2, f[1] // 2, f[2] // 2)
    o = wp.vec3i(wp.where(f[0] % 2 == 0, -1, 1), wp.where(f[1] % 2 == 0, -1, 1), wp.where(f[2] % 2 == 0, -1, 1))
    s = wp.float32(0.0)
    for dk in range(2):
        for dj in range(2):
            for di in range(2):
                c = p + wp.vec3i(di * o[0], dj * o[1], dk * o[2])
                if inside(c, cd):
                    w = wp.where(di == 0, 0.75, 0.25) * wp.where(dj == 0, 0.75, 0.25) * wp.where(dk == 0, 0.75, 0.25)
                    s += w * xc[flat(c, cd)]
    x[t] = x[t] + s


@wp.kernel
def _update_x_r(
    start: int,
    x: wp.array(dtype=float),
    r: wp.array(dtype=float),
    d: wp.array(dtype=float),
    q: wp.array(dtype=float),
    s: wp.array(dtype=wp.float64),
):
    t = wp.tid() + start
    alpha = wp.float32(0.0)
    if s[_DQ] != wp.float64(0.0):
        alpha = float(s[_RZ] / s[_DQ])
    x[t] = x[t] + alpha * d[t]
    r[t] = r[t] - alpha * q[t]


@wp.kernel
def _update_d(start: int, d: wp.array(dtype=float), z: wp.array(dtype=float), s: wp.array(dtype=wp.float64)):
    t = wp.tid() + start
    beta = wp.float32(0.0)
    if s[_RZ] != wp.float64(0.0):
        beta = float(s[_RZ_NEW] / s[_RZ])
    d[t] = z[t] + beta * d[t]


@wp.kernel
def _shift_rz(s: wp.array(dtype=wp.float64)):
    s[_RZ] = s[_RZ_NEW]


@wp.kernel
def _scale(start: int, a: wp.array(dtype=float), factor: float):
    t = wp.tid() + start
    a[t] = a[t] * factor


@wp.kernel
def _project(
    start: int,
    u: wp.array(dtype=float),
    p: wp.array(dtype=float),
    flags: wp.array(dtype=wp.int32),
    phi: wp.array(dtype=float),
    g: Grid,
    axis: int,
):
    """u -= grad P on faces next to fluid, with ghost-fluid pressures on the air side."""
    t = wp.tid() + start
    f = unflat(t, face_dims(g, axis))
    if face_solid(flags, g, axis, f):
        return
    lo = f - unit(axis)
    fl = cell_flag(flags, g, lo)
    fr = cell_flag(flags, g, f)
    if fl != FLUID and fr != FLUID:
        return
    pl = wp.float32(0.0)
    pr = wp.float32(0.0)
    if fl == FLUID:
        pl = p[flat(lo, g.dims)]
    if fr == FLUID:
        pr = p[flat(f, g.dims)]
    if fl != FLUID:
        pl = pr * (1.0 - 1.0 / ghost_theta(phi[flat(f, g.dims)], neighbor_phi(phi, g, lo)))
    if fr != FLUID:
        pr = pl * (1.0 - 1.0 / ghost_theta(phi[flat(lo, g.dims)], neighbor_phi(phi, g, f)))
    u[t] = u[t] - (pr - pl) / g.h


class _Level:
    def __init__(self, dims, walls: int, device: str) -> None:
        self.dims = tuple(int(d) for d in dims)
        self.vdims = wp.vec3i(*self.dims)
        self.n = self.dims[0] * self.dims[1] * self.dims[2]
        g = Grid()
        g.origin = wp.vec3(0.0)
        g.h = 1.0
        g.dims = self.vdims
        g.walls = walls
        self.info = g
        z = wp.zeros
        self.flags = z(self.n, dtype=wp.int32, device=device)
        self.diag = z(self.n, dtype=float, device=device)
        self.nbr = z(self.n, dtype=wp.int32, device=device)
        self.x = z(self.n, dtype=float, device=device)
        self.tmp = z(self.n, dtype=float, device=device)
        self.b = z(self.n, dtype=float, device=device)
        self.r = z(self.n, dtype=float, device=device)


class PressureSolver:
    """MGPCG (or Jacobi-PCG) pressure projection on one MAC grid; no allocation per solve."""

    def __init__(
        self, grid: MACGrid, preconditioner: str = "multigrid", tolerance: float = 1e-3, max_iterations: int = 500
    ) -> None:
        if preconditioner not in ("multigrid", "jacobi"):
            raise ValueError(f"unknown preconditioner '{preconditioner}'; allowed: multigrid, jacobi")
        self.grid = grid
        self.device = grid.device
        self.preconditioner = preconditioner
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        n = grid.num_cells
        dev = self.device
        walls = grid.info.walls
        # level 0 shares the grid's flags; its x holds the preconditioned vector z
        self.levels = [_Level(grid.dims, walls, dev)]
        if preconditioner == "multigrid":
            dims = grid.dims
            while max(dims) > COARSEST_DIM:
                dims = tuple((d + 1) // 2 for d in dims)
                self.levels.append(_Level(dims, walls, dev))
        z = wp.zeros
        self.pressure = z(n, dtype=float, device=dev)
        self.r = z(n, dtype=float, device=dev)
        self.d = z(n, dtype=float, device=dev)
        self.q = z(n, dtype=float, device=dev)
        self.b = z(n, dtype=float, device=dev)
        self.reducer = Reducer(n, 8, dev)
        self.iterations = 0
        self.residual = 0.0

    # -- operator --------------------------------------------------------------
    def _build(self) -> None:
        g = self.grid
        lv0 = self.levels[0]
        wp.copy(lv0.flags, g.flags)
        launch_gather(_build_operator, lv0.n, [lv0.flags, g.phi, g.info, 1, lv0.diag, lv0.nbr], self.device)
        for fine, coarse in zip(self.levels[:-1], self.levels[1:], strict=True):
            launch_gather(_coarsen_flags, coarse.n, [fine.flags, fine.vdims, coarse.vdims, coarse.flags], self.device)
            launch_gather(
                _build_operator, coarse.n, [coarse.flags, g.phi, coarse.info, 0, coarse.diag, coarse.nbr], self.device
            )

    def apply(self, x: wp.array, out: wp.array) -> None:
        lv = self.levels[0]
        launch_gather(_apply, lv.n, [x, lv.diag, lv.nbr, lv.vdims, out], self.device)

    # -- preconditioners -------------------------------------------------------
    def _smooth(self, lv: _Level, b: wp.array, sweeps: int) -> None:
        for _ in range(sweeps):
            launch_gather(_jacobi, lv.n, [lv.x, b, lv.diag, lv.nbr, lv.vdims, SMOOTH_OMEGA, lv.tmp], self.device)
            lv.x, lv.tmp = lv.tmp, lv.x

    def _vcycle(self, k: int, b: wp.array) -> None:
        lv = self.levels[k]
        lv.x.zero_()
        if k == len(self.levels) - 1:
            self._smooth(lv, b, COARSEST_SWEEPS)
            return
        self._smooth(lv, b, SMOOTH_SWEEPS)
        coarse = self.levels[k + 1]
        launch_gather(_residual, lv.n, [lv.x, b, lv.diag, lv.nbr, lv.vdims, lv.r], self.device)
        launch_gather(_restrict, coarse.n, [lv.r, lv.vdims, coarse.flags, coarse.vdims, coarse.b], self.device)
        self._vcycle(k + 1, coarse.b)
        launch_gather(_prolong_add, lv.n, [coarse.x, coarse.vdims, lv.diag, lv.vdims, lv.x], self.device)
        self._smooth(lv, b, SMOOTH_SWEEPS)

    def _precondition(self, r: wp.array) -> wp.array:
        lv = self.levels[0]
        if self.preconditioner == "multigrid":
            self._vcycle(0, r)
        else:
            launch_gather(_jacobi_precondition, lv.n, [r, lv.diag, lv.x], self.device)
        return lv.x

    # -- solve -----------------------------------------------------------------
    def solve(self, b: wp.array) -> tuple[int, float]:
        """Solve A P = b into :attr:`pressure` (zero start); returns (iterations, relative residual)."""
        n = self.grid.num_cells
        dev, red = self.device, self.reducer
        self._build()
        x = self.pressure
        x.zero_()
        wp.copy(self.r, b)
        red.dot(b, b, n, _BB)
        bnorm = red.read(_BB) ** 0.5
        if bnorm == 0.0:
            self.iterations, self.residual = 0, 0.0
            return 0, 0.0
        z = self._precondition(self.r)
        wp.copy(self.d, z)
        red.dot(self.r, z, n, _RZ)
        it, rel = 0, 1.0
        while it < self.max_iterations:
            self.apply(self.d, self.q)
            red.dot(self.d, self.q, n, _DQ)
            launch_gather(_update_x_r, n, [x, self.r, self.d, self.q, red.scalars], dev)
            it += 1
            red.dot(self.r, self.r, n, _RR)
            rel = red.read(_RR) ** 0.5 / bnorm  # the convergence check: the one host read
            if rel <= self.tolerance:
                break
            z = self._precondition(self.r)
            red.dot(self.r, z, n, _RZ_NEW)
            launch_gather(_update_d, n, [self.d, z, red.scalars], dev)
            wp.launch(_shift_rz, dim=1, inputs=[red.scalars], device=dev)
        self.iterations, self.residual = it, rel
        return it, rel

    def project(self) -> tuple[int, float]:
        """Make the grid velocity divergence-free on the fluid cells (velocities set, BCs applied)."""
        g = self.grid
        g.divergence(self.b)
        launch_gather(_scale, g.num_cells, [self.b, -g.h * g.h], self.device)
        result = self.solve(self.b)
        for a in range(3):
            launch_gather(_project, g.face_counts[a], [g.vel[a], self.pressure, g.flags, g.phi, g.info, a], self.device)
        return result
