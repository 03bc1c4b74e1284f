"""Which particles of a frame are splash: outside the bulk and moving ballistically.

The bulk is a level set of the particles (Zhu & Bridson's, :mod:`embrun.grid.levelset`,
over a kernel of two particle spacings) built from the particles that have many neighbours.
A particle is a splash *candidate* in a frame when

- it lies outside the bulk's level set (phi > 0) and either by more than its radius or with
  few neighbours (fewer than ``min_neighbours`` within the kernel), and
- its acceleration over the last three frames (by its persistent ``id``) is within
  ``tolerance * |g|`` of gravity (free flight).

:class:`Classifier` carries the per-id history from frame to frame and applies the
hysteresis: a particle becomes splash after ``enter`` consecutive candidate frames and
bulk again after ``leave`` consecutive frames that are not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from embrun.grid.levelset import KERNEL_RADIUS, SURFACE_OFFSET, zhu_bridson_phi, zhu_bridson_weight
from embrun.launch import launch
from embrun.neighbors import CellGrid, GridInfo, cell_coord, support_row_range


@wp.kernel
def _bulk_fields(
    start: int,
    queries: wp.array(dtype=wp.vec3),
    sources: wp.array(dtype=wp.vec3),
    bulk: wp.array(dtype=wp.int32),
    grid: GridInfo,
    support: float,
    offset: float,
    count: wp.array(dtype=wp.int32),
    phi: wp.array(dtype=float),
):
    # Zhu-Bridson liquid level set of the bulk sources at each query, and the number of
    # sources (bulk or not) within the kernel support
    i = wp.tid() + start
    p = queries[i]
    c = cell_coord(p, grid)
    n = wp.int32(0)
    wsum = wp.float32(0.0)
    wx = wp.vec3(0.0, 0.0, 0.0)
    inv2 = 1.0 / (support * support)
    for row in range(9):
        slots = support_row_range(p, c, row, grid, support)
        k = slots[0]
        while k < slots[1]:
            q = sources[k]
            s2 = wp.length_sq(q - p) * inv2
            if s2 < 1.0:
                n += 1
                if bulk[k] != 0:
                    w = zhu_bridson_weight(s2)
                    wsum += w
                    wx += w * q
            k += 1
    count[i] = n
    phi[i] = zhu_bridson_phi(p, wx, wsum, offset, support)


class BulkField:
    """The bulk level set of one set of particles (spacing ``2 * radius``), queried at points."""

    def __init__(self, positions: np.ndarray, bulk: np.ndarray, radius: float,
                 lo, hi, device: str) -> None:
        spacing = 2.0 * radius
        self.support = KERNEL_RADIUS * spacing
        self.offset = SURFACE_OFFSET * spacing
        self.device = device
        n = len(positions)
        self.grid = CellGrid(lo, hi, self.support, max(n, 1), device)
        pos = wp.array(np.ascontiguousarray(positions, dtype=np.float32).reshape(-1, 3), dtype=wp.vec3,
                       device=device)
        flags = wp.array(np.ascontiguousarray(bulk, dtype=np.int32), dtype=wp.int32, device=device)
        self.grid.build(pos, n)
        self.grid.reorder(pos, flags)
        self.sources, self.bulk = pos, flags

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(neighbour count, phi) at ``points`` (N, 3)."""
        m = len(points)
        if m == 0:
            return np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.float32)
        q = wp.array(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3), dtype=wp.vec3,
                     device=self.device)
        count = wp.empty(m, dtype=wp.int32, device=self.device)
        phi = wp.empty(m, dtype=float, device=self.device)
        launch(_bulk_fields, m, [q, self.sources, self.bulk, self.grid.info, float(self.support),
                                 float(self.offset), count, phi], self.device, gather=True)
        return count.numpy(), phi.numpy()


