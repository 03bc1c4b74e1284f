"""Trilinear sampling (G2P) and splatting (P2G) on the coarse grid's host arrays, in Warp.

The coarse grid (:mod:`embrun.hybrid.coupling`) keeps its arrays on the host in float64;
these kernels run on the CPU in float64 with the operations and the order of the NumPy
stencil they replace (Warp compiles CPU kernels with strict IEEE semantics), so the results
are the same bits:

- :func:`sample`: an array entry (0, 0, 0) sitting at lo + offset dx; a point's grid
  coordinate g = (x - lo) / dx - offset, non-finite -> 0, clamped to 0 .. n - 1; the lower
  corner i0 = min(floor g, n - 2), f = g - i0; the 8 corners (x outer, z inner) with
  weights (wx wy) wz summed in that order (a gather: split over the cores);
- :func:`splat`: per corner, in that order, sum w and w value over the points in their
  order into the corner's own partial sums, then add those to the totals (as a
  ``np.bincount`` per corner); one launch that loops over the points (sums in a fixed
  order: never split).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.param_groups import ParamGroup, flatten_groups

DEVICE = "cpu"


@wp.func
def _axis(x: wp.float64, lo: wp.float64, dx: wp.float64, off: wp.float64, n: int) -> wp.vec2d:
    # (lower corner index, fraction) of one coordinate, as the NumPy stencil computes them
    g = (x - lo) / dx - off
    if wp.isnan(g) or wp.isinf(g):
        g = wp.float64(0.0)
    g = wp.clamp(g, wp.float64(0.0), wp.float64(n) - wp.float64(1.0))
    i0 = wp.min(int(wp.floor(g)), wp.max(n - 2, 0))
    return wp.vec2d(wp.float64(i0), g - wp.float64(i0))


@wp.func
def _corner(i0: int, f: wp.float64, upper: int, n: int) -> wp.vec2d:
    # (index, weight) of the lower (upper = 0) or upper corner along one axis
    if upper == 0:
        return wp.vec2d(wp.float64(wp.min(i0, n - 1)), wp.float64(1.0) - f)
    return wp.vec2d(wp.float64(wp.min(i0 + 1, n - 1)), f)


@wp.func
def trilinear_value(pt: wp.vec3d, arr: wp.array3d(dtype=wp.float64), lo: wp.vec3d, dx: wp.float64,
                    off: wp.vec3d) -> wp.float64:
    # the trilinear value of arr at pt
    nx, ny, nz = arr.shape[0], arr.shape[1], arr.shape[2]
    ax = _axis(pt[0], lo[0], dx, off[0], nx)
    ay = _axis(pt[1], lo[1], dx, off[1], ny)
    az = _axis(pt[2], lo[2], dx, off[2], nz)
    s = wp.float64(0.0)
    for cx in range(2):
        ex = _corner(int(ax[0]), ax[1], cx, nx)
        for cy in range(2):
            ey = _corner(int(ay[0]), ay[1], cy, ny)
            wxy = ex[1] * ey[1]
            for cz in range(2):
                ez = _corner(int(az[0]), az[1], cz, nz)
                s += (wxy * ez[1]) * arr[int(ex[0]), int(ey[0]), int(ez[0])]
    return s


@wp.kernel
def _sample(
    start: int,
    pts: wp.array2d(dtype=wp.float64),
    arr: wp.array3d(dtype=wp.float64),
    lo: wp.vec3d,
    dx: wp.float64,
    off: wp.vec3d,
    out: wp.array(dtype=wp.float64),
):
    i = wp.tid() + start
    out[i] = trilinear_value(wp.vec3d(pts[i, 0], pts[i, 1], pts[i, 2]), arr, lo, dx, off)


class MacFaces(ParamGroup):
    """The coarse grid's face velocities (u0 on the x-faces, ...) with its origin and spacing."""

    u0: wp.array3d(dtype=wp.float64)
    u1: wp.array3d(dtype=wp.float64)
    u2: wp.array3d(dtype=wp.float64)
    lo: wp.vec3d
    dx: wp.float64


