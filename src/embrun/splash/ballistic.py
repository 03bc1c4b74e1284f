"""Ballistic flight of the fine splash particles between two coarse frames.

Each fine particle of radius r moves under gravity and quadratic air drag,

    dx/dt = v,   dv/dt = g - k |v| v,   k = 3 rho_air C_d / (8 rho_liquid r)

(the drag force 1/2 rho_air C_d pi r^2 |v| v of a sphere over its mass), integrated in double
precision by classical Runge-Kutta (RK4) sub-steps: exact for pure gravity (a polynomial
path), fourth order with drag. After each sub-step a particle that came within its radius
of a solid (an obstacle, or the domain's walls) is pushed back to that distance along the
solid's normal and loses its velocity into the solid (an inelastic contact); should it
still be inside (a corner) it goes back to where it was, at rest. A particle therefore
never enters a solid or leaves the domain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp
from pydantic import TypeAdapter, ValidationError

from embrun.backend import init
from embrun.errors import SequenceError
from embrun.geometry.sdf import shape_params, shape_sdf
from embrun.geometry.shapes import Domain, Obstacle
from embrun.launch import launch


@wp.func
def flight_accel(v: wp.vec3d, g: wp.vec3d, k: wp.float64) -> wp.vec3d:
    """Gravity and quadratic air drag: g - k |v| v."""
    return g - (k * wp.length(v)) * v


@wp.func
def solid_distance(p: wp.vec3, kinds: wp.array(dtype=int), a: wp.array(dtype=wp.vec3),
                   b: wp.array(dtype=wp.vec3), r: wp.array(dtype=float), meshes: wp.array(dtype=wp.uint64),
                   n: int) -> float:
    """Signed distance to the union of the solids (negative inside one)."""
    d = wp.float32(1.0e6)
    for s in range(n):
        d = wp.min(d, shape_sdf(kinds[s], a[s], b[s], r[s], meshes[s], p))
    return d


@wp.func
def solid_normal(p: wp.vec3, kinds: wp.array(dtype=int), a: wp.array(dtype=wp.vec3),
                 b: wp.array(dtype=wp.vec3), r: wp.array(dtype=float), meshes: wp.array(dtype=wp.uint64),
                 n: int, eps: float) -> wp.vec3:
    """The solids' outward normal at p (central differences of their distance)."""
    ex = wp.vec3(eps, 0.0, 0.0)
    ey = wp.vec3(0.0, eps, 0.0)
    ez = wp.vec3(0.0, 0.0, eps)
    grad = wp.vec3(
        solid_distance(p + ex, kinds, a, b, r, meshes, n) - solid_distance(p - ex, kinds, a, b, r, meshes, n),
        solid_distance(p + ey, kinds, a, b, r, meshes, n) - solid_distance(p - ey, kinds, a, b, r, meshes, n),
        solid_distance(p + ez, kinds, a, b, r, meshes, n) - solid_distance(p - ez, kinds, a, b, r, meshes, n),
    )
    return wp.normalize(grad)


@wp.kernel
def _fly(
    start: int,
    x: wp.array(dtype=wp.vec3d),
    v: wp.array(dtype=wp.vec3d),
    k: wp.array(dtype=wp.float64),
    radius: wp.array(dtype=float),
    g: wp.vec3d,
    h: wp.float64,
    substeps: int,
    kinds: wp.array(dtype=int),
    sa: wp.array(dtype=wp.vec3),
    sb: wp.array(dtype=wp.vec3),
    sr: wp.array(dtype=float),
    meshes: wp.array(dtype=wp.uint64),
    n_solids: int,
):
    # RK4 sub-steps of dx/dt = v, dv/dt = g - k |v| v, then the solid contact
    i = wp.tid() + start
    xi = x[i]
    vi = v[i]
    ki = k[i]
    rad = radius[i]
    half = wp.float64(0.5) * h
    sixth = h / wp.float64(6.0)
    for _s in range(substeps):
        a1 = flight_accel(vi, g, ki)
        v2 = vi + half * a1
        a2 = flight_accel(v2, g, ki)
        v3 = vi + half * a2
        a3 = flight_accel(v3, g, ki)
        v4 = vi + h * a3
        a4 = flight_accel(v4, g, ki)
        xn = xi + sixth * (vi + wp.float64(2.0) * (v2 + v3) + v4)
        vn = vi + sixth * (a1 + wp.float64(2.0) * (a2 + a3) + a4)
        p = wp.vec3(float(xn[0]), float(xn[1]), float(xn[2]))
        d = solid_distance(p, kinds, sa, sb, sr, meshes, n_solids)
        if d < rad:
            nrm = solid_normal(p, kinds, sa, sb, sr, meshes, n_solids, 0.1 * rad)
            p = p + (rad - d) * nrm
            xn = wp.vec3d(wp.float64(p[0]), wp.float64(p[1]), wp.float64(p[2]))
            nd = wp.vec3d(wp.float64(nrm[0]), wp.float64(nrm[1]), wp.float64(nrm[2]))
            vn = vn - wp.min(wp.dot(vn, nd), wp.float64(0.0)) * nd
            if solid_distance(p, kinds, sa, sb, sr, meshes, n_solids) < 0.5 * rad:
                xn = xi
                vn = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))
        xi = xn
        vi = vn
    x[i] = xi
    v[i] = vi


