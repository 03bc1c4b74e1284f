"""Splash upsampling against a run at half the particle radius (issue 17's comparison, CI-sized),
and an imported PLY sequence against the Sequence it was exported from.

The comparison: the double dam break of scenes/ at particle radius 0.05 (the input, 144
particles: 3 lattice columns across each 0.3 m column of water, so both columns sample
alike) and at 0.025 (the fine run, 8x the particles), 1.2 s at 30 fps; the input upsampled
x16 with the defaults; splash sets and figures as in benchmarks/splash.py
(:func:`embrun.splash.metrics.compare_splash`). The method does NOT reach the issue's figures
here (Chamfer at least 30 % lower than the input's over the splash frames: measured 11 %;
splash volume within 25 %: measured +37 %): the coarse run's splash is a different flow, not a
blurred fine run (benchmarks/results/splash.json, the notes). The test asserts what it reaches,
with margins: nearer the fine run's splash volume, no farther from its splash over all the
splash frames, and much nearer during the throw, where the input's splash is where the fine
run's is.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_import import write_shuffled_ply
from test_splash import pool_and_droplets

import embrun
from embrun.io.sequence import read_sequence
from embrun.particles import ParticleKind
from embrun.splash import SplashParams, upsample
from embrun.splash.metrics import compare_splash, splash_sets

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "double_dam_break.json"
RADIUS = 0.025       # the fine run's; the input's is twice it


def dam_break(radius: float, out: Path):
    data = json.loads(SCENE.read_text())
    data["solver"]["particle_radius"] = radius
    data["output"]["end_time"] = 1.2
    embrun.simulate(embrun.scene.scene_from_dict(data), out, device="cpu")
    return read_sequence(out)


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    root = tmp_path_factory.mktemp("fine_run")
    coarse, fine = dam_break(2.0 * RADIUS, root / "coarse"), dam_break(RADIUS, root / "fine")
    upsample(coarse, root / "up", SplashParams())
    params = SplashParams().classify
    return compare_splash(splash_sets(read_sequence(root / "up")), splash_sets(coarse, params),
                          splash_sets(fine, params))


def test_upsampled_splash_is_nearer_the_fine_run_than_the_input(figures):
    """Over the splash frames (at least 20 of the 37, every one with upsampled splash):
    - splash volume: the upsampled error is at most 0.75 x the input's (measured +37 % against
      +73 %; the issue asks within 25 %, met only at r = 0.0075 in the benchmark);
    - mean Chamfer distance to the fine run's splash: the upsampled one's is at least 5 %
      lower than the input's (measured 11 % lower; the issue asks 30 % lower: not met);
    - during the throw (splash frames before 0.25 s, before the columns meet) it is at least
      20 % lower (measured 25 %, 15-30 % per frame): there the input's splash is where the fine run's
      is, and its fine particles spread as the fine run's droplets do."""
    assert figures["splash_frames"] >= 20 and figures["upsampled_empty_frames"] == 0
    assert figures["volume_error_input"] > 0.0
    assert abs(figures["volume_error_upsampled"]) <= 0.75 * figures["volume_error_input"]
    assert figures["chamfer_reduction"] >= 0.05, figures["chamfer_reduction"]
    throw = [r for r in figures["frames"] if r["time"] < 0.25]
    assert len(throw) >= 3
    up = np.mean([r["chamfer_upsampled"] for r in throw])
    assert up <= 0.8 * np.mean([r["chamfer_input"] for r in throw])


def test_imported_ply_without_velocity_and_ids_upsamples_like_its_sequence(tmp_path):
    """The synthetic pool with thrown droplets, exported as PLY files with positions only
    (the points of every frame after the first shuffled), imported (ids matched within 3 r:
    the droplets move 2.4 r in the first frame, which has no history to predict it;
    velocities by differences), then upsampled, while the droplets fly: the same particles
    become splash in the same frames, the same fine particles fly (same ids, positions
    within 1e-5 m: the differences' velocity of float32 positions against the exact one),
    and the bulk holds the same particles. (The droplets' landing in this input is a jump
    to rest, which no matching can follow: the frames end before it.)"""
    seq, _ = pool_and_droplets(tmp_path / "in", frames=10)
    shuffled = write_shuffled_ply(seq, tmp_path / "ply", seed=2)
    # frame 0 in the Sequence's order: the import numbers its points 0..N-1 as the Sequence does
    frame0 = seq[0]
    assert np.array_equal(np.sort(shuffled[0]), frame0["id"])
    from embrun.io.export_ply import point_properties, write_ply

    write_ply(tmp_path / "ply" / "fluid_1.ply", point_properties({"position": frame0.position}))
    imported = embrun.import_points(tmp_path / "ply", tmp_path / "imported", fps=seq.fps,
                                    particle_radius=seq.particle_radius, reach=3.0 * seq.particle_radius)
    params = SplashParams(factor=8, seed=3)
    upsample(seq, tmp_path / "a", params)
    upsample(imported, tmp_path / "b", params)
    a, b = read_sequence(tmp_path / "a"), read_sequence(tmp_path / "b")
    fine_seen = 0
    for fa, fb in zip(a, b, strict=True):
        for key in ("splash_particles", "splash_fine", "splash_reentries"):
            assert np.array_equal(fa.steps[key], fb.steps[key]), (fa.index, key)
        ka, kb = fa["kind"] == ParticleKind.SPLASH, fb["kind"] == ParticleKind.SPLASH
        ia, ib = np.argsort(fa["id"][ka]), np.argsort(fb["id"][kb])
        assert np.array_equal(fa["id"][ka][ia], fb["id"][kb][ib])
        err = np.abs(fa.position[ka][ia].astype(np.float64) - fb.position[kb][ib]).max(initial=0.0)
        assert err <= 1e-5, (fa.index, err)
        bulk_a, bulk_b = fa["id"][~ka], fb["id"][~kb]
        assert np.array_equal(np.sort(bulk_a), np.sort(bulk_b))
        fine_seen += int(ka.sum())
    assert fine_seen > 0
