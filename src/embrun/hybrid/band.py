"""Band maintenance: which particles are band, which are absorbed, where to seed, and where
the fictitious particles go.

Depth of a point = distance to the nearest *surface* band particle + r (a band particle is
at the surface where its density, fluid + walls + fictitious, is below SURFACE_DENSITY of
rest, with no fictitious neighbour: on the rest lattice only the top layer is). At each
maintenance, on the band and on the points of the domain's rest lattice (spacing d) shallower
than W + H (the only ones that can be seeded or join the floor):

- absorbed: band particles deeper than W + H (into the grid: their momentum is on it from
  this step's P2G);
- seeded: lattice points inside the liquid, at depth H .. W, with no band particle within
  COVER_SEED x d and no fictitious one within GAP x d (a hole in the band; the solver also asks
  for a low colour field there): new band particles with the grid's velocity, on the rest
  lattice;
- fictitious: a floor at depth W .. W + H below the surface, within the pair support of a band
  particle, on the rest lattice. Fictitious particles persist and move with the grid's
  velocity (moving boundaries); they are dropped where they leave the floor's region, and lattice
  points fill its gaps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: below this share of the rest density a band particle is at the surface (top layer of the
#: rest lattice: 0.85 with the cubic spline at support 4 r; the second layer 1.0)
SURFACE_DENSITY = 0.97
#: above this colour-gradient magnitude |sum_j m_j grad W_ij| H / rho0 (fluid, walls and
#: fictitious neighbours) a band particle is at the surface: 0.9 on the top layer of the rest
#: lattice, 0 below it; DFSPH packs surface particles to rest density in motion, so the
#: density test alone loses the surface there while the one-sided neighbourhood remains
SURFACE_GRADIENT = 0.4
#: a lattice point with a band particle within COVER_SEED x d is no hole in the band (a
#: disordered band leaves lattice points up to about 0.7 d from its particles)
COVER_SEED = 1.6
#: a fictitious particle with a band particle closer than OVERRUN x d is dropped
OVERRUN = 0.3
#: no new fictitious particle closer than GAP x d to a band or fictitious particle
GAP = 0.9
#: factors that keep a stop below / a reach above the threshold it stands for, by far more
#: than float32 rounding
_BELOW, _ABOVE = 1.0 - 1e-4, 1.0 + 1e-3
#: a band particle below the surface (more than a support deep, where the floor may be) with
#: fewer band neighbours than this share of its band + fictitious ones is enclosed by the floor
#: (at the band's inner edge the share is about one half)
ENCLOSED_SHARE = 0.25
#: a seed this many steps old or younger whose open side faces the grid's liquid
#: (:func:`open_to_grid_liquid`) is no surface particle: the floor reaches under a seed within
#: a maintenance or two (it then has fictitious neighbours, never surface)
SEED_GRACE = 3
#: the open side faces the grid's liquid where the level set a support out is this many
#: supports inside the liquid
OPEN_SIDE_DEPTH = 0.5


def surface_mask(rho: np.ndarray, rho0: float, fictitious_neighbours: np.ndarray | None = None,
                 gradient: np.ndarray | None = None) -> np.ndarray:
    """Band particles at the surface: density below SURFACE_DENSITY of rest or (given the
    dimensionless colour-gradient magnitude ``gradient``) a one-sided neighbourhood above
    SURFACE_GRADIENT, and no fictitious neighbour (one at the band's inner edge that lost part
    of the floor is not)."""
    low = rho < SURFACE_DENSITY * rho0
    if gradient is not None:
        low |= gradient > SURFACE_GRADIENT
    return low if fictitious_neighbours is None else low & (fictitious_neighbours == 0)


def open_to_grid_liquid(x: np.ndarray, gradient: np.ndarray, phi: Callable[[np.ndarray], np.ndarray],
                        H: float) -> np.ndarray:
    """Band particles at ``x`` whose open side, a support H out from the particle against the
    colour gradient ``gradient`` (sum_j grad W_ij: it points towards the neighbours), the
    level set ``phi`` (a sampler) holds more than OPEN_SIDE_DEPTH x H inside the liquid: their
    one-sided neighbourhood faces the grid's liquid, not a free surface."""
    norm = np.sqrt(np.einsum("ij,ij->i", gradient, gradient))
    outward = -gradient / np.maximum(norm, 1e-30)[:, None]
    return (norm > 0.0) & (phi(x + H * outward) < -OPEN_SIDE_DEPTH * H)


