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
#: a band particle below the surface (more than a support deep, where the floor may be) with
#: fewer band neighbours than this share of its band + fictitious ones is enclosed by the floor
#: (at the band's inner edge the share is about one half)
ENCLOSED_SHARE = 0.25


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


@dataclass
class Maintenance:
    """The band's geometry in metres: radius r, spacing d, support H, width W, pair reach."""

    r: float
    d: float
    H: float
    W: float
    reach: float

    def absorbed(self, depth: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Band particles deeper than W + H, where the grid's level set agrees that they are
        deeper than W (a surface particle missed by the density test must not empty the band
        around it)."""
        return (depth > self.W + self.H) & (phi < -self.W)

    def enclosed(self, phi: np.ndarray, band_neighbours: np.ndarray,
                 fictitious_neighbours: np.ndarray) -> np.ndarray:
        """Band particles more than a support inside the liquid's level set ``phi`` that the
        fictitious floor encloses (band neighbours fewer than ENCLOSED_SHARE of all): they
        belong to the grid. Their density
        solve has almost only boundary neighbours, which do not move with its pressure, so the
        DFSPH factor 1 / (|sum grad W|^2 + sum |grad W|^2) has nearly nothing to divide by and
        the particle shoots between the floor's particles (a seed that the band left behind,
        or one that a rising floor, kept down to a support deep, closed in)."""
        band_neighbours = np.asarray(band_neighbours, dtype=np.float64)
        total = band_neighbours + np.asarray(fictitious_neighbours, dtype=np.float64)
        return (phi < -self.H) & (band_neighbours < ENCLOSED_SHARE * total)

    def classify(self, depth: np.ndarray, nearest_band: np.ndarray, nearest_fictitious: np.ndarray,
                 phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(seed, new fictitious) masks of lattice points: holes in the band, and gaps in the
        fictitious floor W .. W + H below the surface (no new one closer than GAP d to a band or
        fictitious particle: the floor never jumps into the band)."""
        inside = phi < 0.0
        seed = ((phi < -0.5 * self.H) & (phi > -(self.W + self.d)) & (nearest_band >= COVER_SEED * self.d)
                & (nearest_fictitious >= GAP * self.d) & (depth >= self.H) & (depth < self.W))
        fict = (inside & ~seed & (depth >= self.W) & (depth < self.W + self.H) & (nearest_band < self.reach)
                & (nearest_band >= GAP * self.d) & (nearest_fictitious >= GAP * self.d))
        return seed, fict

    def fictitious_kept(self, depth: np.ndarray, nearest_band: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Fictitious particles that stay: inside the liquid, more than a support from the
        surface, within reach of the band and not overrun by a band particle (closer than
        OVERRUN d). The surface's own noise does not move the floor."""
        return ((phi < 0.0) & (depth >= self.H) & (nearest_band < self.reach + self.d)
                & (nearest_band >= OVERRUN * self.d))

    def blend_weight(self, depth: np.ndarray) -> np.ndarray:
        """Share of the grid velocity in a band particle's: 0 above W, 1 at W + H."""
        return np.clip((depth - self.W) / self.H, 0.0, 1.0)