def _mac_faces(u: list[np.ndarray], lo: np.ndarray, dx: float) -> list:
    """The launch arguments of a :class:`MacFaces` group (the face arrays uploaded once)."""
    faces = [wp.array(np.ascontiguousarray(ua, dtype=np.float64), dtype=wp.float64, device=DEVICE) for ua in u]
    return MacFaces.pack(u0=faces[0], u1=faces[1], u2=faces[2], lo=wp.vec3d(*lo), dx=float(dx))


@wp.func
@flatten_groups
def _mac(pt: wp.vec3d, g: MacFaces) -> wp.vec3d:
    # the MAC velocity: component a from the a-faces (offset 0 along a, 1/2 across)
    h, z = wp.float64(0.5), wp.float64(0.0)
    return wp.vec3d(trilinear_value(pt, g.u0, g.lo, g.dx, wp.vec3d(z, h, h)),
                    trilinear_value(pt, g.u1, g.lo, g.dx, wp.vec3d(h, z, h)),
                    trilinear_value(pt, g.u2, g.lo, g.dx, wp.vec3d(h, h, z)))


@wp.kernel
@flatten_groups
def _velocity(start: int, pts: wp.array2d(dtype=wp.float64), g: MacFaces, out: wp.array2d(dtype=wp.float64)):
    i = wp.tid() + start
    v = _mac(wp.vec3d(pts[i, 0], pts[i, 1], pts[i, 2]), g)
    out[i, 0] = v[0]
    out[i, 1] = v[1]
    out[i, 2] = v[2]


@wp.kernel
@flatten_groups
def _advect(
    start: int,
    pts: wp.array2d(dtype=wp.float64),
    g: MacFaces,
    half_dt: wp.float64,
    dt: wp.float64,
    arr: wp.array3d(dtype=wp.float64),
    off: wp.vec3d,
    out: wp.array(dtype=wp.float64),
):
    # semi-Lagrangian RK2: back-trace the point through the velocity, sample arr there
    i = wp.tid() + start
    p = wp.vec3d(pts[i, 0], pts[i, 1], pts[i, 2])
    mid = p - half_dt * _mac(p, g)
    out[i] = trilinear_value(p - dt * _mac(mid, g), arr, g.lo, g.dx, off)


