"""Particle density control (after P2G, particles sorted by cell).

Interior liquid cells (fluid with six fluid neighbours, so well inside the level
set) holding fewer than ``min_count`` particles get new ones at random positions
in the cell, with the grid velocity there (and the APIC affine matrix); cells
holding more than ``max_count`` lose the extras. Kept particles keep their order;
new ones are appended with fresh ids. The cells are visited over the liquid's band, not
the whole grid, and the particles only when a cell is over-full (the band pass finds the
fullest cell). The same band pass marks the extras of the over-full cells (the particles are sorted by cell,
so they are the slots after a cell's first ``max_count``); the particles are then
compacted once.
"""

from __future__ import annotations

import warp as wp

from embrun.grid.mac import (
    FLUID,
    Grid,
    cell_center,
    cell_flag,
    flat,
    inside,
    node_at,
    sample_cell,
    sample_velocity,
    unit,
)
from embrun.grid.reduce import Reducer
from embrun.grid.transfer import affine_from_grid
from embrun.launch import launch
from embrun.neighbors import GridInfo


@wp.kernel
def _count_missing(
    start: int,
    ids: wp.array(dtype=wp.int32),
    cells: GridInfo,
    flags: wp.array(dtype=wp.int32),
    g: Grid,
    min_count: int,
    max_count: int,
    n_add: wp.array(dtype=wp.int32),
    keep: wp.array(dtype=wp.int32),
    chunk: int,
    n: int,
    partial: wp.array(dtype=wp.float64),
):
    """Over a block of ``chunk`` band nodes: n_add of their cells (the particles missing
    from an interior liquid cell), keep = 0 on the particles of a cell after its first
    ``max_count`` (keep is 1 elsewhere, as the caller set it), and the block's largest
    particle count into partial."""
    blk = wp.tid() + start
    most = wp.int32(0)
    for k in range(blk * chunk, wp.min(n, blk * chunk + chunk)):
        c = node_at(g, ids[k])
        if inside(c, g.dims):
            t = flat(c, g.dims)
            first = cells.cell_start[t]
            count = cells.cell_end[t] - first
            most = wp.max(most, count)
            for q in range(first + max_count, first + count):
                keep[q] = 0
            add = wp.int32(0)
            if flags[t] == FLUID:
                interior = wp.int32(1)
                for a in range(3):
                    if cell_flag(flags, g, c - unit(a)) != FLUID or cell_flag(flags, g, c + unit(a)) != FLUID:
                        interior = 0
                if interior != 0 and count < min_count:
                    add = min_count - count
            n_add[t] = add
    partial[blk] = wp.float64(most)


@wp.kernel
def _totals(
    with_keep: int,
    keep: wp.array(dtype=wp.int32),
    keep_scan: wp.array(dtype=wp.int32),
    n: int,
    n_add: wp.array(dtype=wp.int32),
    add_scan: wp.array(dtype=wp.int32),
    m: int,
    out: wp.array(dtype=wp.int32),
):
    out[0] = n
    if with_keep != 0:
        out[0] = keep_scan[n - 1] + keep[n - 1]
    out[1] = add_scan[m - 1] + n_add[m - 1]


