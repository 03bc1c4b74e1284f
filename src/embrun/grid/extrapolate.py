"""Velocity extrapolation from faces next to the liquid into air and solid faces.

Valid faces: not solid and next to a fluid cell (or, after P2G, faces that received
particle weight). Each layer gives every invalid face next to a valid one the mean of
its valid (same-axis) neighbours (in place: a face set in a layer counts from the next
one on), so a band of ``layers`` faces around the liquid
carries a velocity for advection and G2P. The kernels run over the nodes of the
liquid's band (:mod:`embrun.grid.active`), each node doing its three faces; the valid
flags outside the band are zero. Solid normal velocities are re-imposed afterwards by
the caller (free slip).

Most band nodes lie beyond the layer being filled. A face's neighbours of its own axis
belong to the six neighbouring nodes, so a per-node flag (the first layer at which one of
the node's faces is valid) lets a node whose six neighbours hold no valid face skip its
three faces after six byte loads; the faces set are the same.

The valid flags are the scratch of :class:`Extrapolator`, made once for a grid layout; the
grid and the nodes to run over are given to each run.
"""

from __future__ import annotations

import warp as wp

from embrun.grid.mac import (
    FLUID,
    SOLID,
    Grid,
    MACGrid,
    cell_flag,
    face_dims,
    face_exists,
    flat,
    inside,
    node_at,
    node_dims,
    unit,
)
from embrun.launch import launch
from embrun.neighbors import nonneg


@wp.func
def _init_face(valid: wp.array(dtype=wp.int8), flags: wp.array(dtype=wp.int32), g: Grid, axis: int,
               f: wp.vec3i) -> int:
    """valid = 1 on a face that is not solid and lies next to a fluid cell; returns it."""
    ok = wp.int8(0)
    if face_exists(g, axis, f):
        lo = cell_flag(flags, g, f - unit(axis))
        hi = cell_flag(flags, g, f)
        if lo != SOLID and hi != SOLID and (lo == FLUID or hi == FLUID):  # not solid, next to fluid
            ok = wp.int8(1)
        valid[flat(f, face_dims(g, axis))] = ok
    return int(ok)


@wp.kernel
def _init_valid(
    start: int,
    ids: wp.array(dtype=wp.int32),
    flags: wp.array(dtype=wp.int32),
    g: Grid,
    valid_u: wp.array(dtype=wp.int8),
    valid_v: wp.array(dtype=wp.int8),
    valid_w: wp.array(dtype=wp.int8),
    node_valid: wp.array(dtype=wp.int8),
):
    t = ids[wp.tid() + start]
    f = node_at(g, t)
    ok = _init_face(valid_u, flags, g, 0, f) | _init_face(valid_v, flags, g, 1, f) | _init_face(valid_w, flags, g, 2, f)
    node_valid[t] = wp.int8(ok)


@wp.func
def _near_valid(node_valid: wp.array(dtype=wp.int8), g: Grid, t: int, f: wp.vec3i, layer: int) -> bool:
    """Whether one of the six neighbours of node t (at f) holds a face valid before
    ``layer`` (0 < node_valid <= layer)."""
    d = node_dims(g)
    stride = 1
    for a in range(3):
        if f[a] > 0:
            m = int(node_valid[t - stride])
            if m > 0 and m <= layer:
                return True
        if f[a] < d[a] - 1:
            m = int(node_valid[t + stride])
            if m > 0 and m <= layer:
                return True
        stride = stride * d[a]
    return False


