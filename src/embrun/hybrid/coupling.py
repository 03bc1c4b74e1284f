"""The coarse MAC grid of the hybrid solver and its transfers with the particles.

A small grid (cells of ``coarse_factor`` particle diameters) on the host, in NumPy: face
velocities (staggered, Bridson's layout), the liquid level set at the cell centres, and

- semi-Lagrangian advection (RK2 back-trace) of both, which carries the bulk where no
  particle is;
- P2G: trilinear weights of the band and fictitious particles onto the faces, combined
  with the advected velocity (which alone holds the deep interior);
- the pressure projection with the free surface (ghost fluid, Gibou et al. 2002) and a
  uniform divergence source (the volume correction, :mod:`embrun.hybrid.volume`), solved
  by Jacobi-preconditioned conjugate gradients;
- velocity extrapolation into the air and trilinear G2P sampling.

Solid faces: the domain's six walls (free slip).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from embrun.hybrid import trilinear

#: ghost-fluid fraction floor (Gibou et al.: a free surface closer to the cell centre is clamped)
THETA_MIN = 0.05
#: weight of the advected velocity against the particles' P2G weights on a face
ADVECTED_WEIGHT = 1.0
#: extrapolation layers into the air
EXTRAPOLATION_LAYERS = 3


class CoarseGrid:
    """Cubic cells of ``dx`` from ``lo`` covering ``lo..hi``; ``u[a]`` the a-faces."""

    def __init__(self, lo, hi, dx: float) -> None:
        self.lo = np.asarray(lo, dtype=np.float64)
        self.hi = np.asarray(hi, dtype=np.float64)
        self.dx = float(dx)
        extent = self.hi - self.lo
        self.dims = tuple(int(max(2, math.ceil(e / dx - 1e-6))) for e in extent)
        self.u = [np.zeros(self._face_shape(a)) for a in range(3)]
        self.phi = np.full(self.dims, self.dx)
        #: cells whose centre lies beyond the domain's walls (the last cells of an axis whose
        #: length is no multiple of dx): solid, so the walls stay within half a cell of the
        #: domain's instead of opening onto air cells
        self.solid = np.zeros(self.dims, dtype=bool)
        for a in range(3):
            centre = self.lo[a] + self.dx * (0.5 + np.arange(self.dims[a]))
            shape = [1, 1, 1]
            shape[a] = self.dims[a]
            self.solid |= (centre > self.hi[a]).reshape(shape)
        #: the last projection's scaled pressure p dt / rho (cells)
        self.pressure = np.zeros(self.dims)
        self._device_positions: dict[int | None, wp.array] = {}
        self.iterations = 0

    def extend_into_solid(self, phi: np.ndarray) -> np.ndarray:
        """``phi`` with each solid cell taking the value of the last cell inside the domain
        along its axis (the liquid reaches the domain's wall inside the grid's last cell)."""
        out = np.array(phi, dtype=np.float64)
        for a in range(3):
            centre = self.lo[a] + self.dx * (0.5 + np.arange(self.dims[a]))
            inside = int(np.count_nonzero(centre <= self.hi[a]))
            if 0 < inside < self.dims[a]:
                idx = [slice(None)] * 3
                idx[a] = slice(inside, None)
                last = [slice(None)] * 3
                last[a] = slice(inside - 1, inside)
                out[tuple(idx)] = out[tuple(last)]
        return out

    @property
    def num_cells(self) -> int:
        return self.dims[0] * self.dims[1] * self.dims[2]

    def _face_shape(self, a: int) -> tuple[int, int, int]:
        s = list(self.dims)
        s[a] += 1
        return tuple(s)

    def centres(self) -> np.ndarray:
        """(nx ny nz, 3) cell centre positions, x fastest last (C order of the arrays)."""
        axes = [self.lo[a] + self.dx * (0.5 + np.arange(self.dims[a])) for a in range(3)]
        g = np.meshgrid(*axes, indexing="ij")
        return np.stack([c.reshape(-1) for c in g], axis=1)

    def face_positions(self, a: int) -> np.ndarray:
        axes = [self.lo[b] + self.dx * (np.arange(self.dims[b] + (1 if b == a else 0)) + (0.0 if b == a else 0.5))
                for b in range(3)]
        g = np.meshgrid(*axes, indexing="ij")
        return np.stack([c.reshape(-1) for c in g], axis=1)

    # -- interpolation ---------------------------------------------------------------
    def _offset(self, a: int | None) -> np.ndarray:
        off = np.full(3, 0.5)
        if a is not None:
            off[a] = 0.0
        return off

    def sample_array(self, arr: np.ndarray, points: np.ndarray, a: int | None) -> np.ndarray:
        """Trilinear value of ``arr`` (cells: a None; faces of axis a) at ``points``
        (:func:`embrun.hybrid.trilinear.sample`)."""
        return trilinear.sample(arr, points, self.lo, self.dx, self._offset(a))

    def sample_velocity(self, points: np.ndarray) -> np.ndarray:
        """Grid velocity at ``points`` ((n, 3))."""
        if len(points) == 0:
            return np.zeros((0, 3))
        return trilinear.velocity(self.u, points, self.lo, self.dx)

    def sample_phi(self, points: np.ndarray) -> np.ndarray:
        return self.sample_array(self.phi, points, None) if len(points) else np.zeros(0)

    def splat(self, points: np.ndarray, values: np.ndarray, a: int) -> tuple[np.ndarray, np.ndarray]:
        """P2G onto the a-faces: (sum w, sum w value) per face (:func:`embrun.hybrid.trilinear.splat`)."""
        return trilinear.splat(points, values, self._face_shape(a), self.lo, self.dx, self._offset(a))

    # -- the grid step ---------------------------------------------------------------
    def advect(self, dt: float) -> None:
        """Semi-Lagrangian RK2 advection of the face velocities and the level set."""
        old = [u.copy() for u in self.u]
        items = [(old[a], self._offset(a), self._positions(a)) for a in range(3)]
        items.append((self.phi, self._offset(None), self._positions(None)))
        out = trilinear.advect_all(items, old, self.lo, self.dx, dt)
        for a in range(3):
            self.u[a] = out[a].reshape(self.u[a].shape)
        self.phi = out[3].reshape(self.dims)

    def _positions(self, a: int | None) -> wp.array:
        """The a-faces' (None: the cells') positions on the device, built once (the grid does
        not move)."""
        if a not in self._device_positions:
            host = self.centres() if a is None else self.face_positions(a)
            self._device_positions[a] = trilinear.device_points(host)
        return self._device_positions[a]

    def transfer(self, points: np.ndarray, velocities: np.ndarray, axes: tuple[int, ...] = (0, 1, 2)) -> None:
        """P2G onto the faces of ``axes``: each face's velocity becomes the weighted mean of the
        particles' and its own (advected) value, weighted ADVECTED_WEIGHT."""
        points = trilinear.device_points(points)  # (uploaded once for the splats)
        for a in axes:
            sw, swv = self.splat(points, velocities[:, a], a)
            self.u[a] = (swv + ADVECTED_WEIGHT * self.u[a]) / (sw + ADVECTED_WEIGHT)

    def add_momentum(self, points: np.ndarray, momentum: np.ndarray, density: float, a: int) -> None:
        """The a-components ``momentum`` ((n,)) given at ``points`` spread onto the a-faces by the
        trilinear weights: each face's velocity changes by its share over the mass of a cell of
        liquid (density dx^3), so the grid gains exactly the momentum given."""
        _, swm = self.splat(points, momentum, a)
        self.u[a] += swm / (density * self.dx**3)

    def add_gravity(self, gravity, dt: float, below: float | None = None) -> None:
        """Gravity on the faces; with ``below``, only on those more than ``below`` inside the
        liquid (phi < -below): the layer above carries its own weight elsewhere."""
        for a in range(3):
            if below is None:
                self.u[a] += dt * float(gravity[a])
            else:
                deep = self.sample_phi(self.face_positions(a)).reshape(self.u[a].shape) < -below
                self.u[a][deep] += dt * float(gravity[a])
        self.enforce_walls()

    def enforce_walls(self) -> None:
        """Free slip: no flow through the grid's sides nor into its solid cells."""
        for a in range(3):
            _face_slice(self.u[a], a, 0)[...] = 0.0
            _face_slice(self.u[a], a, -1)[...] = 0.0
            if self.solid.any():
                _interior(self.u[a], a)[_beside(self.solid, a)] = 0.0

    def project(self, dt: float, source: float, tol: float, max_iterations: int = 1000) -> None:
        """Make the liquid's velocity divergence equal ``source`` (1/s) with p = 0 at the
        free surface (ghost fluid), walls free slip."""
        liquid = (self.phi < 0.0) & ~self.solid
        if not liquid.any():
            self.pressure = np.zeros(self.dims)
            return
        op = _Operator(self.phi, liquid, self.solid)
        div = np.zeros(self.dims)
        for a in range(3):
            div += np.diff(self.u[a], axis=a) / self.dx
        b = np.where(liquid, (source - div) * self.dx * self.dx, 0.0)
        p, self.iterations = _pcg(op, b, liquid, tol, max_iterations)
        self.pressure = p
        for a in range(3):
            ghost = op.ghost_pressure(p, a)  # pressures either side of the interior a-faces
            if ghost is None:
                continue
            pi, pj, wet = ghost
            inner = _interior(self.u[a], a)
            inner -= np.where(wet, (pj - pi) / self.dx, 0.0)
        self.enforce_walls()

    def extrapolate(self) -> None:
        """Velocities of faces with no liquid cell beside them: the mean of valid neighbours,
        EXTRAPOLATION_LAYERS layers deep."""
        liquid = self.phi < 0.0
        for a in range(3):
            valid = np.zeros(self._face_shape(a), dtype=bool)
            _interior(valid, a)[...] = np.take(liquid, range(0, self.dims[a] - 1), axis=a) | np.take(
                liquid, range(1, self.dims[a]), axis=a)
            u = self.u[a]
            for _ in range(EXTRAPOLATION_LAYERS):
                total = np.zeros_like(u)
                count = np.zeros_like(u)
                # the six neighbours in turn (axis b, the one after then the one before):
                # slices of the arrays instead of rolled copies (a face at the array's edge has
                # no neighbour on that side: it adds nothing)
                for to, frm in _NEIGHBOURS:
                    total[to] += np.where(valid[frm], u[frm], 0.0)
                    count[to] += valid[frm]
                grow = ~valid & (count > 0)
                u[grow] = total[grow] / count[grow]
                valid |= grow
            self.u[a] = u
        self.enforce_walls()

    def max_speed(self) -> float:
        liquid = self.phi < 0.0
        best = 0.0
        for a in range(3):
            near = np.zeros(self._face_shape(a), dtype=bool)
            _interior(near, a)[...] = np.take(liquid, range(0, self.dims[a] - 1), axis=a) | np.take(
                liquid, range(1, self.dims[a]), axis=a)
            if near.any():
                best = max(best, float(np.max(np.abs(self.u[a][near]))))
        return best