@wp.kernel
def _seed(
    start: int,
    ids: wp.array(dtype=wp.int32),
    n_add: wp.array(dtype=wp.int32),
    add_scan: wp.array(dtype=wp.int32),
    base: int,
    capacity: int,
    next_id: int,
    seed: int,
    g: Grid,
    phi: wp.array(dtype=float),
    solid_phi: wp.array(dtype=float),
    margin: float,
    u: wp.array(dtype=float),
    uv: wp.array(dtype=float),
    uw: wp.array(dtype=float),
    apic: int,
    x2: wp.array(dtype=wp.vec3),
    v2: wp.array(dtype=wp.vec3),
    c2: wp.array(dtype=wp.mat33),
    pid2: wp.array(dtype=wp.int32),
):
    c = node_at(g, ids[wp.tid() + start])
    if not inside(c, g.dims):
        return
    t = flat(c, g.dims)
    cnt = n_add[t]
    if cnt == 0:
        return
    centre = cell_center(g, c)
    rng = wp.rand_init(seed, t)
    for k in range(cnt):
        slot = base + add_scan[t] + k
        if slot < capacity:
            p = centre
            for _ in range(4):  # rejection: inside the liquid, clear of solids
                q = centre + g.h * (wp.vec3(wp.randf(rng), wp.randf(rng), wp.randf(rng)) - wp.vec3(0.5))
                if sample_cell(phi, g, q) < 0.0 and sample_cell(solid_phi, g, q) >= margin:
                    p = q
                    break
            x2[slot] = p
            v2[slot] = sample_velocity(u, uv, uw, g, p)
            if apic != 0:
                c2[slot] = affine_from_grid(u, uv, uw, g, p)
            else:
                c2[slot] = wp.mat33(0.0)
            pid2[slot] = next_id + add_scan[t] + k


class Reseeder:
    """Buffers for density control of up to ``capacity`` particles on ``grid``."""

    def __init__(self, capacity: int, grid, min_count: int, max_count: int) -> None:
        self.device = device = grid.device
        self.capacity = capacity
        self.min_count, self.max_count = int(min_count), int(max_count)
        z = wp.zeros
        self.keep = z(capacity, dtype=wp.int32, device=device)
        self.keep_scan = z(capacity, dtype=wp.int32, device=device)
        self.n_add = z(grid.num_cells, dtype=wp.int32, device=device)
        self.add_scan = z(grid.num_cells, dtype=wp.int32, device=device)
        self.totals = z(2, dtype=wp.int32, device=device)
        self.reducer = Reducer(grid.num_nodes, 1, device)

    def run(self, particles, cells, grid, band, margin: float, apic: bool, seed: int) -> tuple[int, int]:
        """Reseed/remove in ``particles`` (FLIP's :class:`~embrun.particles.ParticleSet`, with the
        affine matrices ``c``); returns (removed, added).
        The cells are visited over the liquid's ``band`` (a NodeList), which holds every
        liquid cell and every cell holding particles."""
        n, dev, m = particles.n, self.device, grid.num_cells
        if n == 0:
            return 0, 0
        self.n_add.zero_()
        # the first max_count particles of each cell are kept: only over-full cells lose some
        # (marked by the band pass, not by a pass over the particles)
        self.keep[:n].fill_(1)
        inputs = [band.indices, cells.info, grid.flags, grid.info, self.min_count, self.max_count, self.n_add,
                  self.keep]
        self.reducer.max_blocks(_count_missing, inputs, band.count, 0)
        remove = self.reducer.read(0) > self.max_count
        if remove:
            wp.utils.array_scan(self.keep[:n], self.keep_scan[:n], inclusive=False)
        wp.utils.array_scan(self.n_add, self.add_scan, inclusive=False)
        totals_in = [int(remove), self.keep, self.keep_scan, n, self.n_add, self.add_scan, m, self.totals]
        launch(_totals, 1, totals_in, dev)
        n_keep, n_new = (int(a) for a in self.totals.numpy())
        n_new = min(n_new, self.capacity - n_keep)
        if n_keep == n and n_new == 0:
            return 0, 0
        p = particles
        # new particles go after the kept ones: the kept ones compacted first (into the back
        # buffers of the double-buffered set, which become the front), or after all of them
        if remove:
            p.compact(self.keep, self.keep_scan, n_keep)
        inputs = [band.indices, self.n_add, self.add_scan, n_keep, self.capacity, p.next_id, seed, grid.info,
                  grid.phi, grid.solid_phi, margin, *grid.vel, int(apic), p.x, p.v, p.c, p.id]
        launch(_seed, band.count, inputs, dev, gather=True)
        p.n = n_keep + n_new
        p.next_id += n_new
        return n - n_keep, n_new
