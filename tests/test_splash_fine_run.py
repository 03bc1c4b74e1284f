"""Splash upsampling against a run at half the particle radius (issue 17's comparison, CI-sized),
and an imported PLY sequence against the Sequence it was exported from.

The comparison: the double dam break of scenes/ at particle radius 0.04 (the input, 280
particles) and at 0.02 (the fine run, 8x the particles), 1.2 s at 30 fps; the input upsampled
x16 with the defaults; splash sets and figures as in benchmarks/splash.py
(:func:`embrun.splash.metrics.compare_splash`). At this size the method does NOT reach the
issue's figures (Chamfer at least 30 % lower than the input's, splash volume within 25 %):
the coarse run's splash is a different flow, not a blurred fine run (see
benchmarks/results/splash.json and the notes). The test asserts what it does reach, with a
margin: the upsampled splash is closer to the fine run's than the input's on both measures.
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
RADIUS = 0.02        # the fine run's; the input's is twice it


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


def test_upsampled_splash_is_closer_to_the_fine_run_than_the_input(figures):
    """Over the splash frames (at least 20 of the 37: the throw at the start and the sheet
    where the columns meet; at most one of them without upsampled splash, measured 1: the
    fine particles had re-entered while the input's parent was still splash), the upsampled splash's mean
    Chamfer distance to the fine run's is at least 2 % below the input's (measured 5 %; the
    issue asks 30 %, not met), and its splash volume is nearer the fine run's: its error at
    most 0.8 x the input's (measured +49 % against +74 %; the issue asks within 25 %, not
    met at this size, met at r = 0.0075 in the benchmark)."""
    assert figures["splash_frames"] >= 20 and figures["upsampled_empty_frames"] <= 1
    assert figures["chamfer_reduction"] >= 0.02, figures["chamfer_reduction"]
    assert figures["volume_error_input"] > 0.0
    assert abs(figures["volume_error_upsampled"]) <= 0.8 * figures["volume_error_input"]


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
