"""Particle <-> grid velocity transfers on the MAC grid.

P2G is a scatter from the particles (sorted by cell, :class:`embrun.neighbors.CellGrid`)
into sums on the faces and cells around them, then a gather over the grid nodes of the
liquid's band that divides the sums (and sets them back to zero for the next step).
Particle p adds to face f of axis a the trilinear weight w = prod(1 - |x_p - x_f| / h)
and w (v_p,a + c_p,a . (x_f - x_p)):
    u_f = sum_p w (v_p,a + c_p,a . (x_f - x_p)) / sum_p w
with the APIC affine rows c_p,a (Jiang et al. 2015; zero for PIC/FLIP), on the 2 x 2 x 2
faces of each axis where w > 0, and to the cells within the Zhu-Bridson kernel radius the
kernel sums of the liquid level set (:mod:`embrun.grid.levelset`). Every target lies
within one cell of the particle's cell (as a gather over the 3 x 3 x 3 cells around a
node would see it; a kernel radius above h, under 8 particles per cell, is cut there).

No atomics: a thread scatters the particles of one block of BLOCK^3 cells, and one launch
takes the blocks of one colour (block coordinates mod 2): blocks of a colour are 2 BLOCK
cells apart and each writes only the BLOCK + 2 nodes per axis around it, so no two
threads of a launch write the same entry. Eight launches, one per colour; a face or cell
adds its particles in a fixed order (by colour, then by sorted slot), so P2G is
deterministic. The scatter evaluates only the weights that can be nonzero, 32 a particle
(a gather over nodes evaluates all four quantities for all 27 cells around a node: 108).

Deep blocks skip the level set: the particles of a block whose neighbouring blocks (every
cell within BLOCK cells of its own) all hold particles add only to the face sums. The
cells their kernels reach have no empty cell next to them, and the level set is read only
on empty cells and their neighbours (the flags, the ghost-fluid faces of the pressure
solve and of the density shift, reseeding, the liquid volume): there it stays exact and
the run bitwise the same (tested); deeper inside it is only known to be <= -0.01 h (every
cell holding a particle is liquid). Most particles of a large pool lie in deep blocks.

The scratch (the sums, the deep-block masks) is made once for a grid layout
(:class:`ParticleToGrid`); the particles, the grid, the cell binning and the band are
given to each run.

G2P: PIC v = u(x); FLIP v += u(x) - u_old(x); the blend mixes them with the FLIP
ratio; APIC v = u(x) and c_a = sum_f u_f grad w_f(x).
"""

from __future__ import annotations

import warp as wp

from embrun.grid.active import dilate
from embrun.grid.levelset import OCCUPIED_DEPTH, zhu_bridson_phi, zhu_bridson_weight
from embrun.grid.mac import (
    Grid,
    MACGrid,
    face_dims,
    face_exists,
    flat,
    inside,
    node_at,
    sample_face,
    sample_face_gradient,
    sample_faces3,
    sample_velocity,
    unflat,
)
from embrun.launch import launch
from embrun.neighbors import GridInfo, cell_coord, cell_index

MODE_BLEND = 0
MODE_APIC = 1

#: P2G scatter block edge in cells (at least 2, so that blocks of one colour never share a node)
BLOCK = wp.constant(2)


@wp.func
def hat(d: float) -> float:
    return wp.max(1.0 - wp.abs(d), 0.0)


#: distance (in cells) given to the stencil nodes off the grid: zero weight
FAR = wp.constant(1.0e4)


@wp.func
def axis_stencil(s: float, c: int, n: int, width: int):
    """One axis of the width-node stencil (2 or 3) of a particle at s (in the nodes' index
    units, n nodes) in cell c: the nodes that can weigh it, all within one of c. Returns the
    distances s - i (FAR off the grid) and the node indices (clamped into the grid, so that
    a node off the grid adds its zero weight to one on it)."""
    i0 = c - 1  # width 3: all of c - 1 .. c + 1 (a kernel radius above one cell, cut there)
    if width == 2:
        i0 = wp.clamp(int(wp.floor(s)), c - 1, c)
    r = wp.vec3(FAR)
    o = wp.vec3i(0)
    for k in range(3):
        i = i0 + k
        if i >= 0 and i < n:
            r[k] = s - float(i)
        o[k] = wp.clamp(i, 0, n - 1)
    return r, o


