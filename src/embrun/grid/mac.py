"""MAC (staggered) grid: face velocities u, v, w, cell-centred pressure, cell flags.

Layout (flat arrays, x fastest): cell ``(i, j, k)`` has index ``i + nx * (j + ny * k)``,
the same order as :class:`embrun.neighbors.CellGrid`. The face array of axis ``a``
has ``n_a + 1`` entries along ``a``; face ``(i, j, k)`` of axis ``a`` lies between
cell ``(i, j, k) - e_a`` and cell ``(i, j, k)``, at ``origin + h * (ijk + 0.5 - 0.5 e_a)``.

Cell flags: AIR, FLUID, SOLID. A face is *solid* when either neighbouring cell
is solid or it lies on the grid boundary of a walled domain; its normal velocity
is the solid's (static solids: 0, free slip).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.neighbors import nonneg

AIR = wp.constant(0)
FLUID = wp.constant(1)
SOLID = wp.constant(2)


@wp.struct
class Grid:
    origin: wp.vec3
    h: float
    dims: wp.vec3i
    #: 1 when the grid boundary is a solid wall, 0 when it is open (air)
    walls: int
    #: multiply-shift divisors (see :func:`divisor`) of the cell grid by its xy slice and x row,
    #: and of the node grid likewise (0: divide)
    cell_mz: wp.uint64
    cell_my: wp.uint64
    node_mz: wp.uint64
    node_my: wp.uint64


#: the shift of the multiply-shift division
DIVISION_SHIFT = wp.constant(48)


def divisor(d: int, largest: int) -> int:
    """m = ceil(2^48 / d), so that t // d == (t m) >> 48 for every 0 <= t <= largest, or 0
    where that is not guaranteed (the kernels then divide). With e = m d - 2^48 (0 <= e < d),
    t m / 2^48 = t / d + t e / (d 2^48), which keeps the floor of t / d while t e < 2^48:
    guaranteed by largest * d < 2^48. t m stays within 64 bits while t / d < 2^16."""
    s = int(DIVISION_SHIFT)
    if d <= 0 or largest >= 2**31 or (largest + 1) * d >= 2**s or largest // d >= 2 ** (64 - s) - 1:
        return 0
    return -(-(2**s) // d)


def make_grid(origin, h: float, dims, walls: bool | int) -> Grid:
    """The Grid struct of a grid of ``dims`` cells, with its division constants."""
    g = Grid()
    g.origin = wp.vec3(*[float(o) for o in origin])
    g.h = float(h)
    nx, ny, nz = (int(d) for d in dims)
    g.dims = wp.vec3i(nx, ny, nz)
    g.walls = int(walls)
    cells, nodes = nx * ny * nz, (nx + 1) * (ny + 1) * (nz + 1)
    g.cell_mz, g.cell_my = divisor(nx * ny, cells - 1), divisor(nx, nx * ny - 1)
    g.node_mz, g.node_my = divisor((nx + 1) * (ny + 1), nodes - 1), divisor(nx + 1, (nx + 1) * (ny + 1) - 1)
    if 0 in (g.cell_mz, g.cell_my, g.node_mz, g.node_my):
        g.cell_mz = g.cell_my = g.node_mz = g.node_my = 0
    return g


@wp.func
def unit(axis: int) -> wp.vec3i:
    if axis == 0:
        return wp.vec3i(1, 0, 0)
    if axis == 1:
        return wp.vec3i(0, 1, 0)
    return wp.vec3i(0, 0, 1)


@wp.func
def face_dims(g: Grid, axis: int) -> wp.vec3i:
    return g.dims + unit(axis)


@wp.func
def flat(c: wp.vec3i, d: wp.vec3i) -> int:
    """Flat index of c (inside d) in an x-fastest array of dims d; in a form the compiler
    knows to be non-negative (see :func:`embrun.neighbors.nonneg`)."""
    return nonneg(c[0] + d[0] * (c[1] + d[1] * c[2]))


@wp.func
def unflat(t: int, d: wp.vec3i) -> wp.vec3i:
    return wp.vec3i(t % d[0], (t // d[0]) % d[1], t // (d[0] * d[1]))


@wp.func
def _unflat_by(t: int, d: wp.vec3i, mz: wp.uint64, my: wp.uint64) -> wp.vec3i:
    # unflat with the divisions as multiply-shifts (Granlund & Montgomery 1994): z = t // (nx ny)
    # then y = r // nx on the remainder; cheaper than unflat's signed (Python-style) divisions
    if mz == wp.uint64(0):
        return unflat(t, d)
    shift = wp.uint64(DIVISION_SHIFT)
    z = int((wp.uint64(t) * mz) >> shift)
    r = t - z * (d[0] * d[1])
    y = int((wp.uint64(r) * my) >> shift)
    return wp.vec3i(r - y * d[0], y, z)


@wp.func
def inside(c: wp.vec3i, d: wp.vec3i) -> bool:
    return c[0] >= 0 and c[1] >= 0 and c[2] >= 0 and c[0] < d[0] and c[1] < d[1] and c[2] < d[2]


@wp.func
def cell_center(g: Grid, c: wp.vec3i) -> wp.vec3:
    return g.origin + g.h * wp.vec3(float(c[0]) + 0.5, float(c[1]) + 0.5, float(c[2]) + 0.5)


@wp.func
def face_offset(axis: int) -> wp.vec3:
    """Position of face (0,0,0) of ``axis`` in cell units."""
    e = unit(axis)
    return wp.vec3(0.5 - 0.5 * float(e[0]), 0.5 - 0.5 * float(e[1]), 0.5 - 0.5 * float(e[2]))


@wp.func
def face_position(g: Grid, axis: int, f: wp.vec3i) -> wp.vec3:
    return g.origin + g.h * (wp.vec3(float(f[0]), float(f[1]), float(f[2])) + face_offset(axis))


@wp.func
def cell_flag(flags: wp.array(dtype=wp.int32), g: Grid, c: wp.vec3i) -> int:
    """Flag of cell ``c``; outside the grid: SOLID with walls, AIR without."""
    if inside(c, g.dims):
        return flags[flat(c, g.dims)]
    if g.walls != 0:
        return SOLID
    return AIR


@wp.func
def face_solid(flags: wp.array(dtype=wp.int32), g: Grid, axis: int, f: wp.vec3i) -> bool:
    lo = cell_flag(flags, g, f - unit(axis))
    hi = cell_flag(flags, g, f)
    return lo == SOLID or hi == SOLID


@wp.func
def trilinear(
    a: wp.array(dtype=float), base: int, sx: int, sy: int, sz: int, fx: float, fy: float, fz: float
) -> float:
    """Trilinear blend of the 2 x 2 x 2 values of ``a`` from flat index ``base`` (strides sx, sy, sz).

    Each blend as a + f (b - a), one subtraction and one multiply-add, rather than
    ``wp.lerp``'s a (1 - f) + b f: a shorter dependency chain on the FLIP grid-to-particle
    pass, which is bound by that chain's latency."""
    base = nonneg(base)
    sx = nonneg(sx)
    sy = nonneg(sy)
    sz = nonneg(sz)
    a0 = a[base]
    a1 = a[base + sy]
    a2 = a[base + sz]
    a3 = a[base + sy + sz]
    c00 = a0 + fx * (a[base + sx] - a0)
    c10 = a1 + fx * (a[base + sy + sx] - a1)
    c01 = a2 + fx * (a[base + sz + sx] - a2)
    c11 = a3 + fx * (a[base + sy + sz + sx] - a3)
    e0 = c00 + fy * (c10 - c00)
    e1 = c01 + fy * (c11 - c01)
    return e0 + fz * (e1 - e0)