def _shifted(b: int, shift: int) -> tuple[tuple[slice, ...], tuple[slice, ...]]:
    """(to, from) slices with np.roll(x, shift, b)[to] == x[from]: each entry's neighbour after
    it (shift -1) or before it (+1) along axis b, the entries at the edge left out."""
    to, frm = [slice(None)] * 3, [slice(None)] * 3
    to[b], frm[b] = (slice(1, None), slice(0, -1)) if shift == 1 else (slice(0, -1), slice(1, None))
    return tuple(to), tuple(frm)


#: the six neighbours of an array entry, in the order the extrapolation adds them
_NEIGHBOURS = [_shifted(b, shift) for b in range(3) for shift in (-1, 1)]


def _beside(cells: np.ndarray, a: int) -> np.ndarray:
    """The interior a-faces with a marked cell on either side."""
    n = cells.shape[a]
    return np.take(cells, range(0, n - 1), axis=a) | np.take(cells, range(1, n), axis=a)


def _face_slice(u: np.ndarray, a: int, k: int) -> np.ndarray:
    idx = [slice(None)] * 3
    idx[a] = k
    return u[tuple(idx)]


def _interior(u: np.ndarray, a: int) -> np.ndarray:
    """The interior a-faces (between two cells) as a view."""
    idx = [slice(None)] * 3
    idx[a] = slice(1, -1)
    return u[tuple(idx)]