@wp.func
def scatter_faces(axis: int, s: wp.vec3, c: wp.vec3i, g: Grid, va: float, ca: wp.vec3, acc: wp.array(dtype=wp.vec2)):
    """One particle into the sums (sum w, sum w u) of its 2 x 2 x 2 faces of ``axis``: s its
    position in the faces' index units, c its cell, va its velocity component and ca its
    affine row (APIC; else zero)."""
    d = face_dims(g, axis)
    rx, ix = axis_stencil(s[0], c[0], d[0], 2)
    ry, iy = axis_stencil(s[1], c[1], d[1], 2)
    rz, iz = axis_stencil(s[2], c[2], d[2], 2)
    # c_a . (x_f - x_p) = -h sum_b c_ab r_b: separable like the weights
    hc = -g.h * ca
    for dk in range(2):
        wz = hat(rz[dk])
        for dj in range(2):
            wyz = hat(ry[dj]) * wz
            tyz = d[0] * (iy[dj] + d[1] * iz[dk])
            ayz = va + hc[1] * ry[dj] + hc[2] * rz[dk]
            for di in range(2):
                w = hat(rx[di]) * wyz
                t = tyz + ix[di]
                # no two threads of a launch write the same face (see the module notes)
                acc[t] = acc[t] + w * wp.vec2(1.0, ayz + hc[0] * rx[di])


@wp.func
def scatter_kernel(e: wp.vec3, c: wp.vec3i, g: Grid, r: float, width: int, xq: wp.vec3, acc: wp.array(dtype=wp.vec4)):
    """One particle into the Zhu-Bridson sums (sum k x, sum k) of the cells of its width^3
    stencil: e its position in cell-centre units, r the kernel radius in cells."""
    d = g.dims
    rx, ix = axis_stencil(e[0], c[0], d[0], width)
    ry, iy = axis_stencil(e[1], c[1], d[1], width)
    rz, iz = axis_stencil(e[2], c[2], d[2], width)
    k_scale = 1.0 / (r * r)
    for dk in range(3):
        for dj in range(3):
            for di in range(3):
                if di < width and dj < width and dk < width:
                    wk = zhu_bridson_weight(k_scale * (rx[di] * rx[di] + ry[dj] * ry[dj] + rz[dk] * rz[dk]))
                    t = ix[di] + d[0] * (iy[dj] + d[1] * iz[dk])
                    acc[t] = acc[t] + wk * wp.vec4(xq[0], xq[1], xq[2], 1.0)


@wp.kernel
def _open_blocks(start: int, cells: GridInfo, bdims: wp.vec3i, open_: wp.array(dtype=wp.int32)):
    """open_ = 1 on the P2G blocks with a cell that holds no particle (cells off the grid
    count as holding them)."""
    t = wp.tid() + start
    b0 = unflat(t, bdims) * BLOCK
    d = cells.dims
    m = wp.int32(0)
    for z in range(b0[2], wp.min(b0[2] + BLOCK, d[2])):
        for y in range(b0[1], wp.min(b0[1] + BLOCK, d[1])):
            row = d[0] * (y + d[1] * z)
            first = cells.cell_start[row + b0[0]]
            for x in range(b0[0], wp.min(b0[0] + BLOCK, d[0])):
                end = cells.cell_end[row + x]  # the cells' particle ranges follow each other
                m = m | wp.where(end == first, 1, 0)
                first = end
    open_[t] = m


@wp.kernel
def p2g_scatter(
    start: int,
    colour: wp.vec3i,
    nblocks: wp.vec3i,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    c: wp.array(dtype=wp.mat33),
    cells: GridInfo,
    g: Grid,
    apic: int,
    radius: float,
    width: int,
    bdims: wp.vec3i,
    near_open: wp.array(dtype=wp.int32),
    acc_u: wp.array(dtype=wp.vec2),
    acc_v: wp.array(dtype=wp.vec2),
    acc_w: wp.array(dtype=wp.vec2),
    acc_k: wp.array(dtype=wp.vec4),
):
    """The particles of block 2 b + colour (b the thread's block of the colour's
    ``nblocks``) into the face sums (acc_u, acc_v, acc_w) and the kernel sums (acc_k); those
    of a deep block (near_open 0) only into the face sums."""
    b = 2 * unflat(wp.tid() + start, nblocks) + colour
    b0 = b * BLOCK
    with_kernel = near_open[flat(b, bdims)] != 0
    inv_h = 1.0 / g.h
    o = wp.cw_mul(g.origin, wp.vec3(inv_h))
    x1 = wp.min(b0[0] + BLOCK, g.dims[0]) - 1
    for cz in range(b0[2], wp.min(b0[2] + BLOCK, g.dims[2])):
        for cy in range(b0[1], wp.min(b0[1] + BLOCK, g.dims[1])):
            q0 = cells.cell_start[cell_index(wp.vec3i(b0[0], cy, cz), cells)]
            q1 = cells.cell_end[cell_index(wp.vec3i(x1, cy, cz), cells)]
            for q in range(q0, q1):
                xq = x[q]
                cq = cell_coord(xq, cells)
                s = xq * inv_h - o  # in face-node units of the u faces along x
                e = s - wp.vec3(0.5)  # in cell-centre units
                vq = v[q]
                m = wp.mat33(0.0)
                if apic != 0:
                    m = c[q]
                scatter_faces(0, wp.vec3(s[0], e[1], e[2]), cq, g, vq[0], m[0], acc_u)
                scatter_faces(1, wp.vec3(e[0], s[1], e[2]), cq, g, vq[1], m[1], acc_v)
                scatter_faces(2, wp.vec3(e[0], e[1], s[2]), cq, g, vq[2], m[2], acc_w)
                if with_kernel:
                    scatter_kernel(e, cq, g, radius * inv_h, width, xq, acc_k)


