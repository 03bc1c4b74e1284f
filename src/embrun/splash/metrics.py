"""The splash particles of a Sequence, for the splash benchmark (issue 17's acceptance against
a finer run, measured with :func:`embrun.metrics.chamfer`):

- :func:`splash_sets`: per frame, the positions and volumes of the splash particles of a
  Sequence: an upsampled output's kind SPLASH particles, or those that the classifier of
  :mod:`embrun.splash.classify` finds in any other Sequence (the input, a finer run);
- :func:`compare_splash`: over the *splash frames* (the input and the finer run both have
  splash), the mean per-frame Chamfer distance of the upsampled and of the input's splash to
  the finer run's, and each one's splash volume summed over those frames against the finer
  run's. Volumes use one convention for all three sets: (2 r)^3 per particle of radius r
  (the lattice volume, :func:`~embrun.splash.upsample.particle_volume`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from embrun.io.sequence import Sequence
from embrun.metrics import chamfer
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


def compare_splash(up: list[SplashSet], coarse: list[SplashSet], fine: list[SplashSet]) -> dict:
    """The upsampled (``up``) and the input's (``coarse``) splash against a finer run's
    (``fine``), per frame and over the splash frames (see the module's notes). A splash frame
    where the upsampled set is empty has no Chamfer distance: it is counted in
    ``upsampled_empty_frames`` and left out of both means."""
    rows = []
    for i, (u, c, f) in enumerate(zip(up, coarse, fine, strict=True)):
        if len(c.position) == 0 or len(f.position) == 0:
            continue
        rows.append({"frame": i, "time": f.time, "fine_splash": len(f.position),
                     "input_splash": len(c.position), "upsampled_splash": len(u.position),
                     "chamfer_input": chamfer(c.position, f.position),
                     "chamfer_upsampled": chamfer(u.position, f.position) if len(u.position) else None,
                     "volume_fine": f.volume, "volume_input": c.volume, "volume_upsampled": u.volume})
    if not rows:
        return {"splash_frames": 0, "frames": []}
    ok = [r for r in rows if r["chamfer_upsampled"] is not None]
    ch_in = float(np.mean([r["chamfer_input"] for r in ok])) if ok else float("nan")
    ch_up = float(np.mean([r["chamfer_upsampled"] for r in ok])) if ok else float("nan")
    v_f, v_u, v_c = (float(np.sum([r[k] for r in rows])) for k in ("volume_fine", "volume_upsampled", "volume_input"))
    return {"splash_frames": len(rows), "upsampled_empty_frames": len(rows) - len(ok),
            "chamfer_input_mean": ch_in, "chamfer_upsampled_mean": ch_up,
            "chamfer_reduction": 1.0 - ch_up / ch_in, "splash_volume_fine": v_f,
            "splash_volume_upsampled": v_u, "splash_volume_input": v_c,
            "volume_error_upsampled": v_u / v_f - 1.0, "volume_error_input": v_c / v_f - 1.0,
            "frames": rows}
