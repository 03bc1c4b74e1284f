"""The fine particles' re-entries as sources of the surface waves (:mod:`embrun.splash.waves`).

One height field over the domain's horizontal extent, with the defaults of
:func:`~embrun.splash.waves.droplet_wave_defaults` for droplets of the fine particles' size.
Per frame: the calm cells (under bulk particles all slower than ``quiet_speed``) carry waves,
the others relax (``set_active``); the field steps over the frame's time; each re-entry adds
its vertical impulse per unit density (volume x vertical velocity) where it landed.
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


class WaveCoupling:
    """The wave field of one post-process run, fed by its re-entries."""

    def __init__(self, params: WaveParams, domain: dict, up_axis: int, fine_radius: float,
                 device: str) -> None:
        self.params, self.up = params, up_axis
        self.axes = [a for a in range(3) if a != up_axis]
        lo = np.asarray(domain["min"], dtype=np.float64)[self.axes]
        hi = np.asarray(domain["max"], dtype=np.float64)[self.axes]
        d = droplet_wave_defaults(2.0 * fine_radius, params.diameters_per_wavelength, params.cells_per_wavelength)
        cell = max(d.cell, math.sqrt(float(np.prod(hi - lo)) / MAX_WAVE_CELLS))
        self.waves = HeightFieldWaves(tuple(lo), tuple(hi), cell, d.wave_speed, d.damping, device, up_axis)

    def advance(self, dt: float, bulk_x: np.ndarray, bulk_v: np.ndarray, at: np.ndarray,
                volume: np.ndarray, velocity: np.ndarray) -> float:
        """Step the waves by ``dt`` over the calm cells of this frame's bulk, then add the
        re-entries at ``at`` (their volumes and velocities); return the wave energy."""
        w = self.waves
        cells = np.floor((bulk_x[:, self.axes] - w.lo) / w.cell).astype(np.int64)
        cells = np.clip(cells, 0, np.array(w.shape) - 1)
        fastest = np.full(w.shape, np.inf)
        covered = np.zeros(w.shape, dtype=bool)
        covered[cells[:, 0], cells[:, 1]] = True
        fastest[covered] = 0.0
        np.maximum.at(fastest, (cells[:, 0], cells[:, 1]), np.linalg.norm(bulk_v, axis=1))
        w.set_active(fastest < self.params.quiet_speed)
        w.step(dt)
        if len(at):
            w.add_sources(at[:, self.axes], volume * velocity[:, self.up])
        return w.energy()

    def grid(self) -> np.ndarray:
        """[lo_a, lo_b, cell] of the height field (its horizontal axes in increasing order)."""
        return np.array([*self.waves.lo, self.waves.cell])