@wp.func
def store_face(u: wp.array(dtype=float), valid: wp.array(dtype=wp.int8), acc: wp.array(dtype=wp.vec2), g: Grid,
               axis: int, f: wp.vec3i) -> int:
    """u = sum w u / sum w and valid = 1 on a weighted face; the sums back to zero.
    Returns 1 on a weighted face."""
    # faces without weight keep the zero velocity and flag the caller cleared
    if face_exists(g, axis, f):
        t = flat(f, face_dims(g, axis))
        a = acc[t]
        if a[0] > 0.0:
            u[t] = a[1] / a[0]
            valid[t] = wp.int8(1)
            acc[t] = wp.vec2(0.0)
            return 1
    return 0


@wp.kernel
def p2g_finish(
    start: int,
    ids: wp.array(dtype=wp.int32),
    cells: GridInfo,
    g: Grid,
    offset: float,
    acc_u: wp.array(dtype=wp.vec2),
    acc_v: wp.array(dtype=wp.vec2),
    acc_w: wp.array(dtype=wp.vec2),
    acc_k: wp.array(dtype=wp.vec4),
    u: wp.array(dtype=float),
    uv: wp.array(dtype=float),
    uw: wp.array(dtype=float),
    valid_u: wp.array(dtype=wp.int8),
    valid_v: wp.array(dtype=wp.int8),
    valid_w: wp.array(dtype=wp.int8),
    node_valid: wp.array(dtype=wp.int8),
    phi: wp.array(dtype=float),
):
    """Per band node: the face velocities from the sums (node_valid: 1 when one of its
    faces is weighted), and the liquid level set of its cell (cells holding a particle are
    liquid, see :func:`embrun.grid.levelset.zhu_bridson_phi`); the sums are left zero for
    the next P2G."""
    node = ids[wp.tid() + start]
    f = node_at(g, node)
    weighted = store_face(u, valid_u, acc_u, g, 0, f) | store_face(uv, valid_v, acc_v, g, 1, f)
    node_valid[node] = wp.int8(weighted | store_face(uw, valid_w, acc_w, g, 2, f))
    if inside(f, g.dims):
        t = flat(f, g.dims)
        k = acc_k[t]
        occupied = cells.cell_end[t] > cells.cell_start[t]
        if k[3] > 0.0 or occupied:  # else phi stays h, as the caller set it
            centre = g.origin + g.h * (wp.vec3(float(f[0]), float(f[1]), float(f[2])) + wp.vec3(0.5))
            val = zhu_bridson_phi(centre, wp.vec3(k[0], k[1], k[2]), k[3], offset, g.h)
            if occupied:
                val = wp.min(val, -OCCUPIED_DEPTH * g.h)
            phi[t] = val
            acc_k[t] = wp.vec4(0.0)


