"""Particle identity and velocity for point frames that lack them.

**Ids by matching** (:func:`match_ids`): frame 0's points get ids 0..N-1 in file order.
Each later frame's points are matched to the previous frame's *predicted* positions: the
extrapolation of each particle's last positions (x + v dt with v from its last two frames;
exact for a ballistic particle once it has three: 3 x_k - 3 x_(k-1) + x_(k-2)). The
particles with the longest history are matched first; a shorter history's predictions
are shifted by the median error they make on the particles matched before (the shared
acceleration a dt^2 of the two-frame one, the shared motion of a particle that just
appeared); in frame 1, where no particle has a history, by the difference of the frames'
mean positions when they hold as many points (the first frame's fall under gravity).
Every pair closer than ``reach`` (default: the particle spacing) is a candidate; the
assignment is one-to-one and greedy by distance (the closest pair first, ties by index):
mutual-nearest pairs are accepted in rounds, which gives the same matching as the global
greedy order. A point left without a partner gets a new id (a particle that appears); a
particle left without one ends.

Limits: the matching recovers identity while the prediction error (the change in a
particle's acceleration times dt^2, plus the motion no shared shift explains in the first
two frames) stays well below half the particle spacing; particles that cross paths closer
than that error may swap ids; a particle that moves further than ``reach`` from its
prediction ends and a new one starts. The greedy assignment is not the globally optimal
(Hungarian) one.

**Velocities by differences** (:func:`difference_velocities`): for each particle the
derivative at its frame's time of the quadratic through its positions in three frames --
the frame before and after (central), or the two after / before at its first / last frame
(second-order one-sided) -- and the first-order difference where it exists in only two.
All are exact for a ballistic particle (x quadratic in t); the central one errs by
x''' dt^2 / 6 in general. A particle seen in one frame only gets velocity 0 (counted).
"""

from __future__ import annotations

import numpy as np

from embrun.io.point_pairs import pairs_within


