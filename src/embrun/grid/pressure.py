"""Pressure projection: matrix-free Poisson solve with MGPCG (McAdams et al. 2010).

Unknown: P = (dt / rho) p on fluid cells. With u_new = u - grad P, requiring
div u_new = 0 gives, per fluid cell i (scaled by h^2),

    sum_{open faces to j} (P_i - P_j) = -h^2 div u        (solid faces: Neumann, no term)

Free surface, ghost fluid method (Gibou et al. 2002; Enright et al. 2003): for an
air neighbour j the interface lies at theta = phi_i / (phi_i - phi_j) of the way,
the ghost pressure is P_j = P_i (1 - 1/theta), so the term becomes P_i / theta
(second-order accurate surface position; theta clamped at THETA_MIN). Coarse multigrid
levels use theta = 1.

Solve: conjugate gradients with a geometric multigrid V-cycle preconditioner
(red-black Gauss-Seidel smoother: red then black cells before the coarse-grid
correction, black then red after it, so that the V-cycle is a symmetric operator as CG
needs; damped Jacobi sweeps on the coarsest level; trilinear prolongation P and
restriction R = P^T / 2;
a coarse cell is air if any child is air, else fluid if any child is fluid, else
solid), or a Jacobi preconditioner. Stops at ||r||_2 <= tol ||b||_2. All scalars
stay on the device; the only host read per iteration is the convergence check.
All kernels of the iteration run over lists of the unknowns of each level (the fluid
cells, :class:`embrun.grid.active.ActiveList`); the entries off the list stay zero.

:class:`PressureSolver` holds the scratch of the solve for one grid layout (the multigrid
levels, the CG vectors) and the last pressure (the next solve's warm start); the grid it
builds the operator from and projects is given to each call.
"""

from __future__ import annotations

import warp as wp

from embrun.grid.active import ActiveList
from embrun.grid.mac import (
    AIR,
    FLUID,
    SOLID,
    Grid,
    MACGrid,
    cell_at,
    cell_divergence,
    cell_flag,
    face_dims,
    face_exists,
    flat,
    inside,
    make_grid,
    node_at,
    unflat,
    unit,
)
from embrun.grid.reduce import Reducer
from embrun.launch import launch
from embrun.neighbors import nonneg

#: smallest interface fraction theta (bounds the ghost-fluid diagonal to 1/THETA_MIN): the
#: surface is put at least half a cell from a liquid cell's centre. Clamped much lower, the
#: sparse splash cells (holding particles but with a positive kernel level set, so forced to
#: phi = -0.01 h, see embrun.grid.levelset) got theta ~0.01 towards the air: a hundredfold
#: face weight that took the whole divergence of the cell through one face, a few surface
#: faces much faster than any particle, and those set the CFL step (more steps, a worse
#: surge front, a tank that never comes to rest)
THETA_MIN = wp.constant(0.5)
#: red-black Gauss-Seidel sweeps (a red and a black half-sweep each) before and after the
#: coarse-grid correction (chosen against damped Jacobi sweeps in benchmarks/flip.py)
SMOOTH_SWEEPS = 2
#: damped Jacobi weight and sweeps (even) on the coarsest level: as many as keep the MGPCG
#: iterations at their least (far fewer raise them, more cost time without lowering them)
SMOOTH_OMEGA = 0.8
COARSEST_SWEEPS = 24
#: stop coarsening at this many cells along the longest axis
COARSEST_DIM = 16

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
    active: wp.array(dtype=wp.int32),
):
    """Diagonal and fluid-neighbour bit mask (bit 2a + side) of the 7-point operator;
    active = 1 on the cells with unknowns (fluid with an open face)."""
    t = wp.tid() + start
    dsum = wp.float32(0.0)
    mask = wp.int32(0)
    if flags[t] == FLUID:
        c = cell_at(g, t)
        for a in range(3):
            e = unit(a)
            for side in range(2):
                n = c - e
                if side == 1:
                    n = c + e
                # the face to n is solid iff n is (the cell itself is fluid): one flag read
                fn = cell_flag(flags, g, n)
                if fn == FLUID:
                    dsum += 1.0
                    mask = mask | (1 << (2 * a + side))
                elif fn != SOLID:
                    if ghost != 0:
                        dsum += 1.0 / ghost_theta(phi[t], neighbor_phi(phi, g, n))
                    else:
                        dsum += 1.0
    diag[t] = dsum
    nbr[t] = mask
    active[t] = wp.where(dsum > 0.0, 1, 0)


