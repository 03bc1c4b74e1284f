"""The fictitious particles: a floor under the band, kept from the coarse grid each step.

They are lattice points (spacing ``spacing``) inside the liquid W .. W + H below the surface,
within reach of a band particle (so they take part in its sums); see
:mod:`embrun.hybrid.band` for how the floor is kept. Mass = their lattice volume x rest
density, support ``h``; their velocity is the grid's (G2P) and is held fixed through the
band's solve: to the band they are moving boundaries. At ``spacing`` = the band's spacing they are as light as band
particles; at the coarse spacing heavy ones (two-scale sums, :mod:`embrun.hybrid.two_scale`).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.neighbors import CellGrid


class FictitiousLayer:
    """Positions, velocities, masses and supports of the fictitious particles, sorted in a
    cell grid of cell :meth:`reach` (rebuilt at every :meth:`set`)."""

    def __init__(self, lo, hi, spacing: float, mass: float, h: float, H_band: float, device: str) -> None:
        self.lo, self.hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        self.spacing = float(spacing)
        self.particle_mass = float(mass)
        self.support = float(h)
        self.device = device
        self.n = 0
        self.capacity = 0
        self._H_band = float(H_band)
        self._allocate(1024)

    def reach(self, H_band: float) -> float:
        """The largest pair support (H + h) / 2 between a band particle and a fictitious one."""
        return 0.5 * (float(H_band) + self.support)

    def _allocate(self, capacity: int) -> None:
        self.capacity = int(capacity)
        dev = self.device
        self.x = wp.zeros(self.capacity, dtype=wp.vec3, device=dev)
        self.v = wp.zeros(self.capacity, dtype=wp.vec3, device=dev)
        self.mass = wp.full(self.capacity, self.particle_mass, dtype=float, device=dev)
        self.h = wp.full(self.capacity, self.support, dtype=float, device=dev)
        self.cells = CellGrid(self.lo - self.reach(self._H_band), self.hi + self.reach(self._H_band),
                              self.reach(self._H_band), self.capacity, dev)

    def set(self, x: np.ndarray, v: np.ndarray) -> None:
        """Replace the layer by the particles at ``x`` moving with ``v`` (host (n, 3) arrays)."""
        n = len(x)
        if n > self.capacity:
            self._allocate(int(1.5 * n) + 1024)
        self.n = n
        if n == 0:
            return
        self.x.assign(padded(x, self.capacity))
        self.v.assign(padded(v, self.capacity))
        self.cells.build(self.x, n)
        self.cells.reorder(self.x, self.v)

    def set_velocity(self, v: np.ndarray) -> None:
        """New velocities of the particles in place (host (n, 3), in the order of :meth:`host`)."""
        if self.n:
            self.v.assign(padded(v, self.capacity))

    def host(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions, velocities) in cell order, host copies."""
        return self.x.numpy()[: self.n].copy(), self.v.numpy()[: self.n].copy()


def padded(a: np.ndarray, capacity: int) -> np.ndarray:
    """(capacity, 3) float32 host array: ``a`` in the first rows, zeros after."""
    out = np.zeros((capacity, 3), dtype=np.float32)
    out[: len(a)] = a
    return out
