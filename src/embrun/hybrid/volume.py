"""Liquid volume of the hybrid solver and its correction.

Volume = band particles x their lattice volume d^3 + the grid's liquid deeper than the band
(phi < -W, cell fractions from the coarse level set). The band and the grid exchange
liquid (absorb, seed), so neither part is conserved alone; the sum drifts with the
coarse projection's and the maintenance's errors. The correction (as
:mod:`embrun.grid.reseed`'s density correction, as a divergence source in the grid's
pressure solve): a uniform source s = -RATE (V - V0) / (V_grid dt) in the liquid cells
takes a share RATE of the error out per step.
"""

from __future__ import annotations

#: share of the volume error corrected per step
RATE = 0.02


def total_volume(num_band: int, particle_volume: float, grid_volume_below_band: float) -> float:
    """Band + grid liquid volume (m^3)."""
    return num_band * particle_volume + grid_volume_below_band


def correction_source(volume: float, target: float, grid_liquid_volume: float, dt: float) -> float:
    """The divergence (1/s) in the grid's liquid cells that moves ``volume`` RATE of the way
    to ``target`` over dt."""
    if target <= 0.0 or grid_liquid_volume <= 0.0 or dt <= 0.0:
        return 0.0
    return -RATE * (volume - target) / (grid_liquid_volume * dt)
