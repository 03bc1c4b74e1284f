"""The fine particles' re-entries as sources of the surface waves (:mod:`embrun.splash.waves`).

One height field over the domain's horizontal extent, with the defaults of
:func:`~embrun.splash.waves.droplet_wave_defaults` for droplets of the fine particles' size.
Per frame: the calm cells carry waves, the others relax (``set_active``): a cell is calm
where bulk particles cover it and all of those are slower than ``quiet_speed`` (each bulk
particle covers the cells within its lattice cell, a square of side 2 r about it, so that a
pool of particles covers the grid without gaps however fine its cells); the field steps over
the frame's time; each re-entry adds ``source_strength`` x its vertical impulse per unit
density (volume x vertical velocity) where it landed. ``wave_speed`` and ``damping`` replace
the capillary-gravity defaults where given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from embrun.splash.waves import HeightFieldWaves, droplet_wave_defaults

#: the most cells of a wave grid (a coarser cell beyond)
MAX_WAVE_CELLS = 2_000_000


@dataclass
class WaveParams:
    enabled: bool = True
    quiet_speed: float = 0.25            # m/s: bulk slower than this carries waves
    diameters_per_wavelength: float = 4.0
    cells_per_wavelength: float = 8.0
    wave_speed: float | None = None      # m/s; None: the capillary-gravity speed of the design wave
    damping: float | None = None         # 1/s; None: its viscous damping 4 nu k^2
    source_strength: float = 1.0         # x each re-entry's impulse


class WaveCoupling:
    """The wave field of one post-process run, fed by its re-entries."""

    def __init__(self, params: WaveParams, domain: dict, up_axis: int, fine_radius: float,
                 device: str, radius: float) -> None:
        self.params, self.up, self.radius = params, up_axis, float(radius)
        self.axes = [a for a in range(3) if a != up_axis]
        lo = np.asarray(domain["min"], dtype=np.float64)[self.axes]
        hi = np.asarray(domain["max"], dtype=np.float64)[self.axes]
        d = droplet_wave_defaults(2.0 * fine_radius, params.diameters_per_wavelength, params.cells_per_wavelength)
        cell = max(d.cell, math.sqrt(float(np.prod(hi - lo)) / MAX_WAVE_CELLS))
        speed = d.wave_speed if params.wave_speed is None else params.wave_speed
        damping = d.damping if params.damping is None else params.damping
        self.waves = HeightFieldWaves(tuple(lo), tuple(hi), cell, speed, damping, device, up_axis)

    def advance(self, dt: float, bulk_x: np.ndarray, bulk_v: np.ndarray, at: np.ndarray,
                volume: np.ndarray, velocity: np.ndarray) -> float:
        """Step the waves by ``dt`` over the calm cells of this frame's bulk, then add the
        re-entries at ``at`` (their volumes and velocities); return the wave energy."""
        w = self.waves
        w.set_active(self.calm(bulk_x, bulk_v))
        w.step(dt)
        if len(at):
            w.add_sources(at[:, self.axes], self.params.source_strength * volume * velocity[:, self.up])
        return w.energy()

    def calm(self, bulk_x: np.ndarray, bulk_v: np.ndarray) -> np.ndarray:
        """(nx, nz) bools: the cells the bulk covers (each particle its own cell and those whose
        centres lie in the square of side 2 r about it) where every covering particle is slower
        than ``quiet_speed``."""
        w = self.waves
        shape = np.array(w.shape)
        # the cells whose centres lie within r of the particle along each axis, and its own
        # (where the cells are coarser than the particles)
        xz = bulk_x[:, self.axes]
        own = np.floor((xz - w.lo) / w.cell).astype(np.int64)
        first = np.minimum(np.ceil((xz - self.radius - w.lo) / w.cell - 0.5).astype(np.int64), own)
        last = np.maximum(np.floor((xz + self.radius - w.lo) / w.cell - 0.5).astype(np.int64), own)
        speed = np.linalg.norm(bulk_v, axis=1)
        fastest = np.zeros(w.shape)
        covered = np.zeros(w.shape, dtype=bool)
        span = int(np.max(last - first, initial=-1)) + 1
        for da in range(span):
            for db in range(span):
                c = first + (da, db)
                ok = np.all((c <= last) & (c >= 0) & (c < shape), axis=1)
                covered[c[ok, 0], c[ok, 1]] = True
                np.maximum.at(fastest, (c[ok, 0], c[ok, 1]), speed[ok])
        return covered & (fastest < self.params.quiet_speed)

    def grid(self) -> np.ndarray:
        """[lo_a, lo_b, cell] of the height field (its horizontal axes in increasing order)."""
        return np.array([*self.waves.lo, self.waves.cell])