def greedy_assignment(i: np.ndarray, j: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A one-to-one subset of the candidate pairs (i, j) at distance d, greedy by distance
    (ties by i, then j): rounds of accepting the pairs that are the closest of both their
    ends, dropping the pairs that touch an accepted one."""
    order = np.lexsort((j, i, d))
    i, j = i[order], j[order]
    taken_i, taken_j = [], []
    while len(i):
        _, first_i = np.unique(i, return_index=True)
        _, first_j = np.unique(j, return_index=True)
        best = np.zeros(len(i), dtype=bool)
        best[first_i] = True
        mutual = best & np.isin(np.arange(len(i)), first_j)
        ai, aj = i[mutual], j[mutual]
        taken_i.append(ai)
        taken_j.append(aj)
        keep = ~(np.isin(i, ai) | np.isin(j, aj))
        i, j = i[keep], j[keep]
    if not taken_i:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(taken_i), np.concatenate(taken_j)


def _predict(history: list[tuple[np.ndarray, np.ndarray]]) -> tuple[list[np.ndarray], np.ndarray]:
    """Extrapolations of the next positions of the last frame's particles in ``history``
    ((ids, positions) per frame, oldest first) of each order: 0 (no motion), 1 (x + (x -
    x_prev)) and 2 (3 x - 3 x_prev + x_prev2, exact for x quadratic in t), NaN where the
    particle lacks the earlier frames; also each particle's highest order."""
    ids, x = history[-1]
    x = x.astype(np.float64)
    preds = [x, np.full_like(x, np.nan), np.full_like(x, np.nan)]
    order = np.zeros(len(ids), dtype=np.int64)
    if len(history) >= 2:
        f1, x1 = _lookup(ids, *history[-2])
        preds[1][f1] = 2 * x[f1] - x1[f1]
        order[f1] = 1
        if len(history) >= 3:
            f2, x2 = _lookup(ids, *history[-3])
            both = f1 & f2
            preds[2][both] = 3 * x[both] - 3 * x1[both] + x2[both]
            order[both] = 2
    return preds, order


def _assign(x: np.ndarray, pred: np.ndarray, rows: np.ndarray, cols: np.ndarray, reach: float):
    """Greedy one-to-one pairs between the points ``x[rows]`` and the predictions
    ``pred[cols]`` closer than ``reach``, as indices into x and pred."""
    i, j, d = pairs_within(x[rows], pred[cols], reach)
    ai, aj = greedy_assignment(i, j, d)
    return rows[ai], cols[aj]


def match_ids(frames: list[np.ndarray], reach: float) -> tuple[list[np.ndarray], int]:
    """Ids for the points of each frame (``frames``: (N_k, 3) positions), matched across
    frames as the module says; also the number of particles that appeared after frame 0."""
    next_id = len(frames[0])
    ids = [np.arange(next_id, dtype=np.int64)]
    history: list[tuple[np.ndarray, np.ndarray]] = [(ids[0], frames[0])]
    appeared = 0
    for x in frames[1:]:
        prev_ids, prev_x = history[-1]
        preds, order = _predict(history)
        xs = x.astype(np.float64)
        ai, aj = np.zeros(0, np.int64), np.zeros(0, np.int64)
        # the particles with the longest history first; each lower order's predictions are
        # then shifted by the median error that order makes on the particles matched so far
        # (the shared acceleration a dt^2 of a first-order one, the shared motion of a
        # particle that just appeared): a particle whose prediction lags must not take the
        # place of another
        for o in sorted(set(order.tolist()), reverse=True):
            pred = preds[o]
            if len(ai):
                pred = pred + np.median(xs[ai] - preds[o][aj], axis=0)
            elif len(x) == len(prev_x) and len(x):  # the first frames: the motion of the mean
                pred = pred + (xs.mean(axis=0) - pred[order == o].mean(axis=0))
            rows = np.setdiff1d(np.arange(len(x)), ai)
            bi, bj = _assign(x, pred, rows, np.flatnonzero(order == o), reach)
            ai, aj = np.concatenate([ai, bi]), np.concatenate([aj, bj])
        new = np.full(len(x), -1, dtype=np.int64)
        new[ai] = prev_ids[aj]
        unmatched = new < 0
        count = int(unmatched.sum())
        new[unmatched] = np.arange(next_id, next_id + count)
        next_id += count
        appeared += count
        ids.append(new)
        history = (history + [(new, x)])[-3:]
    return ids, appeared


def _lookup(ids: np.ndarray, frame_ids: np.ndarray, frame_x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(found, positions) of ``ids`` in a frame with ``frame_ids`` and positions ``frame_x``."""
    if len(frame_ids) == 0:
        return np.zeros(len(ids), bool), np.zeros((len(ids), 3))
    order = np.argsort(frame_ids)
    at = order[np.minimum(np.searchsorted(frame_ids, ids, sorter=order), len(order) - 1)]
    return frame_ids[at] == ids, frame_x[at].astype(np.float64)


def _quadratic_slope(t: tuple[float, float, float], at: int) -> list[float]:
    """Weights w with sum(w_m x_m) = the derivative at t[at] of the quadratic through
    (t_m, x_m), m = 0, 1, 2: the derivatives of the Lagrange basis polynomials there,
    L_m'(t) = ((t - t_p) + (t - t_q)) / ((t_m - t_p)(t_m - t_q)) with p, q the other two."""
    w = []
    for m in range(3):
        p, q = (k for k in range(3) if k != m)
        w.append(((t[at] - t[p]) + (t[at] - t[q])) / ((t[m] - t[p]) * (t[m] - t[q])))
    return w


def difference_velocities(frames: list[np.ndarray], ids: list[np.ndarray],
                          times: list[float]) -> tuple[list[np.ndarray], int]:
    """Velocities of every frame's points by finite differences (module docstring); also
    the number of points seen in one frame only (their velocity is 0)."""
    n = len(frames)
    out, lonely = [], 0
    for k in range(n):
        x = frames[k].astype(np.float64)
        v = np.zeros_like(x)
        done = np.zeros(len(x), bool)
        near = {o: _lookup(ids[k], ids[k + o], frames[k + o]) for o in (-2, -1, 1, 2) if 0 <= k + o < n}
        # the three-frame stencils, most central first, then the two-frame ones
        for offsets in ((-1, 0, 1), (0, 1, 2), (-2, -1, 0), (0, 1), (-1, 0)):
            if not all(o == 0 or o in near for o in offsets):
                continue
            ok = ~done
            xs = []
            for o in offsets:
                if o == 0:
                    xs.append(x)
                else:
                    found, xo = near[o]
                    ok &= found
                    xs.append(xo)
            ts = [times[k + o] for o in offsets]
            if len(offsets) == 3:
                w = _quadratic_slope((ts[0], ts[1], ts[2]), offsets.index(0))
                est = w[0] * xs[0] + w[1] * xs[1] + w[2] * xs[2]
            else:
                est = (xs[1] - xs[0]) / (ts[1] - ts[0])
            v[ok] = est[ok]
            done |= ok
        lonely += int((~done).sum())
        out.append(v.astype(np.float32))
    return out, lonely