@wp.func
def stencil_sum(x: wp.array(dtype=float), nbr: wp.array(dtype=wp.int32), strides: wp.vec3i, t: int) -> float:
    """Sum of x over the fluid neighbours of cell t (neighbour of axis a: t -+ strides[a]).
    Branch-free: every neighbour is read (its index clamped into the array) and selected
    by its mask bit (faster than a branch per neighbour)."""
    m = nbr[t]
    last = x.shape[0] - 1
    s = wp.float32(0.0)
    for a in range(3):
        lo = x[nonneg(t - strides[a])]
        hi = x[wp.min(t + strides[a], last)]
        s += wp.where((m >> (2 * a)) & 1 != 0, lo, 0.0) + wp.where((m >> (2 * a + 1)) & 1 != 0, hi, 0.0)
    return s


@wp.kernel
def _apply(
    start: int,
    ids: wp.array(dtype=wp.int32),
    x: wp.array(dtype=float),
    diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32),
    strides: wp.vec3i,
    out: wp.array(dtype=float),
):
    t = nonneg(ids[wp.tid() + start])
    out[t] = diag[t] * x[t] - stencil_sum(x, nbr, strides, t)


@wp.kernel
def _residual(
    start: int,
    ids: wp.array(dtype=wp.int32),
    x: wp.array(dtype=float),
    b: wp.array(dtype=float),
    diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32),
    strides: wp.vec3i,
    out: wp.array(dtype=float),
):
    t = nonneg(ids[wp.tid() + start])
    out[t] = b[t] - (diag[t] * x[t] - stencil_sum(x, nbr, strides, t))


@wp.func
def jacobi_update(
    x: wp.array(dtype=float),
    b: wp.array(dtype=float),
    diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32),
    strides: wp.vec3i,
    omega: float,
    t: int,
) -> float:
    """Damped Jacobi x + omega D^-1 (b - A x) at an unknown t."""
    dg = diag[t]
    return x[t] + omega * (b[t] - (dg * x[t] - stencil_sum(x, nbr, strides, t))) / dg


@wp.func
def gauss_seidel_update(
    x: wp.array(dtype=float), b: wp.array(dtype=float), diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32), strides: wp.vec3i, t: int
) -> float:
    """Gauss-Seidel x_t = (b_t + sum of x over the fluid neighbours) / D_t."""
    return (b[t] + stencil_sum(x, nbr, strides, t)) / diag[t]


@wp.kernel
def _gauss_seidel(
    start: int,
    ids: wp.array(dtype=wp.int32),
    x: wp.array(dtype=float),
    b: wp.array(dtype=float),
    diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32),
    strides: wp.vec3i,
):
    """A Gauss-Seidel half-sweep in place over the cells of one colour: their neighbours
    are all of the other colour, so every thread reads only values no thread writes."""
    t = nonneg(ids[wp.tid() + start])
    x[t] = gauss_seidel_update(x, b, diag, nbr, strides, t)


@wp.kernel
def _red_mask(start: int, ids: wp.array(dtype=wp.int32), dims: wp.vec3i, red: wp.array(dtype=wp.int32)):
    """red = 1 on the unknowns with an even i + j + k."""
    k = wp.tid() + start
    c = unflat(ids[k], dims)
    red[k] = 1 - (c[0] + c[1] + c[2]) % 2