@wp.func
def stencil_corner(s: wp.vec3, d: wp.vec3i) -> wp.vec3i:
    """Lower corner of the 2x2x2 trilinear stencil at grid coordinate s (clamped into d).
    Truncation, not floor: the two differ only for s < 0, which the clamp takes to 0 either
    way (a floor's rounding is on the G2P pass's critical path)."""
    return wp.vec3i(wp.clamp(int(s[0]), 0, wp.max(d[0] - 2, 0)),
                    wp.clamp(int(s[1]), 0, wp.max(d[1] - 2, 0)),
                    wp.clamp(int(s[2]), 0, wp.max(d[2] - 2, 0)))


@wp.func
def stencil_fractions(s: wp.vec3, c0: wp.vec3i) -> wp.vec3:
    """Trilinear fractions of s within the stencil at c0, clamped to [0, 1]."""
    return wp.vec3(wp.clamp(s[0] - float(c0[0]), 0.0, 1.0),
                   wp.clamp(s[1] - float(c0[1]), 0.0, 1.0),
                   wp.clamp(s[2] - float(c0[2]), 0.0, 1.0))


@wp.func
def face_stencil(g: Grid, axis: int, x: wp.vec3):
    """The trilinear stencil of the face field of ``axis`` at ``x`` (clamped to the grid):
    the flat index of its lower corner, the face array's dims and the fractions."""
    d = face_dims(g, axis)
    s = (x - g.origin) * (1.0 / g.h) - face_offset(axis)
    c0 = stencil_corner(s, d)
    return flat(c0, d), d, stencil_fractions(s, c0)


