"""Velocity extrapolation from faces next to the liquid into air and solid faces.

Valid faces: not solid and next to a fluid cell. Each layer gives every invalid
face next to a valid one the mean of its valid (same-axis) neighbours, so a band
of ``layers`` faces around the liquid carries a velocity for advection and G2P.
Solid normal velocities are re-imposed afterwards by the caller (free slip).
"""

from __future__ import annotations

import warp as wp

from embrun.backend import launch_gather
from embrun.grid.mac import FLUID, Grid, MACGrid, cell_flag, face_dims, face_solid, flat, inside, unflat, unit


@wp.kernel
def _init_valid(
    start: int, flags: wp.array(dtype=wp.int32), g: Grid, axis: int, valid: wp.array(dtype=wp.int32)
):
    t = wp.tid() + start
    f = unflat(t, face_dims(g, axis))
    ok = wp.int32(0)
    if not face_solid(flags, g, axis, f):
        if cell_flag(flags, g, f - unit(axis)) == FLUID or cell_flag(flags, g, f) == FLUID:
            ok = 1
    valid[t] = ok


@wp.kernel
def _layer(
    start: int,
    u: wp.array(dtype=float),
    valid: wp.array(dtype=wp.int32),
    d: wp.vec3i,
    u_out: wp.array(dtype=float),
    valid_out: wp.array(dtype=wp.int32),
):
    t = wp.tid() + start
    if valid[t] != 0:
        u_out[t] = u[t]
        valid_out[t] = 1
        return
    f = unflat(t, d)
    s = wp.float32(0.0)
    n = wp.int32(0)
    for a in range(3):
        e = unit(a)
        for side in range(2):
            nb = f - e
            if side == 1:
                nb = f + e
            if inside(nb, d):
                k = flat(nb, d)
                if valid[k] != 0:
                    s += u[k]
                    n += 1
    if n > 0:
        u_out[t] = s / float(n)
        valid_out[t] = 1
    else:
        u_out[t] = u[t]
        valid_out[t] = 0


class Extrapolator:
    """Preallocated buffers for ``layers`` (even) extrapolation layers on each axis."""

    def __init__(self, grid: MACGrid, layers: int) -> None:
        self.grid = grid
        self.layers = layers + (layers % 2)
        dev = grid.device
        self.tmp = [wp.zeros(n, dtype=float, device=dev) for n in grid.face_counts]
        self.valid = [wp.zeros(n, dtype=wp.int32, device=dev) for n in grid.face_counts]
        self.valid_tmp = [wp.zeros(n, dtype=wp.int32, device=dev) for n in grid.face_counts]

    def run(self, from_flags: bool = True) -> None:
        """Extrapolate ``grid.vel``; valid faces from the cell flags, or as already in :attr:`valid`."""
        g = self.grid
        dev = g.device
        for a in range(3):
            n = g.face_counts[a]
            d = wp.vec3i(*(g.dims[b] + (a == b) for b in range(3)))
            if from_flags:
                launch_gather(_init_valid, n, [g.flags, g.info, a, self.valid[a]], dev)
            src, dst = (g.vel[a], self.valid[a]), (self.tmp[a], self.valid_tmp[a])
            for _ in range(self.layers):  # even count: the result ends in g.vel[a]
                launch_gather(_layer, n, [src[0], src[1], d, dst[0], dst[1]], dev)
                src, dst = dst, src
