"""How close one set of splash particles is to another: the measures of the splash benchmark
and its test (issue 17's acceptance against a finer run).

- :func:`chamfer`: the symmetric Chamfer distance, the mean over both sets of each point's
  distance to the nearest point of the other set (metres);
- :func:`splash_sets`: per frame, the positions and volumes of the splash particles of a
  Sequence: an upsampled output's kind SPLASH particles, or those that the classifier of
  :mod:`embrun.splash.classify` finds in any other Sequence (the input, a finer run).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from embrun.io.sequence import Sequence
from embrun.particles import ParticleKind
from embrun.splash.classify import Classifier, ClassifyParams
from embrun.splash.process import scene_gravity
from embrun.splash.upsample import particle_volume

#: point pairs compared at once (memory ~ 24 bytes each)
CHUNK = 1 << 21


def nearest_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each point of ``a`` (N, 3) its distance to the nearest point of ``b`` (M, 3, M > 0),
    by direct search over blocks of ``a`` (exact differences, no |a|^2 - 2ab + |b|^2 cancellation)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    rows = max(1, CHUNK // max(len(b), 1))
    out = np.empty(len(a))
    for s in range(0, len(a), rows):
        d = a[s:s + rows, None, :] - b[None, :, :]
        out[s:s + rows] = np.sqrt(np.einsum("ijk,ijk->ij", d, d).min(axis=1))
    return out


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance of two non-empty point sets: (mean_a d(a, B) + mean_b d(b, A)) / 2."""
    if len(a) == 0 or len(b) == 0:
        raise ValueError("the Chamfer distance needs two non-empty point sets")
    return 0.5 * (float(nearest_distances(a, b).mean()) + float(nearest_distances(b, a).mean()))


@dataclass
class SplashSet:
    """The splash particles of one frame."""

    time: float
    position: np.ndarray   # (k, 3)
    volume: float          # their total volume, m^3


def splash_sets(seq: Sequence, params: ClassifyParams | None = None, device: str = "cpu") -> list[SplashSet]:
    """Per frame of ``seq``, its splash particles: the kind SPLASH particles where the frames
    have a ``kind`` (an upsampled output), else those the classifier finds, frame by frame."""
    out = []
    classifier = None
    lo, hi = seq.meta["domain"]["min"], seq.meta["domain"]["max"]
    for i in range(len(seq)):
        fr = seq[i]
        x = fr.position.astype(np.float64)
        if "kind" in fr:
            mask = np.asarray(fr["kind"]) == int(ParticleKind.SPLASH)
            volume = float(particle_volume(np.asarray(fr["radius"], dtype=np.float64)[mask]).sum())
        else:
            if classifier is None:
                classifier = Classifier(params or ClassifyParams(), scene_gravity(seq.scene), seq.fps)
            ids = np.asarray(fr["id"]).astype(np.int64)
            mask, _, _ = classifier.classify(ids, x, seq.particle_radius, lo, hi, device)
            volume = float(mask.sum()) * float(particle_volume(seq.particle_radius))
        out.append(SplashSet(fr.time, x[mask], volume))
    return out