@wp.func
def sample_face(u: wp.array(dtype=float), g: Grid, axis: int, x: wp.vec3) -> float:
    """Trilinear interpolation of the face field of ``axis`` at ``x`` (clamped to the grid)."""
    base, d, f = face_stencil(g, axis, x)
    return trilinear(u, base, 1, d[0], d[0] * d[1], f[0], f[1], f[2])


@wp.func
def sample_faces3(
    a: wp.array(dtype=float), b: wp.array(dtype=float), c: wp.array(dtype=float), g: Grid, axis: int, x: wp.vec3
) -> wp.vec3:
    """Three face fields of ``axis`` sampled at ``x`` through one stencil (G2P reads the
    new and the old velocity and the density shift at the same point)."""
    base, d, f = face_stencil(g, axis, x)
    sy = d[0]
    sz = d[0] * d[1]
    return wp.vec3(trilinear(a, base, 1, sy, sz, f[0], f[1], f[2]), trilinear(b, base, 1, sy, sz, f[0], f[1], f[2]),
                   trilinear(c, base, 1, sy, sz, f[0], f[1], f[2]))


@wp.func
def sample_face_gradient(u: wp.array(dtype=float), g: Grid, axis: int, x: wp.vec3) -> wp.vec3:
    """sum_f u_f grad w_f(x) for the trilinear weights (APIC affine row, Jiang et al. 2015)."""
    d = face_dims(g, axis)
    s = (x - g.origin) * (1.0 / g.h) - face_offset(axis)
    c0 = stencil_corner(s, d)
    f = stencil_fractions(s, c0)
    i0, j0, k0 = c0[0], c0[1], c0[2]
    fx, fy, fz = f[0], f[1], f[2]
    r = wp.vec3(0.0)
    for dk in range(2):
        wz = wp.where(dk == 0, 1.0 - fz, fz)
        gz = wp.where(dk == 0, -1.0, 1.0)
        for dj in range(2):
            wy = wp.where(dj == 0, 1.0 - fy, fy)
            gy = wp.where(dj == 0, -1.0, 1.0)
            for di in range(2):
                wx = wp.where(di == 0, 1.0 - fx, fx)
                gx = wp.where(di == 0, -1.0, 1.0)
                val = u[flat(wp.vec3i(i0 + di, j0 + dj, k0 + dk), d)]
                r += val * wp.vec3(gx * wy * wz, wx * gy * wz, wx * wy * gz)
    return r / g.h


@wp.func
def sample_velocity(
    u: wp.array(dtype=float), v: wp.array(dtype=float), w: wp.array(dtype=float), g: Grid, x: wp.vec3
) -> wp.vec3:
    return wp.vec3(sample_face(u, g, 0, x), sample_face(v, g, 1, x), sample_face(w, g, 2, x))


