"""Liquid volume of the hybrid solver and its correction.

The measure: on the domain's rest lattice (spacing d, extended by a support beyond the
walls), a lattice point counts one cell d^3 where the whole liquid's level set is more than
a support H inside (the deep liquid: grid, fictitious floor and the band's interior), and
elsewhere the band particles' colour field there (a point beyond a wall: none where the
point inside next to it is deep), sum_j V_j W(p - x_j) (the band's top
support and anything above the level set's surface). With V_j = 1 / (the kernel's lattice
sum) every band particle's colour field sums to one lattice cell over the lattice, so the
measure is the band's N d^3 plus the grid's liquid outside the band, and moving the level
set's -H contour inside the band (where the colour field is one) leaves it unchanged: the
coarse grid's blurred surface does not enter it. Coarse cells whose 3 x 3 x 3 block of
centres is all deeper than the contour (so every point in them is) count their lattice
points at once, cells whose block is all more than 2 H outside are skipped, the rest are
sampled point by point. The same function reads a frame (its level
set and band particles), so the solver's figure and the frames' agree.

The band and the grid exchange liquid (absorb, seed), so neither part is conserved alone;
the sum drifts with the coarse projection's and the maintenance's errors. The correction
(as :mod:`embrun.grid.reseed`'s density correction, as a divergence source in the grid's
pressure solve): a uniform source s = -RATE (V - V0) / (V_grid dt) in the liquid cells
takes a share RATE of the error out per step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from embrun.hybrid.queries import PointSet
from embrun.io.grid_levelset import decode_levelset
from embrun.particles import ParticleKind
from embrun.scene import Scene
from embrun.sph.kernels import lattice_density_sum
from embrun.sph.particles import SPHConstants

#: share of the volume error corrected per step
RATE = 0.02


def _axis(lo: float, hi: float, d: float, H: float, cell_lo: float, dx: float, cells: int):
    """The lattice coordinates lo + (k + 1/2) d along one axis, a support beyond the walls,
    their coarse cell (clipped to the grid) and whether they lie inside the domain."""
    n = int(round((hi - lo) / d))
    m = int(np.ceil(H / d))
    c = lo + d * (0.5 + np.arange(-m, n + m))
    cell = np.clip(np.floor((c - cell_lo) / dx).astype(np.int64), 0, cells - 1)
    return c, cell, (c > lo) & (c < hi)


def _block(phi: np.ndarray, pick) -> np.ndarray:
    """Per cell, ``pick`` (np.maximum / np.minimum) of phi over its 3 x 3 x 3 block of cells."""
    out = phi.copy()
    for a in range(3):
        pad = [(0, 0)] * 3
        pad[a] = (1, 1)
        p = np.pad(out, pad, mode="edge")
        n = phi.shape[a]
        out = pick(pick(np.take(p, range(0, n), axis=a), np.take(p, range(1, n + 1), axis=a)),
                   np.take(p, range(2, n + 2), axis=a))
    return out


def liquid_volume(phi: np.ndarray, cell_lo: np.ndarray, dx: float, lo: np.ndarray, hi: np.ndarray, d: float,
                  H: float, sample: Callable[[np.ndarray], np.ndarray],
                  band_fraction: Callable[[np.ndarray], np.ndarray]) -> float:
    """The liquid volume (m^3) of the module notes: ``phi`` at the coarse cell centres (cell
    (0,0,0) from ``cell_lo``, cells ``dx``), the domain lo..hi, ``sample(points)`` the level set
    at points, ``band_fraction(points)`` the band's colour field there."""
    phi = np.asarray(phi, np.float64)
    axes = [_axis(lo[a], hi[a], d, H, cell_lo[a], dx, phi.shape[a]) for a in range(3)]
    # a point's trilinear phi mixes the centres of its cell's 3 x 3 x 3 block
    deep_cell = _block(phi, np.maximum) < -H
    near_cell = ~deep_cell & (_block(phi, np.minimum) < 2.0 * H)
    # deep cells: their lattice points inside the domain, at once
    per_axis = [np.bincount(cell[inside], minlength=phi.shape[a]) for a, (_, cell, inside) in enumerate(axes)]
    total = float(np.einsum("i,j,k,ijk->", *per_axis, deep_cell.astype(np.float64)))
    # the others within the band's reach: point by point
    i, j, k = np.nonzero(near_cell[np.ix_(axes[0][1], axes[1][1], axes[2][1])])
    if len(i) == 0:
        return total * d**3
    pts = np.stack([axes[0][0][i], axes[1][0][j], axes[2][0][k]], axis=1)
    inside = axes[0][2][i] & axes[1][2][j] & axes[2][2][k]
    # a point beyond a wall belongs to the lattice point inside next to it: the colour
    # field that spills there from deep particles is theirs, already counted
    deep = sample(np.clip(pts, lo + 0.5 * d, hi - 0.5 * d)) < -H
    total += float(np.sum(deep & inside))
    if (~deep).any():
        total += float(np.sum(band_fraction(pts[~deep])))
    return total * d**3


def band_fraction(band: np.ndarray, scene: Scene, device: str) -> Callable[[np.ndarray], np.ndarray]:
    """The colour field of the band particles ``band`` (n, 3) of ``scene``: points -> sum_j V_j
    W(p - x_j), V_j = 1 / (the kernel's lattice sum at spacing d)."""
    c = SPHConstants.of(scene)
    lo, hi = np.asarray(scene.domain.min, np.float64), np.asarray(scene.domain.max, np.float64)
    points = PointSet(band, lo - c.H, hi + c.H, c.H, device)
    volume = 1.0 / lattice_density_sum(2.0 * c.r, c.H, scene.solver.kernel)
    return lambda p: points.volume_fraction(p, volume, c.H, c.kind)


def frame_liquid_volume(frame: Any, scene: Scene, device: str = "cpu") -> float:
    """:func:`liquid_volume` of a frame of a hybrid run of ``scene``: its band particles (the
    fictitious ones left out) and its grid level set."""
    x = np.asarray(frame.position, np.float64).reshape(-1, 3)
    if "kind" in frame:
        x = x[np.asarray(frame["kind"]) != int(ParticleKind.FICTITIOUS)]
    levelset = decode_levelset(frame)
    c = SPHConstants.of(scene)
    lo, hi = np.asarray(scene.domain.min, np.float64), np.asarray(scene.domain.max, np.float64)
    return liquid_volume(levelset.phi, levelset.lower, levelset.dx, lo, hi, 2.0 * c.r, c.H, levelset.sample,
                         band_fraction(x, scene, device))


def correction_source(volume: float, target: float, grid_liquid_volume: float, dt: float) -> float:
    """The divergence (1/s) in the grid's liquid cells that moves ``volume`` RATE of the way
    to ``target`` over dt."""
    if target <= 0.0 or grid_liquid_volume <= 0.0 or dt <= 0.0:
        return 0.0
    return -RATE * (volume - target) / (grid_liquid_volume * dt)