@wp.func
def _layer_face(u: wp.array(dtype=float), valid: wp.array(dtype=wp.int8), g: Grid, axis: int, f: wp.vec3i,
                layer: int) -> int:
    """Layer ``layer`` (1, 2, ...) in place: an invalid face takes the mean of its neighbours
    valid before this layer (0 < valid <= layer) and becomes valid = layer + 1. Faces set in
    this layer are skipped whichever thread is first, so the result is deterministic.
    Returns 1 when the face was set."""
    d = face_dims(g, axis)
    if not inside(f, d):
        return 0
    t = flat(f, d)
    if valid[t] != wp.int8(0):
        return 0
    s = wp.float32(0.0)
    n = wp.int32(0)
    stride = 1
    last = valid.shape[0] - 1
    for a in range(3):
        for side in range(2):
            # branch-free: every neighbour is read (its index clamped into the array) and
            # selected, which is faster than a branch per neighbour
            k = nonneg(t - stride)
            ok = f[a] > 0
            if side == 1:
                k = wp.min(t + stride, last)
                ok = f[a] < d[a] - 1
            vk = int(valid[k])
            use = ok and vk > 0 and vk <= layer
            s += wp.where(use, u[k], 0.0)
            n += wp.where(use, 1, 0)
        stride = stride * d[a]
    if n > 0:
        u[t] = s / float(n)
        valid[t] = wp.int8(layer + 1)
        return 1
    return 0


@wp.kernel
def _layer(
    start: int,
    ids: wp.array(dtype=wp.int32),
    g: Grid,
    layer: int,
    u: wp.array(dtype=float),
    v: wp.array(dtype=float),
    w: wp.array(dtype=float),
    valid_u: wp.array(dtype=wp.int8),
    valid_v: wp.array(dtype=wp.int8),
    valid_w: wp.array(dtype=wp.int8),
    node_valid: wp.array(dtype=wp.int8),
):
    t = ids[wp.tid() + start]
    f = node_at(g, t)
    if not _near_valid(node_valid, g, t, f, layer):
        return  # no face of this node has a valid neighbour yet
    s = _layer_face(u, valid_u, g, 0, f, layer) | _layer_face(v, valid_v, g, 1, f, layer)
    s = s | _layer_face(w, valid_w, g, 2, f, layer)
    # a node's flag changes only from 0, to a value the other threads of this layer ignore
    if s != 0 and node_valid[t] == wp.int8(0):
        node_valid[t] = wp.int8(layer + 1)


class Extrapolator:
    """Extrapolation over ``layers`` layers on each axis, in place in the velocity of a grid
    of ``grid``'s layout; the valid flags (0: no velocity, 1: valid, k + 1: set by layer k) are
    kept for the caller, and per node (:attr:`node_valid`) the smallest flag of its three faces."""

    def __init__(self, grid: MACGrid, layers: int) -> None:
        self.layout = grid.layout
        self.layers = int(layers)
        dev = grid.device
        self.valid = [wp.zeros(n, dtype=wp.int8, device=dev) for n in grid.face_counts]
        self.node_valid = wp.zeros(grid.num_nodes, dtype=wp.int8, device=dev)

    def clear_valid(self) -> None:
        """Zero the valid flags everywhere (the band kernels then write the band's)."""
        for a in range(3):
            self.valid[a].zero_()
        self.node_valid.zero_()

    def run(self, grid: MACGrid, nodes=None, from_flags: bool = True, layers: int | None = None,
            valid_nodes=None) -> None:
        """Extrapolate ``grid.vel`` by ``layers`` (default :attr:`layers`) over ``nodes`` (all
        when None); valid faces from the grid's cell flags (set on ``valid_nodes``, default
        ``nodes``: it must hold every face next to a fluid cell), or as already in
        :attr:`valid` and :attr:`node_valid` (zero outside ``nodes`` and their neighbours)."""
        grid.check_layout(self.layout, "Extrapolator")
        g = grid
        dev = g.device
        nodes = nodes or g.all_nodes
        layers = self.layers if layers is None else int(layers)
        if from_flags:
            self.clear_valid()
            vn = valid_nodes or nodes
            launch(_init_valid, vn.count, [vn.indices, g.flags, g.info, *self.valid, self.node_valid], dev, gather=True)
        for layer in range(1, layers + 1):
            inputs = [nodes.indices, g.info, layer, *g.vel, *self.valid, self.node_valid]
            launch(_layer, nodes.count, inputs, dev, gather=True)