@dataclass
class AirDrag:
    """Quadratic air drag on a sphere: air density (kg/m^3), drag coefficient, liquid density."""

    rho_air: float = 1.2
    drag_coefficient: float = 0.47
    rho_liquid: float = 1000.0

    def coefficient(self, radius: np.ndarray) -> np.ndarray:
        """k of dv/dt = g - k |v| v for spheres of ``radius``."""
        return 3.0 * self.rho_air * self.drag_coefficient / (8.0 * self.rho_liquid * np.asarray(radius, np.float64))


class Solids:
    """The scene's obstacles (at rest) and the domain's walls, as arrays for the flight kernel."""

    def __init__(self, scene: dict, domain: dict, device: str) -> None:
        init()
        shapes = []
        for i, ob in enumerate((scene or {}).get("obstacles") or []):
            try:
                shape = TypeAdapter(Obstacle).validate_python(ob)
            except ValidationError as e:
                raise SequenceError(f"scene obstacle {i} is not a shape embrun reads: {e.errors()[0]['msg']}") from None
            if shape.moving:
                raise SequenceError(f"scene obstacle {i} moves: splash upsampling supports obstacles at rest")
            shapes.append(shape)
        # the walls always: the fine particles stay in the Sequence's domain
        shapes.append(Domain(min=tuple(domain["min"]), max=tuple(domain["max"]), walls=True))
        params = [shape_params(s, device) for s in shapes]
        self._keep = [p[5] for p in params]
        self.device = device
        self.n = len(params)
        self.kinds = wp.array([p[0] for p in params], dtype=int, device=device)
        self.a = wp.array([p[1] for p in params], dtype=wp.vec3, device=device)
        self.b = wp.array([p[2] for p in params], dtype=wp.vec3, device=device)
        self.r = wp.array([p[3] for p in params], dtype=float, device=device)
        self.meshes = wp.array([p[4] for p in params], dtype=wp.uint64, device=device)

    def args(self) -> list:
        return [self.kinds, self.a, self.b, self.r, self.meshes, self.n]


def fly(x: np.ndarray, v: np.ndarray, radius: np.ndarray, drag: AirDrag, gravity, dt: float,
        substeps: int, solids: Solids) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (float64) after ``dt`` of flight in ``substeps`` RK4 sub-steps."""
    n = len(x)
    if n == 0:
        return np.array(x, dtype=np.float64), np.array(v, dtype=np.float64)
    dev = solids.device
    xw = wp.array(np.ascontiguousarray(x, dtype=np.float64), dtype=wp.vec3d, device=dev)
    vw = wp.array(np.ascontiguousarray(v, dtype=np.float64), dtype=wp.vec3d, device=dev)
    kw = wp.array(drag.coefficient(radius), dtype=wp.float64, device=dev)
    rw = wp.array(np.ascontiguousarray(radius, dtype=np.float32), dtype=float, device=dev)
    g = wp.vec3d(*(float(c) for c in gravity))
    launch(_fly, n, [xw, vw, kw, rw, g, wp.float64(dt / substeps), int(substeps), *solids.args()],
           dev, gather=True)
    return xw.numpy(), vw.numpy()