@wp.kernel
def _splat(
    pts: wp.array2d(dtype=wp.float64),
    values: wp.array(dtype=wp.float64),
    lo: wp.vec3d,
    dx: wp.float64,
    off: wp.vec3d,
    part_w: wp.array4d(dtype=wp.float64),
    part_wv: wp.array4d(dtype=wp.float64),
    sw: wp.array3d(dtype=wp.float64),
    swv: wp.array3d(dtype=wp.float64),
):
    # one thread: each corner's sums over the points in their order, then the corners' sums
    # added in their order
    nx, ny, nz = sw.shape[0], sw.shape[1], sw.shape[2]
    for i in range(pts.shape[0]):
        ax = _axis(pts[i, 0], lo[0], dx, off[0], nx)
        ay = _axis(pts[i, 1], lo[1], dx, off[1], ny)
        az = _axis(pts[i, 2], lo[2], dx, off[2], nz)
        for c in range(8):
            ex = _corner(int(ax[0]), ax[1], c // 4, nx)
            ey = _corner(int(ay[0]), ay[1], (c // 2) % 2, ny)
            ez = _corner(int(az[0]), az[1], c % 2, nz)
            w = (ex[1] * ey[1]) * ez[1]
            a, b, k = int(ex[0]), int(ey[0]), int(ez[0])
            part_w[c, a, b, k] = part_w[c, a, b, k] + w
            part_wv[c, a, b, k] = part_wv[c, a, b, k] + w * values[i]
    for c in range(8):
        for a in range(nx):
            for b in range(ny):
                for k in range(nz):
                    sw[a, b, k] = sw[a, b, k] + part_w[c, a, b, k]
                    swv[a, b, k] = swv[a, b, k] + part_wv[c, a, b, k]


def device_points(points: np.ndarray | wp.array) -> wp.array:
    """(n, 3) float64 points on the device (a device array as it is): upload once for several
    calls on the same points."""
    if isinstance(points, wp.array):
        return points
    return wp.array(np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3), dtype=wp.float64, device=DEVICE)



def sample(arr: np.ndarray, points: np.ndarray, lo: np.ndarray, dx: float, offset: np.ndarray) -> np.ndarray:
    """Trilinear value of ``arr`` (entry (0, 0, 0) at lo + offset dx) at ``points`` ((n, 3))."""
    n = len(points)
    if n == 0:
        return np.zeros(0)
    out = wp.empty(n, dtype=wp.float64, device=DEVICE)
    grid = wp.array(np.ascontiguousarray(arr, dtype=np.float64), dtype=wp.float64, device=DEVICE)
    launch(_sample, n, [device_points(points), grid, wp.vec3d(*lo), float(dx), wp.vec3d(*offset), out], DEVICE,
           gather=True)
    return out.numpy()


def velocity(u: list[np.ndarray], points: np.ndarray, lo: np.ndarray, dx: float) -> np.ndarray:
    """(n, 3) trilinear MAC velocity at ``points`` from the face arrays ``u[a]``."""
    n = len(points)
    if n == 0:
        return np.zeros((0, 3))
    out = wp.empty((n, 3), dtype=wp.float64, device=DEVICE)
    launch(_velocity, n, [device_points(points), *_mac_faces(u, lo, dx), out], DEVICE, gather=True)
    return out.numpy()


def advect(arr: np.ndarray, offset: np.ndarray, points: np.ndarray, u: list[np.ndarray], lo: np.ndarray,
           dx: float, dt: float) -> np.ndarray:
    """``arr`` (entry (0, 0, 0) at lo + offset dx) sampled at ``points`` traced back over
    ``dt`` through the face velocities ``u`` (RK2: mid = x - dt/2 u(x), x - dt u(mid))."""
    return advect_all([(arr, offset, points)], u, lo, dx, dt)[0]


def advect_all(items: list[tuple[np.ndarray, np.ndarray, np.ndarray | wp.array]], u: list[np.ndarray],
               lo: np.ndarray, dx: float, dt: float) -> list[np.ndarray]:
    """:func:`advect` of each (arr, offset, points) of ``items`` through the same ``u``
    (uploaded once)."""
    faces = _mac_faces(u, lo, dx)
    result = []
    for arr, offset, points in items:
        n = points.shape[0]
        out = wp.empty(max(n, 1), dtype=wp.float64, device=DEVICE)
        grid = wp.array(np.ascontiguousarray(arr, dtype=np.float64), dtype=wp.float64, device=DEVICE)
        launch(_advect, n, [device_points(points), *faces, 0.5 * float(dt), float(dt), grid, wp.vec3d(*offset), out],
               DEVICE, gather=True)
        result.append(out.numpy()[:n])
    return result


def splat(points: np.ndarray | wp.array, values: np.ndarray, shape: tuple[int, int, int], lo: np.ndarray, dx: float,
          offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sum w, sum w value) per entry of an array of ``shape`` (entry (0, 0, 0) at lo + offset dx);
    ``points`` on the host or the device (:func:`device_points`)."""
    arrays = [wp.zeros((8, *shape), dtype=wp.float64, device=DEVICE) for _ in range(2)]
    arrays += [wp.zeros(shape, dtype=wp.float64, device=DEVICE) for _ in range(2)]
    if points.shape[0]:
        vals = wp.array(np.ascontiguousarray(values, dtype=np.float64), dtype=wp.float64, device=DEVICE)
        launch(_splat, 1, [device_points(points), vals, wp.vec3d(*lo), float(dx), wp.vec3d(*offset), *arrays], DEVICE)
    return arrays[2].numpy(), arrays[3].numpy()
