"""A coarse level set of the whole liquid stored in a frame file (the hybrid solver's grid part).

A solver that keeps part of its liquid on a grid rather than in particles returns
:func:`encode_levelset` from :meth:`embrun.solver.Solver.frame_fields`; the driver writes the
arrays into each frame (beside the per-step diagnostics, in ``Frame.steps``), and surfaces,
renders and exports read them back with :func:`decode_levelset`:

    grid_phi          (nx, ny, nz) float16  signed distance (m), negative inside the liquid
    grid_phi_origin   (3,) float64          the centre of cell (0, 0, 0)
    grid_phi_dx       () float64            the cell size (m)

float16 keeps about three significant digits: near the surface, where the level set is used,
that is far below a cell. Farther than ``NARROW_BAND`` cells from the surface only the sign is
kept (the distance is stored as that many cells): the far field then deflates to almost
nothing, and the writer deflates these grids (:mod:`embrun.io.sequence_writer`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from embrun.errors import SolverError

GRID_PHI = "grid_phi"
GRID_ORIGIN = "grid_phi_origin"
GRID_DX = "grid_phi_dx"
KEYS = (GRID_PHI, GRID_ORIGIN, GRID_DX)
#: cells from the surface within which the stored level set keeps its distances
NARROW_BAND = 4.0


def encode_levelset(phi: np.ndarray, origin: Any, dx: float, narrow_band: float = NARROW_BAND
                    ) -> dict[str, np.ndarray]:
    """The frame arrays of the level set ``phi`` (nx, ny, nz; m, negative inside) whose cell
    (0, 0, 0) is centred at ``origin`` and whose cells are ``dx`` wide. Distances beyond
    ``narrow_band`` cells are stored as that many cells, with their sign."""
    phi = np.asarray(phi)
    origin = np.asarray(origin, dtype=np.float64)
    why = _shape_problem({GRID_PHI: phi.shape, GRID_ORIGIN: origin.shape, GRID_DX: np.shape(dx)})
    why = why or _value_problem(phi, origin, np.float64(dx))
    if why is None and not narrow_band > 0:
        why = f"the narrow band must be > 0 cells, got {narrow_band}"
    if why is not None:
        raise SolverError(f"cannot store the grid level set: {why}")
    far = float(narrow_band) * float(dx)
    return {GRID_PHI: np.clip(phi, -far, far).astype(np.float16),
            GRID_ORIGIN: origin.copy(), GRID_DX: np.float64(dx)}


def _shape_problem(shapes: Mapping[str, tuple[int, ...]]) -> str | None:
    phi = shapes[GRID_PHI]
    if len(phi) != 3 or min(phi) < 1:
        return f"'{GRID_PHI}' has shape {phi}, not (nx, ny, nz) with every n >= 1"
    if tuple(shapes[GRID_ORIGIN]) != (3,):
        return f"'{GRID_ORIGIN}' has shape {tuple(shapes[GRID_ORIGIN])}, not (3,)"
    if tuple(shapes[GRID_DX]) not in ((), (1,)):
        return f"'{GRID_DX}' has shape {tuple(shapes[GRID_DX])}, not a single number"
    return None


def _value_problem(phi: np.ndarray, origin: np.ndarray, dx: np.ndarray) -> str | None:
    if phi.dtype.kind != "f" or np.isnan(phi).any():
        return f"'{GRID_PHI}' must hold floats without NaN"
    if not np.isfinite(origin).all():
        return f"'{GRID_ORIGIN}' must be 3 finite numbers, got {origin.tolist()}"
    step = float(np.asarray(dx).reshape(-1)[0])
    if not (np.isfinite(step) and step > 0):
        return f"'{GRID_DX}' must be a finite number > 0, got {step}"
    return None


def levelset_problem(shapes: Mapping[str, tuple[int, ...]], arrays: Mapping[str, np.ndarray] | None = None
                     ) -> str | None:
    """What is wrong with the grid level set of a frame (None: nothing, or the frame holds
    none): all three arrays or none, their shapes (``shapes`` by name, as the file's headers
    give them) and, with ``arrays``, their values."""
    present = [k for k in KEYS if k in shapes]
    if not present:
        return None
    missing = [k for k in KEYS if k not in shapes]
    if missing:
        return f"it holds '{present[0]}' but no '{missing[0]}' (a grid level set needs {', '.join(KEYS)})"
    why = _shape_problem(shapes)
    if why is None and arrays is not None:
        why = _value_problem(arrays[GRID_PHI], arrays[GRID_ORIGIN], arrays[GRID_DX])
    return why


@dataclass(frozen=True)
class GridLevelSet:
    """A frame's grid level set: ``phi`` (nx, ny, nz) float32 at the cell centres
    ``origin + dx * (i, j, k)``."""

    phi: np.ndarray
    origin: np.ndarray
    dx: float

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.phi.shape  # type: ignore[return-value]

    @property
    def lower(self) -> np.ndarray:
        """The lower corner of the grid's cells."""
        return self.origin - 0.5 * self.dx

    @property
    def upper(self) -> np.ndarray:
        """The upper corner of the grid's cells."""
        return self.origin + (np.asarray(self.phi.shape) - 0.5) * self.dx

    def sample(self, points: np.ndarray) -> np.ndarray:
        """phi at ``points`` (N, 3), trilinear between cell centres, float32. Between the
        outer centres and the grid's sides the outer cells' gradient continues (linear
        extrapolation: a free surface in the last half cell stays where it is); beyond the
        sides the nearest point on them is sampled and the distance to it added (outside the
        grid reads as farther from the liquid)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = np.asarray(self.phi.shape)
        u = (p - self.origin) / self.dx
        uc = np.clip(u, -0.5, n - 0.5)
        outside = np.linalg.norm(p - np.clip(p, self.lower, self.upper), axis=1)
        i0 = np.clip(np.floor(uc).astype(np.int64), 0, np.maximum(n - 2, 0))
        f = uc - i0  # in -0.5 .. 1.5 at the outer cells
        i1 = np.minimum(i0 + 1, n - 1)
        out = np.zeros(len(p))
        for corner in range(8):
            bits = [(corner >> a) & 1 for a in range(3)]
            idx = tuple(np.where(b, i1[:, a], i0[:, a]) for a, b in enumerate(bits))
            w = np.prod([np.where(b, f[:, a], 1.0 - f[:, a]) for a, b in enumerate(bits)], axis=0)
            out += w * self.phi[idx]
        return (out + outside).astype(np.float32)

    def liquid_points(self, spacing: float, below: float = 0.0, taken: np.ndarray | None = None) -> np.ndarray:
        """Points of a cubic lattice of ``spacing`` centred in the grid's box where
        phi < -``below``, float32 (N, 3): the grid's liquid as particles. A lattice point whose
        lattice cell holds one of the points ``taken`` (particles already there) is left out."""
        # (the tolerance: a box of exactly n spacings holds n points despite rounding)
        count = np.maximum(np.floor((self.upper - self.lower) / spacing * (1 + 1e-9)).astype(np.int64), 1)
        start = self.lower + 0.5 * (self.upper - self.lower - (count - 1) * spacing)
        axes = [start[a] + spacing * np.arange(count[a]) for a in range(3)]
        held = np.zeros(0, np.int64)
        if taken is not None and len(taken):
            cell = np.rint((np.asarray(taken, np.float64) - start) / spacing).astype(np.int64)
            inside = np.all((cell >= 0) & (cell < count), axis=1)
            held = np.unique(np.ravel_multi_index(cell[inside].T, count))
        out = []
        for i, x in enumerate(axes[0]):  # one plane at a time keeps the memory at one plane of points
            plane = np.stack(np.meshgrid([x], axes[1], axes[2], indexing="ij"), -1).reshape(-1, 3)
            keys = i * count[1] * count[2] + np.arange(len(plane))
            out.append(plane[(self.sample(plane) < -below) & ~np.isin(keys, held)])
        return np.concatenate(out).astype(np.float32)


def decode_levelset(frame: Any) -> GridLevelSet | None:
    """The grid level set a frame holds (in its ``steps``), None when it holds none. The
    frame reader has checked it (:func:`levelset_problem`)."""
    steps = frame.steps
    if GRID_PHI not in steps:
        return None
    return GridLevelSet(phi=np.asarray(steps[GRID_PHI], dtype=np.float32),
                        origin=np.asarray(steps[GRID_ORIGIN], dtype=np.float64).reshape(3),
                        dx=float(np.asarray(steps[GRID_DX]).reshape(-1)[0]))