@wp.kernel
def _partition_colours(
    start: int,
    ids: wp.array(dtype=wp.int32),
    red: wp.array(dtype=wp.int32),
    scan: wp.array(dtype=wp.int32),
    num_red: int,
    out: wp.array(dtype=wp.int32),
):
    """The unknowns ordered red first, then black, each colour in increasing order (scan:
    the inclusive scan of red)."""
    k = wp.tid() + start
    if red[k] != 0:
        out[scan[k] - 1] = ids[k]
    else:
        out[num_red + k - scan[k]] = ids[k]


@wp.kernel
def _jacobi_sweeps(
    ids: wp.array(dtype=wp.int32),
    count: int,
    x: wp.array(dtype=float),
    b: wp.array(dtype=float),
    diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32),
    strides: wp.vec3i,
    omega: float,
    sweeps: int,
    tmp: wp.array(dtype=float),
):
    """``sweeps`` (even) damped Jacobi sweeps from x = 0 in one thread: the coarsest level,
    a few hundred cells at most, where a launch per sweep would cost more than the sweep."""
    for k in range(count):
        t = ids[k]
        x[t] = 0.0
    for _ in range(sweeps // 2):
        for k in range(count):
            t = ids[k]
            tmp[t] = jacobi_update(x, b, diag, nbr, strides, omega, t)
        for k in range(count):
            t = ids[k]
            x[t] = jacobi_update(tmp, b, diag, nbr, strides, omega, t)


@wp.kernel
def _diagonal_solve(
    start: int, ids: wp.array(dtype=wp.int32), r: wp.array(dtype=float), diag: wp.array(dtype=float),
    z: wp.array(dtype=float)
):
    """z = D^-1 r on the unknowns ids: the Jacobi preconditioner, and a Gauss-Seidel
    half-sweep from z = 0 (the smoother's first, red one)."""
    t = nonneg(ids[wp.tid() + start])
    z[t] = r[t] / diag[t]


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
    # fine offset o = f - 2c + 1 in 0..3: weights 1/4, 3/4, 3/4, 1/4 (transpose of trilinear)
    return wp.where(o == 0 or o == 3, 0.25, 0.75)


@wp.kernel
def _restrict(
    start: int,
    ids: wp.array(dtype=wp.int32),
    r: wp.array(dtype=float),
    fd: wp.vec3i,
    cd: wp.vec3i,
    bc: wp.array(dtype=float),
):
    """b_coarse = (1/2) P^T r: the h^2-scaled residual seen on the 2h grid (r is zero off
    the fine unknowns), summed row by row over the 4 x 4 x 4 fine cells."""
    t = nonneg(ids[wp.tid() + start])
    f0 = 2 * unflat(t, cd) - wp.vec3i(1)
    s = wp.float32(0.0)
    for dk in range(4):
        z = f0[2] + dk
        if z >= 0 and z < fd[2]:
            sz = wp.float32(0.0)
            for dj in range(4):
                y = f0[1] + dj
                if y >= 0 and y < fd[1]:
                    row = fd[0] * (y + fd[1] * z)
                    sy = wp.float32(0.0)
                    for di in range(4):
                        xx = f0[0] + di
                        if xx >= 0 and xx < fd[0]:
                            sy += restrict_weight(di) * r[row + xx]
                    sz += restrict_weight(dj) * sy
            s += restrict_weight(dk) * sz
    bc[t] = 0.5 * s


@wp.func
def _prolong_side(f: int, n: int, stride: int) -> wp.vec2f:
    """(weight, index offset) of the second coarse cell along one axis for fine index f:
    1/4 from the coarse neighbour on f's side of its parent, none beyond the grid."""
    o = wp.where(f % 2 == 0, -1, 1)
    c = f // 2 + o
    r = wp.vec2f(0.0, 0.0)
    if c >= 0 and c < n:
        r = wp.vec2f(0.25, float(o * stride))
    return r


@wp.kernel
def _prolong_add(
    start: int,
    ids: wp.array(dtype=wp.int32),
    xc: wp.array(dtype=float),
    cd: wp.vec3i,
    fd: wp.vec3i,
    x: wp.array(dtype=float),
):
    """x_fine += P x_coarse (trilinear: 3/4 from the parent, 1/4 from the next coarse cell)."""
    t = nonneg(ids[wp.tid() + start])
    f = unflat(t, fd)
    b = flat(wp.vec3i(f[0] // 2, f[1] // 2, f[2] // 2), cd)
    px = _prolong_side(f[0], cd[0], 1)
    py = _prolong_side(f[1], cd[1], cd[0])
    pz = _prolong_side(f[2], cd[2], cd[0] * cd[1])
    ox = int(px[1])
    oy = int(py[1])
    oz = int(pz[1])
    lo = 0.75 * (0.75 * xc[b] + px[0] * xc[b + ox]) + py[0] * (0.75 * xc[b + oy] + px[0] * xc[b + oy + ox])
    b = b + oz
    hi = 0.75 * (0.75 * xc[b] + px[0] * xc[b + ox]) + py[0] * (0.75 * xc[b + oy] + px[0] * xc[b + oy + ox])
    x[t] = x[t] + 0.75 * lo + pz[0] * hi


@wp.kernel
def _update_x_r(
    start: int,
    ids: wp.array(dtype=wp.int32),
    x: wp.array(dtype=float),
    r: wp.array(dtype=float),
    d: wp.array(dtype=float),
    q: wp.array(dtype=float),
    s: wp.array(dtype=wp.float64),
):
    t = nonneg(ids[wp.tid() + start])
    alpha = wp.float32(0.0)
    if s[_DQ] != wp.float64(0.0):
        alpha = float(s[_RZ] / s[_DQ])
    x[t] = x[t] + alpha * d[t]
    r[t] = r[t] - alpha * q[t]


@wp.kernel
def _update_d(
    start: int, ids: wp.array(dtype=wp.int32), d: wp.array(dtype=float), z: wp.array(dtype=float),
    s: wp.array(dtype=wp.float64)
):
    t = nonneg(ids[wp.tid() + start])
    beta = wp.float32(0.0)
    if s[_RZ] != wp.float64(0.0):
        beta = float(s[_RZ_NEW] / s[_RZ])
    d[t] = z[t] + beta * d[t]


@wp.kernel
def _shift_rz(s: wp.array(dtype=wp.float64)):
    s[_RZ] = s[_RZ_NEW]


@wp.kernel
def _zero_at(start: int, ids: wp.array(dtype=wp.int32), a: wp.array(dtype=float), b: wp.array(dtype=float),
             c: wp.array(dtype=float)):
    t = nonneg(ids[wp.tid() + start])
    a[t] = 0.0
    b[t] = 0.0
    c[t] = 0.0


@wp.kernel
def _scaled_copy(
    start: int, ids: wp.array(dtype=wp.int32), a: wp.array(dtype=float), factor: float, out: wp.array(dtype=float)
):
    t = nonneg(ids[wp.tid() + start])
    out[t] = factor * a[t]


@wp.kernel
def _density_rhs(
    start: int,
    ids: wp.array(dtype=wp.int32),
    cell_start: wp.array(dtype=wp.int32),
    cell_end: wp.array(dtype=wp.int32),
    diag: wp.array(dtype=float),
    nbr: wp.array(dtype=wp.int32),
    inv_n0: float,
    h2: float,
    b: wp.array(dtype=float),
):
    """b = h^2 (n / n0 - 1): the over-full (or missing) share of a cell's particles; cells
    at the free surface (an air neighbour: a diagonal above the count of fluid neighbours)
    are partly filled by nature, there only the over-full share counts."""
    t = nonneg(ids[wp.tid() + start])
    e = float(cell_end[t] - cell_start[t]) * inv_n0 - 1.0
    m = nbr[t]
    fluid = wp.float32(0.0)
    for k in range(6):
        fluid += float((m >> k) & 1)
    if diag[t] > fluid + 0.5:
        e = wp.max(e, 0.0)
    b[t] = h2 * e


@wp.kernel
def _rhs(
    start: int,
    ids: wp.array(dtype=wp.int32),
    u: wp.array(dtype=float),
    v: wp.array(dtype=float),
    w: wp.array(dtype=float),
    g: Grid,
    b: wp.array(dtype=float),
):
    """b = -h^2 div u on the unknowns."""
    t = nonneg(ids[wp.tid() + start])
    b[t] = -g.h * g.h * cell_divergence(u, v, w, g, cell_at(g, t))


@wp.func
def _project_face(
    u: wp.array(dtype=float),
    p: wp.array(dtype=float),
    flags: wp.array(dtype=wp.int32),
    phi: wp.array(dtype=float),
    g: Grid,
    axis: int,
    f: wp.vec3i,
    scale: float,
):
    """u -= scale grad P on a face next to fluid, with the ghost-fluid pressure on the air side."""
    if not face_exists(g, axis, f):
        return
    lo = f - unit(axis)
    fl = cell_flag(flags, g, lo)
    fr = cell_flag(flags, g, f)
    if fl == SOLID or fr == SOLID or (fl != FLUID and fr != FLUID):  # a solid face, or none next to fluid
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
    t = flat(f, face_dims(g, axis))
    u[t] = u[t] - scale * (pr - pl) / g.h


@wp.kernel
def _project(
    start: int,
    ids: wp.array(dtype=wp.int32),
    u: wp.array(dtype=float),
    v: wp.array(dtype=float),
    w: wp.array(dtype=float),
    p: wp.array(dtype=float),
    flags: wp.array(dtype=wp.int32),
    phi: wp.array(dtype=float),
    g: Grid,
    scale: float,
):
    f = node_at(g, ids[wp.tid() + start])
    _project_face(u, p, flags, phi, g, 0, f, scale)
    _project_face(v, p, flags, phi, g, 1, f, scale)
    _project_face(w, p, flags, phi, g, 2, f, scale)


class _Level:
    def __init__(self, dims, walls: int, device: str) -> None:
        self.dims = tuple(int(d) for d in dims)
        self.vdims = wp.vec3i(*self.dims)
        self.strides = wp.vec3i(1, self.dims[0], self.dims[0] * self.dims[1])
        self.n = self.dims[0] * self.dims[1] * self.dims[2]
        self.info = make_grid((0.0, 0.0, 0.0), 1.0, self.dims, walls)
        z = wp.zeros
        self.flags = z(self.n, dtype=wp.int32, device=device)
        self.diag = z(self.n, dtype=float, device=device)
        self.nbr = z(self.n, dtype=wp.int32, device=device)
        self.x = z(self.n, dtype=float, device=device)
        self.tmp = z(self.n, dtype=float, device=device)
        self.b = z(self.n, dtype=float, device=device)
        self.r = z(self.n, dtype=float, device=device)
        self.mask = z(self.n, dtype=wp.int32, device=device)
        self.tmp_ids = z(self.n, dtype=wp.int32, device=device)
        #: the unknowns: cells with diag > 0
        self.active = ActiveList(self.n, device)
        #: the unknowns red first, then black (the smoother's colours; views in ``colours``)
        self.coloured = z(self.n, dtype=wp.int32, device=device)
        #: (red, black) cell lists, views of ``coloured``
        self.colours: tuple[wp.array, wp.array] = (self.coloured[:0], self.coloured[:0])

    def colour(self) -> None:
        """Order the unknowns by colour into :attr:`coloured` (after ``active`` is built)."""
        ids, count, dev = self.active.indices, self.active.count, self.active.device
        num_red = 0
        if count > 0:
            launch(_red_mask, count, [ids, self.vdims, self.mask], dev, gather=True)
            wp.utils.array_scan(self.mask[:count], self.tmp_ids[:count], inclusive=True)
            num_red = int(self.tmp_ids[count - 1 : count].numpy()[0])
            launch(_partition_colours, count, [ids, self.mask, self.tmp_ids, num_red, self.coloured], dev, gather=True)
        self.colours = (self.coloured[:num_red], self.coloured[num_red:count])

    def clear_unknowns(self, extra: wp.array) -> None:
        """Zero x, r and ``extra`` on the unknowns (before they change): every kernel writes
        only there, so x and r stay zero off the unknowns, as restriction (r) and
        prolongation (the coarse x) read them, without a pass over the whole level.
        ``extra``: on the finest level the solver's pressure (zero off the unknowns for the
        next warm start), on the others the scratch vector."""
        count = self.active.count
        if count > 0:
            launch(_zero_at, count, [self.active.indices, self.x, self.r, extra], self.active.device, gather=True)


class PressureSolver:
    """MGPCG (or Jacobi-PCG) pressure projection on grids of ``grid``'s layout; no allocation
    per solve. :attr:`pressure` holds the last solution, :attr:`previous` the last
    projection's (the warm start of the next)."""

    def __init__(
        self, grid: MACGrid, preconditioner: str = "multigrid", tolerance: float = 1e-3, max_iterations: int = 500
    ) -> None:
        if preconditioner not in ("multigrid", "jacobi"):
            raise ValueError(f"unknown preconditioner '{preconditioner}'; allowed: multigrid, jacobi")
        self.layout = grid.layout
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
        #: P of the last projection (the warm start of the next)
        self.previous = z(n, dtype=float, device=dev)
        self.r = z(n, dtype=float, device=dev)
        self.d = z(n, dtype=float, device=dev)
        self.q = z(n, dtype=float, device=dev)
        self.b = z(n, dtype=float, device=dev)
        self.reducer = Reducer(n, 8, dev)
        self.iterations = 0
        self.residual = 0.0

    # -- operator --------------------------------------------------------------
    def build(self, grid: MACGrid) -> None:
        """Build the operator (all levels) from the flags and liquid level set of ``grid``."""
        grid.check_layout(self.layout, "PressureSolver")
        g = grid
        lv0 = self.levels[0]
        wp.copy(lv0.flags, g.flags)
        launch(
            _build_operator, lv0.n, [lv0.flags, g.phi, g.info, 1, lv0.diag, lv0.nbr, lv0.mask], self.device, gather=True
        )
        for fine, coarse in zip(self.levels[:-1], self.levels[1:], strict=True):
            launch(_coarsen_flags, coarse.n, [fine.flags, fine.vdims, coarse.vdims, coarse.flags], self.device,
                   gather=True)
            inputs = [coarse.flags, g.phi, coarse.info, 0, coarse.diag, coarse.nbr, coarse.mask]
            launch(_build_operator, coarse.n, inputs, self.device, gather=True)
        for k, lv in enumerate(self.levels):
            # the pressure too: it stays zero off the unknowns for the next warm start
            lv.clear_unknowns(self.pressure if k == 0 else lv.tmp)
            lv.active.build(lv.mask, lv.n)
        for lv in self.levels[:-1]:  # the coarsest level is smoothed by Jacobi
            lv.colour()

    def _launch(self, kernel, lv: _Level, inputs: list) -> None:
        """Launch a kernel over the unknowns of one level."""
        launch(kernel, lv.active.count, [lv.active.indices, *inputs], self.device, gather=True)

    def apply(self, x: wp.array, out: wp.array) -> None:
        lv = self.levels[0]
        self._launch(_apply, lv, [x, lv.diag, lv.nbr, lv.strides, out])

    # -- preconditioners -------------------------------------------------------
    def _half_sweep(self, lv: _Level, b: wp.array, red: bool, from_zero: bool = False) -> None:
        ids = lv.colours[0 if red else 1]
        count = len(ids)
        if from_zero:
            launch(_diagonal_solve, count, [ids, b, lv.diag, lv.x], self.device, gather=True)
        else:
            launch(_gauss_seidel, count, [ids, lv.x, b, lv.diag, lv.nbr, lv.strides], self.device, gather=True)

    def _smooth(self, lv: _Level, b: wp.array, sweeps: int, pre: bool) -> None:
        """Red-black Gauss-Seidel: red then black before the coarse correction (from x = 0),
        black then red after it (the adjoint: the V-cycle stays symmetric)."""
        for k in range(sweeps):
            if pre:
                self._half_sweep(lv, b, red=True, from_zero=k == 0)
                self._half_sweep(lv, b, red=False)
            else:
                self._half_sweep(lv, b, red=False)
                self._half_sweep(lv, b, red=True)

    def _vcycle(self, k: int, b: wp.array) -> None:
        lv = self.levels[k]
        if k == len(self.levels) - 1:
            inputs = [lv.active.indices, lv.active.count, lv.x, b, lv.diag, lv.nbr, lv.strides, SMOOTH_OMEGA,
                      COARSEST_SWEEPS, lv.tmp]
            launch(_jacobi_sweeps, 1, inputs, self.device)
            return
        self._smooth(lv, b, SMOOTH_SWEEPS, pre=True)
        coarse = self.levels[k + 1]
        red, dev = lv.colours[0], self.device
        # the pre-smoothing ends with a black half-sweep, which solves the black cells'
        # equations: their residual is zero, and only the red cells' is computed (lv.r stays
        # zero on the black ones from clear_unknowns on)
        launch(_residual, len(red), [red, lv.x, b, lv.diag, lv.nbr, lv.strides, lv.r], dev, gather=True)
        self._launch(_restrict, coarse, [lv.r, lv.vdims, coarse.vdims, coarse.b])
        self._vcycle(k + 1, coarse.b)
        # the post-smoothing begins with a black half-sweep, which overwrites the black cells
        # (a Gauss-Seidel update does not read the cell's own value): the coarse correction
        # goes into the red cells only (half the residual and prolongation work)
        launch(_prolong_add, len(red), [red, coarse.x, coarse.vdims, lv.vdims, lv.x], dev, gather=True)
        self._smooth(lv, b, SMOOTH_SWEEPS, pre=False)

    def _precondition(self, r: wp.array) -> wp.array:
        lv = self.levels[0]
        if self.preconditioner == "multigrid":
            self._vcycle(0, r)
        else:
            self._launch(_diagonal_solve, lv, [r, lv.diag, lv.x])
        return lv.x

    # -- solve -----------------------------------------------------------------
    def _dot(self, a: wp.array, b: wp.array, slot: int) -> None:
        act = self.levels[0].active
        self.reducer.dot(a, b, act.count, slot, act.indices)

    def solve(self, b: wp.array, grid: MACGrid | None = None, guess: wp.array | None = None,
              guess_scale: float = 1.0, tolerance: float | None = None,
              max_iterations: int | None = None) -> tuple[int, float]:
        """Solve A P = b on the unknowns into :attr:`pressure`, from zero or from
        ``guess_scale * guess``; returns (iterations, relative residual ||r|| / ||b||).
        The operator is built from ``grid`` first; ``grid`` None reuses the operator of the
        last :meth:`build`. Tolerance and iteration limit default to the solver's."""
        tol = self.tolerance if tolerance is None else float(tolerance)
        max_it = self.max_iterations if max_iterations is None else int(max_iterations)
        if grid is not None:
            self.build(grid)
        lv0 = self.levels[0]
        n = lv0.active.count
        dev, red = self.device, self.reducer
        # vectors are read on the unknowns only (stencils are masked), except the pressure,
        # which is zero elsewhere (see _Level.clear_unknowns)
        x = self.pressure
        self.iterations, self.residual = 0, 0.0
        if n == 0:
            return 0, 0.0
        self._dot(b, b, _BB)
        bnorm = red.read(_BB) ** 0.5
        if guess is None or bnorm == 0.0:
            self._launch(_scaled_copy, lv0, [b, 0.0, x])  # x = 0 on the unknowns
            if bnorm == 0.0:
                return 0, 0.0
            self._launch(_scaled_copy, lv0, [b, 1.0, self.r])
        else:
            self._launch(_scaled_copy, lv0, [guess, float(guess_scale), x])
            self._launch(_residual, lv0, [x, b, lv0.diag, lv0.nbr, lv0.strides, self.r])
            self._dot(self.r, self.r, _RR)
            rel = red.read(_RR) ** 0.5 / bnorm
            if rel <= tol:
                self.residual = rel
                return 0, rel
        z = self._precondition(self.r)
        self._launch(_scaled_copy, lv0, [z, 1.0, self.d])
        self._dot(self.r, z, _RZ)
        it, rel = 0, 1.0
        while it < max_it:
            self.apply(self.d, self.q)
            self._dot(self.d, self.q, _DQ)
            self._launch(_update_x_r, lv0, [x, self.r, self.d, self.q, red.scalars])
            it += 1
            self._dot(self.r, self.r, _RR)
            rel = red.read(_RR) ** 0.5 / bnorm  # the convergence check: the one host read
            if rel <= tol:
                break
            z = self._precondition(self.r)
            self._dot(self.r, z, _RZ_NEW)
            self._launch(_update_d, lv0, [self.d, z, red.scalars])
            launch(_shift_rz, 1, [red.scalars], dev)
        self.iterations, self.residual = it, rel
        return it, rel

    def density_potential(
        self, grid: MACGrid, cell_start: wp.array, cell_end: wp.array, particles_per_cell: int, tolerance: float,
        max_iterations: int
    ) -> tuple[int, float]:
        """Solve A Phi = h^2 (n / n0 - 1) into :attr:`pressure` (the operator as last built,
        from ``grid``; only the over-full share at the free surface), n the particles of a
        cell (the ranges of a CellGrid on the grid's cells) and n0 the seeding count: -grad
        Phi is the particle displacement whose divergence takes the cells back to n0 (see
        :mod:`embrun.grid.density`)."""
        lv0 = self.levels[0]
        h2 = grid.h * grid.h
        inputs = [cell_start, cell_end, lv0.diag, lv0.nbr, 1.0 / float(particles_per_cell), h2, self.b]
        self._launch(_density_rhs, lv0, inputs)
        return self.solve(self.b, tolerance=tolerance, max_iterations=max_iterations)

    def subtract_gradient(self, grid: MACGrid, potential: wp.array, scale: float, out=None, nodes=None) -> None:
        """out -= scale grad potential on the faces of ``nodes`` next to fluid in ``grid``
        (ghost fluid at the surface, solid faces untouched); ``out`` three face arrays
        (default the grid velocity), ``nodes`` all nodes when None."""
        g = grid
        nodes = nodes or g.all_nodes
        out = out or g.vel
        inputs = [nodes.indices, *out, potential, g.flags, g.phi, g.info, float(scale)]
        launch(_project, nodes.count, inputs, self.device, gather=True)

    def project(self, grid: MACGrid, nodes=None, warm_scale: float | None = None,
                build: bool = True) -> tuple[int, float]:
        """Make the velocity of ``grid`` divergence-free on its fluid cells (velocities set,
        BCs applied); the faces updated are those of ``nodes`` (all grid nodes when None),
        which must hold every face next to a fluid cell.

        ``warm_scale``: start CG from the last projection's P times this factor (the ratio
        of the time steps, as P = dt p / rho), where that cell is fluid again. The liquid
        changes little in one step, so the start residual is small and the same tolerance
        takes fewer iterations. None: start from zero. ``build=False``: the operator of
        the last :meth:`build` (the same grid's flags and level set).
        """
        g = grid
        if build:
            self.build(g)
        else:
            g.check_layout(self.layout, "PressureSolver")
        lv0 = self.levels[0]
        self._launch(_rhs, lv0, [*g.vel, g.info, self.b])
        guess = self.previous if warm_scale is not None else None
        result = self.solve(self.b, guess=guess, guess_scale=warm_scale or 1.0)
        wp.copy(self.previous, self.pressure)
        self.subtract_gradient(g, self.pressure, 1.0, nodes=nodes)
        return result