class _Operator:
    """The pressure operator A (positive definite on the liquid cells): per interior face
    between liquid cells i, j: (p_i - p_j); liquid i beside air j: p_i / theta (ghost fluid);
    beside a solid cell: nothing."""

    def __init__(self, phi: np.ndarray, liquid: np.ndarray, solid: np.ndarray) -> None:
        self.liquid = liquid
        self.faces = []
        diag = np.zeros(phi.shape)
        for a in range(3):
            n = phi.shape[a]
            if n < 2:
                self.faces.append(None)
                continue
            li, lj = np.take(liquid, range(0, n - 1), axis=a), np.take(liquid, range(1, n), axis=a)
            fi, fj = np.take(phi, range(0, n - 1), axis=a), np.take(phi, range(1, n), axis=a)
            si, sj = np.take(solid, range(0, n - 1), axis=a), np.take(solid, range(1, n), axis=a)
            both = li & lj
            # ghost coefficients 1 / theta, theta = phi_liquid / (phi_liquid - phi_air); a solid
            # neighbour adds nothing (no flow through the face)
            gi = np.where(li & ~lj & ~sj, 1.0 / np.maximum(fi / np.minimum(fi - fj, -1e-30), THETA_MIN), 0.0)
            gj = np.where(lj & ~li & ~si, 1.0 / np.maximum(fj / np.minimum(fj - fi, -1e-30), THETA_MIN), 0.0)
            self.faces.append((both.astype(float), gi, gj))
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[a], hi[a] = slice(0, n - 1), slice(1, n)
            diag[tuple(lo)] += both + gi
            diag[tuple(hi)] += both + gj
        self.diag = np.where(liquid, np.maximum(diag, 1e-12), 1.0)

    def apply(self, p: np.ndarray) -> np.ndarray:
        out = np.zeros_like(p)
        for a, f in enumerate(self.faces):
            if f is None:
                continue
            both, gi, gj = f
            n = p.shape[a]
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[a], hi[a] = slice(0, n - 1), slice(1, n)
            pi, pj = p[tuple(lo)], p[tuple(hi)]
            flux = both * (pi - pj)
            out[tuple(lo)] += flux + gi * pi
            out[tuple(hi)] += -flux + gj * pj
        return np.where(self.liquid, out, 0.0)

    def ghost_pressure(self, p: np.ndarray, a: int):
        """(p_i, p_j, wet) on the interior a-faces: the pressures either side, the air side
        replaced by the ghost pressure -p (1 - theta) / theta; wet: a liquid cell beside."""
        f = self.faces[a]
        if f is None:
            return None
        both, gi, gj = f
        n = p.shape[a]
        li, lj = np.take(self.liquid, range(0, n - 1), axis=a), np.take(self.liquid, range(1, n), axis=a)
        pi, pj = np.take(p, range(0, n - 1), axis=a), np.take(p, range(1, n), axis=a)
        # ghost: p_air such that p_liquid - p_air = p_liquid / theta
        pj = np.where(li & ~lj, pi - gi * pi, pj)
        pi = np.where(lj & ~li, pj - gj * pj, pi)
        return pi, pj, li | lj


def _pcg(op: _Operator, b: np.ndarray, mask: np.ndarray, tol: float, max_iterations: int):
    """Jacobi-preconditioned conjugate gradients, relative residual ``tol``."""
    x = np.zeros_like(b)
    r = b.copy()
    norm_b = float(np.sqrt(np.sum(b * b)))
    if norm_b == 0.0:
        return x, 0
    z = r / op.diag
    d = z.copy()
    rz = float(np.sum(r * z))
    it = 0
    while it < max_iterations:
        ad = op.apply(d)
        alpha = rz / max(float(np.sum(d * ad)), 1e-300)
        x += alpha * d
        r -= alpha * ad
        it += 1
        if float(np.sqrt(np.sum(r * r))) <= tol * norm_b:
            break
        z = r / op.diag
        rz_new = float(np.sum(r * z))
        d = z + (rz_new / rz) * d
        rz = rz_new
    return np.where(mask, x, 0.0), it