@wp.func
def sample_cell(a: wp.array(dtype=float), g: Grid, x: wp.vec3) -> float:
    """Trilinear interpolation of a cell-centred field at ``x`` (clamped to the grid)."""
    d = g.dims
    s = (x - g.origin) * (1.0 / g.h) - wp.vec3(0.5)
    c0 = stencil_corner(s, d)
    f = stencil_fractions(s, c0)
    # a single cell along an axis: stride 0 (both samples the same cell)
    sx = wp.where(d[0] > 1, 1, 0)
    sy = wp.where(d[1] > 1, d[0], 0)
    sz = wp.where(d[2] > 1, d[0] * d[1], 0)
    return trilinear(a, flat(c0, d), sx, sy, sz, f[0], f[1], f[2])


# --------------------------------------------------------------------------- kernels


@wp.func
def node_dims(g: Grid) -> wp.vec3i:
    """Grid nodes: one per cell plus one layer on the high sides; node (i, j, k) owns cell
    (i, j, k) and the faces (i, j, k) of the three axes, where they exist."""
    return g.dims + wp.vec3i(1)


@wp.func
def node_at(g: Grid, t: int) -> wp.vec3i:
    """Node of flat index t: ``unflat(t, node_dims(g))`` without divisions."""
    return _unflat_by(t, node_dims(g), g.node_mz, g.node_my)


@wp.func
def cell_at(g: Grid, t: int) -> wp.vec3i:
    """Cell of flat index t: ``unflat(t, g.dims)`` without divisions."""
    return _unflat_by(t, g.dims, g.cell_mz, g.cell_my)


@wp.func
def face_exists(g: Grid, axis: int, f: wp.vec3i) -> bool:
    return inside(f, face_dims(g, axis))


@wp.func
def wall_sides(flags: wp.array(dtype=wp.int32), g: Grid, axis: int, f: wp.vec3i) -> float:
    """Number of solid faces beside face ``f`` across the other two axes: the walls its
    tangential velocity slides along (a floor under a u face, say)."""
    n = wp.float32(0.0)
    for b in range(3):
        if b != axis:
            e = unit(b)
            if face_solid(flags, g, axis, f - e):
                n += 1.0
            if face_solid(flags, g, axis, f + e):
                n += 1.0
    return n


@wp.func
def solid_face_velocity(
    flags: wp.array(dtype=wp.int32), solid_vel: wp.array(dtype=wp.vec3), g: Grid, axis: int, f: wp.vec3i
) -> float:
    """Normal velocity of a solid face: the ``axis`` component of the velocity of the solid
    cell beside it (the lower one first; 0 for the domain walls outside the grid)."""
    lo = f - unit(axis)
    u = wp.float32(0.0)
    if inside(lo, g.dims) and flags[flat(lo, g.dims)] == SOLID:
        u = solid_vel[flat(lo, g.dims)][axis]
    elif inside(f, g.dims) and flags[flat(f, g.dims)] == SOLID:
        u = solid_vel[flat(f, g.dims)][axis]
    return u


@wp.func
def face_forces(
    u: wp.array(dtype=float),
    flags: wp.array(dtype=wp.int32),
    solid_vel: wp.array(dtype=wp.vec3),
    g: Grid,
    axis: int,
    f: wp.vec3i,
    accel: float,
    friction: float,
):
    """Body force, then the solid boundary: the solid's normal velocity on solid faces (0 for
    static solids), and wall friction on the faces beside a wall (implicit; see
    :meth:`MACGrid.apply_forces`)."""
    if face_exists(g, axis, f):
        t = flat(f, face_dims(g, axis))
        if face_solid(flags, g, axis, f):
            u[t] = solid_face_velocity(flags, solid_vel, g, axis, f)
        elif friction > 0.0:
            u[t] = (u[t] + accel) / (1.0 + friction * wall_sides(flags, g, axis, f))
        else:
            u[t] = u[t] + accel


