"""The solids of a FLIP grid over time: static and moving obstacles.

The static obstacles' level set is computed once. Each moving obstacle (scene
``obstacles[k].velocity`` and ``angular_velocity``, a rigid motion until ``stop_time``,
:mod:`embrun.geometry.motion`) gets its signed distance sampled once, in its own frame,
on a local grid of the MAC grid's cell size around it (MARGIN cells wider than its
bounds). At time t, with the obstacle rotated by R_k about its pivot p_k, now at c_k,
:meth:`Solids.update` writes

    solid_phi(x) = min(static(x), min_k sdf_k(R_k^T (x - c_k) + p_k))
    solid_vel(x) = v_k + omega_k x (x - c_k) of the obstacle that gives the minimum
                   (0 for static solids)

on the cells of each obstacle's local grid where it is now (elsewhere it is more than MARGIN cells
away and only the static part matters). The solid faces then carry the obstacle's normal
velocity (:func:`embrun.grid.mac.solid_face_velocity`): the pressure solve sees the flux
of a moving wall and the liquid is pushed.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from embrun.grid.mac import Grid, MACGrid, cell_center, flat, make_grid, sample_cell, unflat
from embrun.launch import launch

#: cells of the local grid around a moving obstacle's bounds (push-out looks up to about a
#: cell into the solid level set)
MARGIN = 3


@wp.kernel
def _reset(
    start: int, static_phi: wp.array(dtype=float), solid_phi: wp.array(dtype=float),
    solid_vel: wp.array(dtype=wp.vec3),
):
    t = wp.tid() + start
    solid_phi[t] = static_phi[t]
    solid_vel[t] = wp.vec3(0.0)


@wp.kernel
def _add_moving(
    start: int,
    lo: wp.vec3i,
    extent: wp.vec3i,
    g: Grid,
    local: wp.array(dtype=float),
    local_grid: Grid,
    rot: wp.mat33,
    centre: wp.vec3,
    pivot: wp.vec3,
    vel: wp.vec3,
    omega: wp.vec3,
    solid_phi: wp.array(dtype=float),
    solid_vel: wp.array(dtype=wp.vec3),
):
    """The moving obstacle in its pose (rotation rot about its pivot, now at centre) into the
    cells lo .. lo + extent - 1 (no two threads share a cell; obstacles are added one launch
    after another): its signed distance at the body point R^T (x - centre) + pivot, and the
    rigid velocity vel + omega x (x - centre)."""
    c = lo + unflat(wp.tid() + start, extent)
    t = flat(c, g.dims)
    r = cell_center(g, c) - centre
    d = sample_cell(local, local_grid, wp.transpose(rot) * r + pivot)
    if d < solid_phi[t]:
        solid_phi[t] = d
        solid_vel[t] = vel + wp.cross(omega, r)


def through_walls(shape, domain, h: float):
    """A box that reaches a domain wall (within h / 2), extended far through it on the axes it
    does not move along, so that its signed distance inside the domain has no face on that
    wall: a particle pushed out of a paddle standing on the floor goes forwards or backwards,
    not down into the floor (where the clamp would leave it inside). Other shapes as they are."""
    from embrun.scene import BoxShape

    if not isinstance(shape, BoxShape):
        return shape
    lo, hi = list(shape.min), list(shape.max)
    velocity, omega = shape.velocity, shape.angular_velocity
    far = 1.0e3 * h + max(b - a for a, b in zip(domain.min, domain.max, strict=True))
    for a in range(3):
        # the box's faces across axis a stay on the wall: no motion along a, and no rotation
        # but about a
        if velocity[a] != 0.0 or any(omega[b] != 0.0 for b in range(3) if b != a):
            continue
        if lo[a] <= domain.min[a] + 0.5 * h:
            lo[a] = domain.min[a] - far
        if hi[a] >= domain.max[a] - 0.5 * h:
            hi[a] = domain.max[a] + far
    return BoxShape.model_construct(min=tuple(lo), max=tuple(hi))  # beyond the walls: may pass the coordinate limit


class _Moving:
    """One moving obstacle: its signed distance on a local grid at t = 0, and its motion."""

    def __init__(self, shape, domain, grid: MACGrid) -> None:
        from embrun.geometry.sampling import shape_bounds
        from embrun.geometry.sdf import sdf_grid

        self.shape = shape
        lo, hi = shape_bounds(shape)
        self.motion = shape.motion(0.5 * (np.asarray(lo) + np.asarray(hi)))
        h = grid.h
        origin = np.asarray(lo, dtype=np.float64) - MARGIN * h
        dims = tuple(int(math.ceil(e / h)) + 2 * MARGIN for e in (np.asarray(hi) - np.asarray(lo)))
        sdf = sdf_grid(through_walls(shape, domain, h), origin, h, dims, grid.device)  # [i, j, k]
        a = np.asarray(sdf.numpy(), dtype=np.float32).transpose(2, 1, 0).ravel()  # x fastest
        self.local = wp.array(np.ascontiguousarray(a), dtype=float, device=grid.device)
        self.local_grid = make_grid(origin, h, dims, 0)
        size = np.asarray(dims, dtype=np.float64) * h
        #: the corners of the local grid, as placed in the scene
        self.corners = origin + size * np.array([[i & 1, (i >> 1) & 1, i >> 2] for i in range(8)], dtype=np.float64)
        #: the farthest the local grid reaches from the pivot
        self.reach = float(np.linalg.norm(self.corners - np.asarray(self.motion.pivot), axis=1).max())


class Solids:
    """The solid level set and solid velocity of ``grid`` at a time (see the module notes)."""

    def __init__(self, scene, grid: MACGrid) -> None:
        from embrun.geometry.sdf import combined_solid_sdf

        self.grid = grid
        # the obstacles only: the domain walls are the grid's boundary (cells beyond it are
        # solid, see embrun.grid.mac.cell_flag) and particles are clamped off them; in the
        # level set they would bend the push-out direction in the corners where an obstacle
        # meets a wall (measured: a paddle sliding along the floor and a side wall pushed
        # corner particles through itself)
        moving = [s for s in scene.obstacles if s.moving]
        static = [s for s in scene.obstacles if not s.moving]
        static = [through_walls(o, scene.domain, grid.h) for o in static]
        sdf = combined_solid_sdf(scene, grid.origin, grid.h, grid.dims, grid.device, shapes=static)
        a = np.asarray(sdf.numpy(), dtype=np.float32).transpose(2, 1, 0).ravel()  # x fastest
        grid.solid_phi.assign(np.ascontiguousarray(a))
        grid.solid_vel.zero_()
        self.moving = [_Moving(s, scene.domain, grid) for s in moving]
        #: whether there is any obstacle (without, advection skips the push-out, which would
        #: find every cell far from a solid)
        self.any = bool(scene.obstacles)
        #: the static part (only kept when something moves)
        self.static_phi = wp.clone(grid.solid_phi) if self.moving else None
        #: the time solid_phi and solid_vel were last written for (None: not yet)
        self.time: float | None = None

    def max_speed(self, t: float) -> float:
        """The fastest obstacle's speed at time t (0 without moving obstacles)."""
        return max((m.motion.max_speed(t, m.reach) for m in self.moving), default=0.0)

    def update(self, t: float) -> None:
        """The grid's solid_phi and solid_vel at time t (nothing to do for static solids)."""
        if not self.moving or t == self.time:
            return
        g, dev = self.grid, self.grid.device
        launch(_reset, g.num_cells, [self.static_phi, g.solid_phi, g.solid_vel], dev, gather=True)
        origin, dims = np.asarray(g.origin), np.asarray(g.dims)
        for m in self.moving:
            rot, centre = m.motion.pose(t)
            vel, omega = m.motion.velocities_at(t)
            box = m.motion.place(m.corners, t)  # the local grid where it is now
            lo = np.floor((box.min(axis=0) - origin) / g.h).astype(int)
            hi = np.ceil((box.max(axis=0) - origin) / g.h).astype(int)
            lo, hi = np.clip(lo, 0, dims), np.clip(hi, 0, dims)
            extent = hi - lo
            if np.any(extent <= 0):  # outside the grid
                continue
            inputs = [wp.vec3i(*lo), wp.vec3i(*extent), g.info, m.local, m.local_grid,
                      wp.mat33(*rot.astype(np.float32).ravel()), wp.vec3(*centre), wp.vec3(*m.motion.pivot),
                      wp.vec3(*vel), wp.vec3(*omega), g.solid_phi, g.solid_vel]
            launch(_add_moving, int(np.prod(extent)), inputs, dev, gather=True)
        self.time = t