@dataclass
class Maintenance:
    """The band's geometry in metres: radius r, spacing d, support H, width W, pair reach."""

    r: float
    d: float
    H: float
    W: float
    reach: float

    def absorbed(self, depth: np.ndarray, phi_at: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """Band particles deeper than W + H, where the grid's level set agrees that they are
        deeper than W (a surface particle missed by the density test must not empty the band
        around it); ``phi_at(mask)``: the level set at the particles of a mask (asked only at
        the deep ones)."""
        deep = depth > self.W + self.H
        if deep.any():
            deep[deep] = phi_at(deep) < -self.W
        return deep

    def enclosed(self, phi_at: Callable[[np.ndarray], np.ndarray], band_neighbours: np.ndarray,
                 fictitious_neighbours: np.ndarray) -> np.ndarray:
        """Band particles more than a support inside the liquid's level set ``phi`` that the
        fictitious floor encloses (band neighbours fewer than ENCLOSED_SHARE of all): they
        belong to the grid. Their density
        solve has almost only boundary neighbours, which do not move with its pressure, so the
        DFSPH factor 1 / (|sum grad W|^2 + sum |grad W|^2) has nearly nothing to divide by and
        the particle shoots between the floor's particles (a seed that the band left behind,
        or one that a rising floor, kept down to a support deep, closed in). ``phi_at(mask)``:
        the level set at the particles of a mask (asked only where the share is low)."""
        band_neighbours = np.asarray(band_neighbours, dtype=np.float64)
        total = band_neighbours + np.asarray(fictitious_neighbours, dtype=np.float64)
        few = band_neighbours < ENCLOSED_SHARE * total
        if few.any():
            few[few] = phi_at(few) < -self.H
        return few

    @staticmethod
    def young_seed(seeded: np.ndarray, steps: int) -> np.ndarray:
        """Band particles seeded at most SEED_GRACE steps before the step after ``steps``
        (``seeded``: the step count after the seeding step, 0 for the particles sampled at the
        start)."""
        seeded = np.asarray(seeded)
        return (seeded > 0) & (steps + 1 - seeded <= SEED_GRACE)

    def classify(self, depth: np.ndarray, nearest_band: np.ndarray, nearest_fictitious: np.ndarray,
                 phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(seed, new fictitious) masks of lattice points: holes in the band, and gaps in the
        fictitious floor W .. W + H below the surface (no new one closer than GAP d to a band or
        fictitious particle: the floor never jumps into the band)."""
        seed = self._seed_room(nearest_band, nearest_fictitious, phi) & (depth >= self.H) & (depth < self.W)
        fict = (self._floor_room(nearest_band, nearest_fictitious, phi) & ~seed & (depth >= self.W)
                & (depth < self.W + self.H))
        return seed, fict

    def may_classify(self, nearest_band: np.ndarray, nearest_fictitious: np.ndarray,
                     phi: np.ndarray) -> np.ndarray:
        """Lattice points that :meth:`classify` may take at some depth (its tests without the
        depth): only these need one."""
        return (self._seed_room(nearest_band, nearest_fictitious, phi)
                | self._floor_room(nearest_band, nearest_fictitious, phi))

    def _seed_room(self, nearest_band: np.ndarray, nearest_fictitious: np.ndarray, phi: np.ndarray) -> np.ndarray:
        # a hole: inside the liquid, H / 2 .. W + d below the grid's surface, away from both kinds
        return ((phi < -0.5 * self.H) & (phi > -(self.W + self.d)) & (nearest_band >= COVER_SEED * self.d)
                & (nearest_fictitious >= GAP * self.d))

    def _floor_room(self, nearest_band: np.ndarray, nearest_fictitious: np.ndarray, phi: np.ndarray) -> np.ndarray:
        # a gap in the floor: inside the liquid, within the pair reach of the band, GAP d from both kinds
        return ((phi < 0.0) & (nearest_band < self.reach) & (nearest_band >= GAP * self.d)
                & (nearest_fictitious >= GAP * self.d))

    def fictitious_kept(self, depth: np.ndarray, nearest_band: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Fictitious particles that stay: inside the liquid, more than a support from the
        surface, within reach of the band and not overrun by a band particle (closer than
        OVERRUN d). The surface's own noise does not move the floor."""
        return ((phi < 0.0) & (depth >= self.H) & (nearest_band < self.reach + self.d)
                & (nearest_band >= OVERRUN * self.d))

    # The tests above compare distances with thresholds only. A nearest-point query that stops
    # at the first point closer than a stop, or looks no farther than a reach, gives the same
    # masks with these (a distance depth - r below the stop is below the threshold anyway;
    # one capped at the reach is above it):

    def band_depth_stop(self, blending: bool) -> float:
        """Band particles: blend_weight and absorbed read depths below W as below W; without
        the blend (its share 0) absorbed alone reads them, below W + H as below W + H."""
        return (self.W if blending else self.W + self.H) - self.r - 0.25 * self.d

    def lattice_depth_stop(self) -> float:
        """Lattice points: classify (and the candidates) read depths below H as below H."""
        return self.H - self.r - 0.25 * self.d

    def floor_depth_reach(self) -> float:
        """Fictitious particles: fictitious_kept reads depth only as below H or not."""
        return _ABOVE * (self.H - self.r)

    def kept_reach(self) -> float:
        """fictitious_kept reads nearest_band up to the pair reach + d (a query capped there
        fails its bound)."""
        return _ABOVE * (self.reach + self.d)

    def kept_stop(self) -> float:
        """fictitious_kept reads nearest_band below OVERRUN d as below it."""
        return _BELOW * OVERRUN * self.d

    def classify_stop(self) -> float:
        """classify: below GAP d neither mask takes a point (both ask nearest_band and
        nearest_fictitious >= GAP d)."""
        return _BELOW * GAP * self.d

    def blend_weight(self, depth: np.ndarray) -> np.ndarray:
        """Share of the grid velocity in a band particle's: 0 above W, 1 at W + H."""
        return np.clip((depth - self.W) / self.H, 0.0, 1.0)