@wp.kernel
def apply_forces(
    start: int,
    ids: wp.array(dtype=wp.int32),
    u: wp.array(dtype=float),
    v: wp.array(dtype=float),
    w: wp.array(dtype=float),
    flags: wp.array(dtype=wp.int32),
    solid_vel: wp.array(dtype=wp.vec3),
    g: Grid,
    accel: wp.vec3,
    friction: float,
):
    f = node_at(g, ids[wp.tid() + start])
    face_forces(u, flags, solid_vel, g, 0, f, accel[0], friction)
    face_forces(v, flags, solid_vel, g, 1, f, accel[1], friction)
    face_forces(w, flags, solid_vel, g, 2, f, accel[2], friction)


@wp.func
def cell_divergence(
    u: wp.array(dtype=float), v: wp.array(dtype=float), w: wp.array(dtype=float), g: Grid, c: wp.vec3i
) -> float:
    """Discrete divergence (1/h) sum of the face differences of cell c."""
    du = u[flat(c + unit(0), face_dims(g, 0))] - u[flat(c, face_dims(g, 0))]
    dv = v[flat(c + unit(1), face_dims(g, 1))] - v[flat(c, face_dims(g, 1))]
    dw = w[flat(c + unit(2), face_dims(g, 2))] - w[flat(c, face_dims(g, 2))]
    return (du + dv + dw) / g.h


@wp.kernel
def divergence(
    start: int,
    u: wp.array(dtype=float),
    v: wp.array(dtype=float),
    w: wp.array(dtype=float),
    flags: wp.array(dtype=wp.int32),
    g: Grid,
    out: wp.array(dtype=float),
):
    """Divergence on fluid cells, 0 elsewhere."""
    t = wp.tid() + start
    if flags[t] != FLUID:
        out[t] = 0.0
        return
    out[t] = cell_divergence(u, v, w, g, cell_at(g, t))


@wp.func
def liquid_face_speed(u: wp.array(dtype=float), flags: wp.array(dtype=wp.int32), g: Grid, axis: int, f: wp.vec3i):
    """|u| on face f of ``axis`` where it exists and borders a fluid cell, else 0."""
    if not face_exists(g, axis, f):
        return 0.0
    if cell_flag(flags, g, f) != FLUID and cell_flag(flags, g, f - unit(axis)) != FLUID:
        return 0.0
    return wp.abs(u[flat(f, face_dims(g, axis))])


@wp.kernel
def max_face_speed_partial(
    start: int,
    ids: wp.array(dtype=wp.int32),
    u: wp.array(dtype=float),
    v: wp.array(dtype=float),
    w: wp.array(dtype=float),
    flags: wp.array(dtype=wp.int32),
    g: Grid,
    chunk: int,
    n: int,
    partial: wp.array(dtype=wp.float64),
):
    """Largest |(u, v, w)| of the liquid faces owned by a node, over a block of ``chunk``
    nodes of ``ids`` (the faces of one node: as mantaflow's MAC getMaxAbs); NaN propagates."""
    blk = wp.tid() + start
    s = wp.float64(0.0)
    for k in range(blk * chunk, wp.min(n, blk * chunk + chunk)):
        f = node_at(g, ids[k])
        vel = wp.vec3(
            liquid_face_speed(u, flags, g, 0, f), liquid_face_speed(v, flags, g, 1, f),
            liquid_face_speed(w, flags, g, 2, f),
        )
        m = wp.float64(wp.length(vel))
        if m > s or m != m:
            s = m
    partial[blk] = s


class NodeList:
    """Indices of the grid nodes a kernel runs over (all of them, or the liquid's band)."""

    def __init__(self, indices: wp.array, count: int | None = None) -> None:
        self.indices = indices
        self.count = len(indices) if count is None else int(count)


