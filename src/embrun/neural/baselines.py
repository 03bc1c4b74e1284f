"""Non-learned upsampling of an LR particle into ``k`` children (the benchmark's references and
the network's starting point).

- :func:`sub_lattice`: the offsets (in LR radii) of a ``m x m x m`` sub-lattice filling the
  particle's cube of side 2 radii (``k = m^3``; for k = 8 the centres of its eight octants,
  where an HR run of half the radius places its particles);
- :func:`lattice_children`: each particle's children on the sub-lattice, carried with it (so
  moved with the LR velocity);
- :func:`naive_children`: ``k`` children uniformly at random in each particle's cube.
"""

from __future__ import annotations

import numpy as np


def sub_lattice(k: int) -> np.ndarray:
    """(k, 3) float32 offsets in LR radii, x fastest."""
    m = round(k ** (1 / 3))
    if m**3 != k:
        raise ValueError(f"children must be a cube number, got {k}")
    c = (np.arange(m) + 0.5) * (2.0 / m) - 1.0
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1).astype(np.float32)


def lattice_children(position: np.ndarray, radius: float, k: int = 8) -> np.ndarray:
    """(N * k, 3): the sub-lattice children of every particle (particle-major)."""
    return (np.asarray(position, np.float64)[:, None, :] + sub_lattice(k)[None] * radius).reshape(-1, 3)


def naive_children(position: np.ndarray, radius: float, k: int, rng: np.random.Generator) -> np.ndarray:
    """(N * k, 3): k children uniformly in each particle's cube (side 2 radii)."""
    x = np.asarray(position, np.float64)
    return (x[:, None, :] + rng.uniform(-radius, radius, size=(len(x), k, 3))).reshape(-1, 3)
