"""Key events of a run and the monotone time warp that pairs the frames of two runs.

Per frame (:func:`features`), all independent of the resolution:

- ``front``: the liquid's front along the dominant horizontal axis (the one along which the
  99th percentile moves furthest over the run; towards where it moves), in domain lengths;
- ``components``: the connected pieces of the liquid (cells of 4 particle radii holding a
  particle, 6-connected; pieces of fewer than 3 particles are spray and not counted);
- ``energy``: specific kinetic energy, the mass-weighted mean of |v|^2 / 2;
- ``above``: the fraction of the particles above a level (default: the 90th percentile
  of the heights in the last frame, the resting surface).

Events (:func:`events`), each at a sub-frame time: ``impact`` (a peak of the energy, the
moment before liquid hits the floor or a wall and slows), ``wall`` (the front first reaching
95 % of its furthest), ``crown`` (a peak of the volume above the level), ``merge`` (the
number of pieces dropping for good). Peaks are local maxima standing at least a tenth of
the feature's range above the lower of their two neighbouring minima; their time is that of
the parabola through the three samples.

:func:`time_warp` pairs events of one kind in the two runs, the nearest in time first and
none further apart than a quarter of the run (:func:`match_events`), keeps the pairs whose
order agrees, and interpolates linearly through (0, 0) and them; past the last one the
offset is kept. The warp is monotone and clamped to B's time span.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from embrun.io.sequence import Frame, Sequence
from embrun.surface_measures import voxel_labels

EVENT_KINDS = ("impact", "wall", "crown", "merge")
#: least particles in a piece of liquid that counts as one (fewer: spray)
MIN_PIECE = 3
#: a peak stands at least this fraction of the feature's range above its neighbouring minima
PROMINENCE = 0.1
#: events of two runs further apart than this fraction of run A's duration are not paired
MAX_SHIFT = 0.25


@dataclass
class Features:
    """Per-frame features of a run (module notes), with the axis and level they used."""

    times: np.ndarray
    front: np.ndarray
    components: np.ndarray
    energy: np.ndarray
    above: np.ndarray
    axis: int
    direction: float
    level: float


@dataclass
class Event:
    kind: str
    time: float


def _up(seq: Sequence) -> int:
    return 2 if str(seq.meta.get("up_axis", "y")) == "z" else 1


def count_pieces(positions: np.ndarray, cell: float, min_particles: int = MIN_PIECE) -> int:
    """Connected pieces (6-connected occupied cells of size ``cell``) of at least
    ``min_particles`` particles."""
    if len(positions) == 0:
        return 0
    idx = np.floor((positions - positions.min(0)) / cell).astype(np.int64)
    occupied = np.zeros(tuple(idx.max(0) + 1), bool)
    occupied[tuple(idx.T)] = True
    per_particle = voxel_labels(occupied, faces_only=True)[tuple(idx.T)]
    _, sizes = np.unique(per_particle, return_counts=True)
    return int(np.count_nonzero(sizes >= min_particles))


def _energy(frame: Frame) -> float:
    if "velocity" not in frame or len(frame) == 0:
        return 0.0
    v = frame.velocity.astype(np.float64)
    e = 0.5 * np.einsum("ij,ij->i", v, v)
    if "mass" in frame:
        m = frame["mass"].astype(np.float64)
        return float(np.sum(m * e) / max(np.sum(m), 1e-300))
    return float(e.mean())


def features(seq: Sequence, axis: int | None = None, direction: float | None = None,
             level: float | None = None) -> Features:
    """The per-frame features of ``seq``; ``axis``, ``direction`` and ``level`` default to
    the run's own (give another run's to compare the two on the same terms)."""
    frames = list(seq)
    up = _up(seq)
    lo, hi = seq.bounds
    horizontal = [a for a in range(3) if a != up]
    if axis is None:
        ranges = []
        for a in horizontal:
            p99 = np.array([np.percentile(f.position[:, a], 99) if len(f) else 0.0 for f in frames])
            p1 = np.array([np.percentile(f.position[:, a], 1) if len(f) else 0.0 for f in frames])
            ranges.append((np.ptp(p99), 1.0, a) if np.ptp(p99) >= np.ptp(p1) else (np.ptp(p1), -1.0, a))
        _, direction, axis = max(ranges, key=lambda r: r[0])
    direction = 1.0 if direction is None else direction
    if level is None:
        last = frames[-1].position[:, up] if len(frames[-1]) else np.zeros(1)
        level = float(np.percentile(last, 90))
    length = float(hi[axis] - lo[axis])
    q = 99 if direction > 0 else 1
    front = np.array([direction * (np.percentile(f.position[:, axis], q) - lo[axis]) / length if len(f) else 0.0
                      for f in frames])
    cell = 4.0 * seq.particle_radius
    return Features(
        times=np.array([f.time for f in frames]),
        front=front,
        components=np.array([count_pieces(f.position, cell) for f in frames]),
        energy=np.array([_energy(f) for f in frames]),
        above=np.array([float(np.mean(f.position[:, up] > level)) if len(f) else 0.0 for f in frames]),
        axis=int(axis), direction=float(direction), level=level)


def _peak_time(times: np.ndarray, y: np.ndarray, i: int) -> float:
    """The time of the vertex of the parabola through samples i - 1, i, i + 1."""
    a, b, c = y[i - 1], y[i], y[i + 1]
    den = a - 2 * b + c
    off = 0.0 if den == 0 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
    return float(times[i] + off * (times[i + 1] - times[i]))


def peaks(times: np.ndarray, y: np.ndarray) -> list[float]:
    """Times of the prominent local maxima of y (module notes)."""
    span = float(np.ptp(y)) if len(y) else 0.0
    out = []
    if span <= 0:
        return out
    for i in range(1, len(y) - 1):
        if y[i] > y[i - 1] and y[i] >= y[i + 1]:
            left, right = y[: i].min(), y[i + 1 :].min()
            if y[i] - max(left, right) >= PROMINENCE * span:
                out.append(_peak_time(times, y, i))
    return out


def _first_crossing(times: np.ndarray, y: np.ndarray, value: float) -> list[float]:
    above = np.nonzero(y >= value)[0]
    if len(above) == 0 or above[0] == 0:
        return []
    i = int(above[0])
    f = (value - y[i - 1]) / (y[i] - y[i - 1])
    return [float(times[i - 1] + f * (times[i] - times[i - 1]))]


def events(f: Features) -> list[Event]:
    """The key events of a run from its features (module notes), in time order."""
    found = [Event("impact", t) for t in peaks(f.times, f.energy)]
    if np.ptp(f.front) > 0:
        target = f.front.min() + 0.95 * np.ptp(f.front)
        found += [Event("wall", t) for t in _first_crossing(f.times, f.front, target)]
    found += [Event("crown", t) for t in peaks(f.times, f.above)]
    c = f.components
    for i in range(1, len(c) - 1):
        if c[i] < c[i - 1] and c[i + 1] <= c[i]:
            found.append(Event("merge", float(0.5 * (f.times[i - 1] + f.times[i]))))
    return sorted(found, key=lambda e: e.time)


@dataclass
class TimeWarp:
    """t_B = warp(t_A): piecewise linear through the knots, then the last offset; clamped."""

    knots_a: list[float]
    knots_b: list[float]
    end_b: float
    pairs: list[tuple[str, float, float]] = field(default_factory=list)

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        ka, kb = np.asarray(self.knots_a), np.asarray(self.knots_b)
        inside = np.interp(t, ka, kb)
        out = np.where(t > ka[-1], t - ka[-1] + kb[-1], inside)
        return np.clip(out, 0.0, self.end_b)


def match_events(ev_a: list[Event], ev_b: list[Event], max_shift: float) -> list[tuple[str, float, float]]:
    """Pairs (kind, t_A, t_B) of events of one kind, nearest in time first, each event in one
    pair at most and none further apart than ``max_shift``; those whose order disagrees with
    an earlier (nearer) pair's are left out. Sorted by time."""
    candidates = sorted((abs(a.time - b.time), i, j) for i, a in enumerate(ev_a) for j, b in enumerate(ev_b)
                        if a.kind == b.kind and a.time > 0 and b.time > 0 and abs(a.time - b.time) <= max_shift)
    used_a, used_b, kept = set(), set(), []
    for _, i, j in candidates:
        ta, tb = ev_a[i].time, ev_b[j].time
        if i in used_a or j in used_b or any((ta - pa) * (tb - pb) <= 0 for _, pa, pb in kept):
            continue
        used_a.add(i)
        used_b.add(j)
        kept.append((ev_a[i].kind, ta, tb))
    return sorted(kept, key=lambda p: p[1])


def time_warp(ev_a: list[Event], ev_b: list[Event], end_b: float, max_shift: float) -> TimeWarp:
    """The monotone warp from A's times to B's through their matched events."""
    kept = match_events(ev_a, ev_b, max_shift)
    return TimeWarp([0.0] + [p[1] for p in kept], [0.0] + [p[2] for p in kept], float(end_b), kept)


def align(a: Sequence, b: Sequence, max_shift: float = MAX_SHIFT) -> tuple[TimeWarp, list[int]]:
    """The time warp from run A to run B and, for each frame of A, the frame of B nearest to
    its warped time; events further apart than ``max_shift`` of A's duration are not paired."""
    fa = features(a)
    fb = features(b, fa.axis, fa.direction, fa.level)
    span = float(fa.times[-1] - fa.times[0]) if len(fa.times) > 1 else 0.0
    warp = time_warp(events(fa), events(fb), float(fb.times[-1]), max_shift * span)
    tb = warp(fa.times)
    frames = [int(np.argmin(np.abs(fb.times - t))) for t in tb]
    return warp, frames
