"""Spawning the fine particles of a splash particle.

A parent of radius r holds the volume (2 r)^3 (the lattice volume per particle of embrun's
samplers, spacing 2 r). It becomes ``factor`` fine particles of radius r / factor^(1/3),
each of volume (2 r)^3 / factor: together exactly the parent's. Their centres are
blue-noise samples (best-candidate, Mitchell 1991) in the ball of radius r - r_fine about
the parent's centre, so every fine sphere lies inside the parent's. Their velocities are
the parent's plus

- the velocity gradient G of its splash neighbours (least squares over the neighbours'
  relative positions and velocities) applied to the offset: a stretching sheet breaks into
  droplets that move apart along its stretch. The neighbours are those within 4 r, or, for a
  parent with fewer than 4 there (a new splash particle is often alone at that range), within
  twice that, and so on up to a widest reach: without it such a parent's fine particles would
  get no spread at all and fly as one clump; and
- ``jitter`` times a random velocity with the covariance of what G leaves unexplained,

with the mean perturbation removed, so that the fine particles' momentum is the parent's.
The random numbers come from (seed, parent id, frame): the same input and seed give the
same particles.
"""

from __future__ import annotations

import numpy as np


def fine_radius(radius: float, factor: int) -> float:
    """r / factor^(1/3): ``factor`` fine particles hold the volume of one of radius r."""
    return float(radius) / float(factor) ** (1.0 / 3.0)


def particle_volume(radius: np.ndarray | float) -> np.ndarray:
    """(2 r)^3: the lattice volume of a particle of radius r."""
    return (2.0 * np.asarray(radius, dtype=np.float64)) ** 3


def best_candidate_ball(rng: np.random.Generator, n: int, candidates: int = 16) -> np.ndarray:
    """``n`` blue-noise points in the unit ball: each the candidate farthest from those before."""
    pts = np.zeros((n, 3))
    for i in range(n):
        c = rng.normal(size=(candidates, 3))
        c *= (rng.random(candidates) ** (1.0 / 3.0) / np.linalg.norm(c, axis=1))[:, None]
        if i == 0:
            pts[0] = c[0]
            continue
        d2 = ((c[:, None, :] - pts[None, :i, :]) ** 2).sum(-1).min(axis=1)
        pts[i] = c[int(np.argmax(d2))]
    return pts


def neighbour_motion(x: np.ndarray, v: np.ndarray, others_x: np.ndarray, others_v: np.ndarray,
                     support: float, widest: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(G, C) per point: the least-squares velocity gradient of the ``others`` within
    ``support`` (kernel-weighted) and the covariance of the velocity it leaves unexplained.
    A point with fewer than 4 others within ``support`` looks twice as far, and so on up to
    ``widest`` (default: ``support``); with fewer still it gets G = C = 0."""
    n = len(x)
    grads = np.zeros((n, 3, 3))
    covs = np.zeros((n, 3, 3))
    widest = support if widest is None else max(widest, support)
    for i in range(n):
        dx = others_x - x[i]
        d2 = np.einsum("ij,ij->i", dx, dx)
        h = support
        while True:
            r2 = d2 / h**2
            near = (r2 < 1.0) & (r2 > 0.0)
            if np.count_nonzero(near) >= 4 or h >= widest:
                break
            h = min(2.0 * h, widest)
        if np.count_nonzero(near) < 4:
            continue
        dx, dv, w = dx[near], others_v[near] - v[i], (1.0 - r2[near]) ** 3
        a = np.einsum("k,ki,kj->ij", w, dx, dx)
        b = np.einsum("k,ki,kj->ij", w, dv, dx)
        g = b @ np.linalg.pinv(a, rcond=1e-6)
        res = dv - dx @ g.T
        res -= np.average(res, axis=0, weights=w)
        grads[i] = g
        covs[i] = np.einsum("k,ki,kj->ij", w, res, res) / w.sum()
    return grads, covs


def spawn(x: np.ndarray, v: np.ndarray, ids: np.ndarray, radius: float, factor: int, grads: np.ndarray,
          covs: np.ndarray, jitter: float, seed: int, frame: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(positions (P * factor, 3), velocities, fine radius) of the parents' fine particles,
    ``factor`` consecutive ones per parent, in the parents' order."""
    rf = fine_radius(radius, factor)
    out_x = np.zeros((len(x), factor, 3))
    out_v = np.zeros((len(x), factor, 3))
    for p in range(len(x)):
        rng = np.random.default_rng([int(seed), int(ids[p]) & 0xFFFFFFFFFFFF, int(frame)])
        d = best_candidate_ball(rng, factor) * (radius - rf)
        w, q = np.linalg.eigh(covs[p])
        spread = (q * np.sqrt(np.maximum(w, 0.0))) @ q.T      # symmetric square root of C
        dv = d @ grads[p].T + jitter * rng.normal(size=(factor, 3)) @ spread.T
        out_x[p] = x[p] + d
        out_v[p] = v[p] + dv - dv.mean(axis=0)
    return out_x.reshape(-1, 3), out_v.reshape(-1, 3), rf