class MACGrid:
    """The arrays of one MAC grid: velocities (and their pre-force copies), flags, level sets."""

    def __init__(self, origin, h: float, dims, walls: bool, device: str) -> None:
        self.device = device
        self.h = float(h)
        self.dims = tuple(int(d) for d in dims)
        self.origin = tuple(float(o) for o in origin)
        nx, ny, nz = self.dims
        self.num_cells = nx * ny * nz
        self.info = make_grid(self.origin, self.h, self.dims, walls)
        self.face_counts = tuple(
            (nx + (a == 0)) * (ny + (a == 1)) * (nz + (a == 2)) for a in range(3)
        )
        self.node_dims = (nx + 1, ny + 1, nz + 1)
        self.num_nodes = (nx + 1) * (ny + 1) * (nz + 1)
        #: every node, for callers without a band (tests, one-off projections)
        self.all_nodes = NodeList(wp.array(np.arange(self.num_nodes, dtype=np.int32), device=device))
        z = wp.zeros
        self.vel = [z(n, dtype=float, device=device) for n in self.face_counts]
        #: velocities right after particle-to-grid (FLIP's "old" grid velocity)
        self.vel_old = [z(n, dtype=float, device=device) for n in self.face_counts]
        self.flags = z(self.num_cells, dtype=wp.int32, device=device)
        #: liquid level set on cell centres (negative inside the liquid)
        self.phi = z(self.num_cells, dtype=float, device=device)
        #: solid level set on cell centres (negative inside solids)
        self.solid_phi = z(self.num_cells, dtype=float, device=device)
        #: velocity of the solid in a cell (moving obstacles; 0 for static solids)
        self.solid_vel = z(self.num_cells, dtype=wp.vec3, device=device)

    @property
    def layout(self) -> tuple[tuple[int, int, int], int]:
        """What the scratch of a grid step is sized for: the cells per axis and whether the
        grid boundary is a wall (1) or open (0)."""
        return self.dims, int(self.info.walls)

    def check_layout(self, layout, what: str) -> None:
        """Refuse a step's scratch (``what``, sized for ``layout``) on this grid when it was
        made for another one: its kernels would index past the arrays."""
        if tuple(layout) != self.layout:
            raise ValueError(f"{what} was made for a grid of {layout[0]} cells (walls {layout[1]}), "
                             f"given one of {self.dims} (walls {self.layout[1]})")

    @staticmethod
    def bytes_per_cell() -> int:
        """Estimated device bytes per cell, pressure solver and multigrid included."""
        # 6 face arrays + 2 extrapolation buffers, flags, phi, solid phi, cell ranges (2), the
        # solid velocity (3; moving obstacles add a copy of the static solid phi, not counted),
        # pressure solve: x, r, z, d, q, b, diag, neighbour mask, MG levels (~1/7 of 6 arrays),
        # work lists: all nodes, band nodes, the unknowns' mask, scan and indices; the last
        # pressure (warm start) and the density potential; P2G: the faces' weight and velocity
        # sums (3 x 2) and the level set's kernel sums (4)
        return 4 * (6 + 2 + 3 + 2 + 3 + 8 + 1 + 7 + 10) + 64

    def apply_forces(self, gravity, dt: float, wall_viscosity: float = 0.0, nodes=None) -> None:
        """u += g dt on every face, then the solid boundary on the faces of ``nodes`` (a
        :class:`NodeList`; all nodes when None): zero normal velocity on solid faces and,
        with a wall viscosity nu_w > 0, no-slip friction on the faces beside a wall.

        Friction: the viscous term nu_w Laplacian(u) with the no-slip ghost value -u behind
        each wall h/2 away, implicit in time: u /= 1 + 2 nu_w dt / h^2 per wall side.
        """
        nodes = nodes or self.all_nodes
        accel = wp.vec3(*(float(gravity[a] * dt) for a in range(3)))
        friction = 2.0 * float(wall_viscosity) * float(dt) / (self.h * self.h)
        inputs = [nodes.indices, *self.vel, self.flags, self.solid_vel, self.info, accel, friction]
        launch(apply_forces, nodes.count, inputs, self.device, gather=True)

    def enforce_solid(self, nodes=None) -> None:
        """Free slip on solids: the solid's normal velocity on the solid faces of ``nodes``."""
        self.apply_forces((0.0, 0.0, 0.0), 0.0, 0.0, nodes)

    def divergence(self, out: wp.array) -> None:
        launch(divergence, self.num_cells, [*self.vel, self.flags, self.info, out], self.device, gather=True)

    def save_old(self) -> None:
        for a in range(3):
            wp.copy(self.vel_old[a], self.vel[a])