def outside_bulk(positions: np.ndarray, radius: float, min_neighbours: int, lo, hi,
                 device: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(outside, bulk, phi) per particle: the bulk are the particles with at least
    ``min_neighbours`` neighbours, phi their level set at each particle, outside the
    particles with phi > 0 and either phi > radius or few neighbours."""
    everyone = BulkField(positions, np.ones(len(positions), dtype=np.int32), radius, lo, hi, device)
    count, _ = everyone.query(positions)
    bulk = count >= min_neighbours
    _, phi = BulkField(positions, bulk, radius, lo, hi, device).query(positions)
    outside = (phi > 0.0) & ((phi > radius) | ~bulk)
    return outside, bulk, phi


def match_ids(before: np.ndarray, now: np.ndarray) -> np.ndarray:
    """For each id in ``now`` its index in ``before`` (-1 where it is not there)."""
    if len(before) == 0:
        return np.full(len(now), -1, dtype=np.int64)
    order = np.argsort(before, kind="stable")
    k = np.minimum(np.searchsorted(before, now, sorter=order), len(before) - 1)
    idx = order[k]
    return np.where(before[idx] == now, idx, -1)


def take(a: np.ndarray, j: np.ndarray, fill) -> np.ndarray:
    """a[j] where j >= 0, ``fill`` where j is -1."""
    out = np.full((len(j), *a.shape[1:]), fill, dtype=np.result_type(a, np.asarray(fill)))
    k = j >= 0
    out[k] = a[j[k]]
    return out


@dataclass
class ClassifyParams:
    min_neighbours: int = 15   # fewer within two spacings: not bulk (a flat surface has ~23)
    tolerance: float = 0.25    # |a - g| <= tolerance |g|: ballistic
    enter: int = 2             # consecutive candidate frames to become splash
    leave: int = 3             # consecutive other frames to become bulk again


class Classifier:
    """Per-id history across frames (positions of the last two frames, streaks, state)."""

    def __init__(self, params: ClassifyParams, gravity: np.ndarray, fps: float) -> None:
        self.params = params
        self.gravity = np.asarray(gravity, dtype=np.float64)
        self.fps = float(fps)
        self.ids = np.zeros(0, dtype=np.int64)
        self.x1 = np.zeros((0, 3))            # position one frame ago
        self.x2 = np.zeros((0, 3))            # two frames ago (nan: unknown)
        self.streak = np.zeros(0, dtype=np.int64)   # > 0: candidate frames, < 0: other frames
        self.splash = np.zeros(0, dtype=bool)

    def ballistic(self, ids: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ballistic flag, index into the history or -1) per particle of this frame."""
        j = match_ids(self.ids, ids)
        x1, x2 = take(self.x1, j, np.nan), take(self.x2, j, np.nan)
        accel = (x - 2.0 * x1 + x2) * self.fps**2     # backward second difference
        err = np.linalg.norm(accel - self.gravity, axis=1)
        with np.errstate(invalid="ignore"):
            ok = err <= self.params.tolerance * np.linalg.norm(self.gravity)
        return ok & np.isfinite(err), j

    def update(self, ids: np.ndarray, x: np.ndarray, candidate: np.ndarray,
               j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance the history to this frame; return (splash, newly splash) per particle."""
        streak, was = take(self.streak, j, 0), take(self.splash, j, False)
        streak = np.where(candidate, np.maximum(streak, 0) + 1, np.minimum(streak, 0) - 1)
        splash = np.where(was, streak > -self.params.leave, streak >= self.params.enter)
        self.x2 = take(self.x1, j, np.nan)
        self.ids, self.x1 = ids.astype(np.int64), x.astype(np.float64)
        self.streak, self.splash = streak, splash
        return splash, splash & ~was

    def classify(self, ids: np.ndarray, x: np.ndarray, radius: float, lo, hi,
                 device: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One frame (ids, positions, particle radius, domain): (splash, newly splash, bulk)
        per particle, the history advanced to it."""
        ballistic, j = self.ballistic(ids, x)
        outside, bulk, _ = outside_bulk(x, radius, self.params.min_neighbours, lo, hi, device)
        splash, new = self.update(ids, x, outside & ballistic, j)
        return splash, new, bulk

    def state(self) -> dict[str, np.ndarray]:
        return {"ids": self.ids, "x1": self.x1, "x2": self.x2, "streak": self.streak, "splash": self.splash}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Take back a :meth:`state`."""
        self.ids, self.x1, self.x2 = (np.asarray(state[k]) for k in ("ids", "x1", "x2"))
        self.streak, self.splash = np.asarray(state["streak"]), np.asarray(state["splash"])
