"""The splash particles of a Sequence, for the splash benchmark (issue 17's acceptance against
a finer run, measured with :func:`embrun.metrics.chamfer`):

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