class ParticleToGrid:
    """P2G with the liquid level set (see the module notes) on grids of ``grid``'s layout: the
    scratch of the weighted sums of the faces and the level set's kernel sums, zero between
    runs."""

    def __init__(self, grid: MACGrid) -> None:
        self.layout = grid.layout
        dev = grid.device
        self.face_sums = [wp.zeros(n, dtype=wp.vec2, device=dev) for n in grid.face_counts]
        self.kernel_sums = wp.zeros(grid.num_cells, dtype=wp.vec4, device=dev)
        b = int(BLOCK)
        self.bdims = tuple((n + b - 1) // b for n in grid.dims)
        #: leave the particles of deep blocks out of the level set's sums (see the module notes)
        self.skip_interior = True
        nb = self.bdims[0] * self.bdims[1] * self.bdims[2]
        #: per block: a cell without particles lies within one block (BLOCK cells) of it
        self.near_open = wp.ones(nb, dtype=wp.int32, device=dev)
        self._open_tmp = wp.zeros(nb, dtype=wp.int32, device=dev)

    def run(self, particles, grid: MACGrid, cells, band, apic: bool, radius: float, offset: float, valid,
            node_valid) -> None:
        """Face velocities (``grid.vel``, zero and not ``valid`` where no particle weighs;
        ``node_valid`` 1 on the nodes owning a weighted face, as
        :class:`embrun.grid.extrapolate.Extrapolator` reads them) and the liquid level set
        (``grid.phi``, h far from particles) of the first ``particles.n`` particles (x, v, c;
        c unused without ``apic``) binned in ``cells`` (a CellGrid on the grid's cells);
        ``band`` must hold every node within one cell of a particle's cell (there the sums
        are read and zeroed)."""
        grid.check_layout(self.layout, "ParticleToGrid")
        g, dev = grid, grid.device
        x, v, c = particles.x, particles.v, particles.c
        for a in range(3):
            g.vel[a].zero_()
            valid[a].zero_()
        node_valid.zero_()
        g.phi.fill_(g.h)
        # the level set's kernel reaches the cells of a 2-node stencil up to a radius of h
        width = 2 if radius <= g.h else 3
        if self.skip_interior:
            bd = wp.vec3i(*self.bdims)
            launch(_open_blocks, len(self.near_open), [cells.info, bd, self.near_open], dev, gather=True)
            dilate(self.near_open, self._open_tmp, self.bdims, 1, dev)
        else:
            self.near_open.fill_(1)
        for colour in range(8):
            col = (colour & 1, (colour >> 1) & 1, colour >> 2)
            nb = tuple((self.bdims[k] - col[k] + 1) // 2 for k in range(3))
            inputs = [wp.vec3i(*col), wp.vec3i(*nb), x, v, c, cells.info, g.info, int(apic), float(radius), width,
                      wp.vec3i(*self.bdims), self.near_open, *self.face_sums, self.kernel_sums]
            launch(p2g_scatter, nb[0] * nb[1] * nb[2], inputs, dev, gather=True)
        inputs = [band.indices, cells.info, g.info, float(offset), *self.face_sums, self.kernel_sums, *g.vel, *valid,
                  node_valid, g.phi]
        launch(p2g_finish, band.count, inputs, dev, gather=True)


@wp.func
def affine_from_grid(
    u: wp.array(dtype=float), v: wp.array(dtype=float), w: wp.array(dtype=float), g: Grid, x: wp.vec3
) -> wp.mat33:
    gu = sample_face_gradient(u, g, 0, x)
    gv = sample_face_gradient(v, g, 1, x)
    gw = sample_face_gradient(w, g, 2, x)
    return wp.mat33(gu[0], gu[1], gu[2], gv[0], gv[1], gv[2], gw[0], gw[1], gw[2])


@wp.func
def grid_to_particle(
    i: int,
    p: wp.vec3,
    v: wp.array(dtype=wp.vec3),
    c: wp.array(dtype=wp.mat33),
    u: wp.array(dtype=float),
    uv: wp.array(dtype=float),
    uw: wp.array(dtype=float),
    u0: wp.array(dtype=float),
    uv0: wp.array(dtype=float),
    uw0: wp.array(dtype=float),
    du: wp.array(dtype=float),
    dv: wp.array(dtype=float),
    dw: wp.array(dtype=float),
    g: Grid,
    mode: int,
    flip_ratio: float,
):
    """G2P of particle i at p (v, and c for APIC); returns the grid velocity u(p) and the
    face field (du, dv, dw) sampled at p (the caller's density shift)."""
    if mode == MODE_APIC:
        new = sample_velocity(u, uv, uw, g, p)
        v[i] = new
        c[i] = affine_from_grid(u, uv, uw, g, p)
        return new, sample_velocity(du, dv, dw, g, p)
    # new, old and shift through one stencil per axis (one stencil computation, not three)
    su = sample_faces3(u, u0, du, g, 0, p)
    sv = sample_faces3(uv, uv0, dv, g, 1, p)
    sw = sample_faces3(uw, uw0, dw, g, 2, p)
    new = wp.vec3(su[0], sv[0], sw[0])
    old = wp.vec3(su[1], sv[1], sw[1])
    v[i] = flip_ratio * (v[i] + new - old) + (1.0 - flip_ratio) * new
    return new, wp.vec3(su[2], sv[2], sw[2])


__all__ = ["ParticleToGrid", "grid_to_particle", "affine_from_grid", "sample_face", "MODE_APIC", "MODE_BLEND"]
