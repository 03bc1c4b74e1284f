"""`embrun dataset` (embrun.batch.dataset): paired LR/HR runs of sampled tiny scenes and their
correspondence, on a local Ray of 2 CPUs (one Ray session for the module)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from embrun import read_sequence
from embrun.batch.dataset import load_dataset, plan_samples
from embrun.batch.dataset_spec import read_spec
from embrun.cli import app
from embrun.io.sequence_writer import meta_identity
from embrun.upres.grid import common_grid
from embrun.upres.measures import mean_measures, pair_measures

runner = CliRunner()

SCENE = {
    "name": "tiny_dam",
    "domain": {"min": [0, 0, 0], "max": [0.4, 0.3, 0.1]},
    "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.12, 0.2, 0.1]}],
    "obstacles": [{"shape": "sphere", "center": [0.3, 0.0, 0.05], "radius": 0.04}],
    "solver": {"type": "dfsph", "particle_radius": 0.02},
    "output": {"fps": 30, "end_time": 0.1, "checkpoint_every": 1},
}
SPEC = """
name = "tiny"
seed = {seed}
samples = {samples}
end_time = 0.1
held_out = 0.5
[resolution]
radius = 0.0125
[correspondence]
cells = 24
[vary]
"material.viscosity" = {{ choice = [0.001, 0.01] }}
[[scenes]]
path = "tiny.json"
[scenes.vary]
"fluids.0.max.1" = {{ uniform = [0.15, 0.25] }}
"obstacles.0.center.0" = {{ uniform = [0.25, 0.33] }}
{extra}
"""


def _spec(folder, seed=5, samples=2, extra=""):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tiny.json").write_text(json.dumps(SCENE))
    p = folder / "spec.toml"
    p.write_text(SPEC.format(seed=seed, samples=samples, extra=extra))
    return p


def _plan(path):
    return [(s.name, s.split, s.params) for s in plan_samples(read_spec(path), path.parent, str(path))]


def test_same_seed_same_samples_and_a_named_split(tmp_path):
    """The same spec plans the same samples (names, values, split); another seed draws other
    values; more samples keep the first ones; every value lies in its range; held_out 0.5 of
    4 puts 2 samples in "test"; the LR scene has twice the HR particle radius."""
    a = _plan(_spec(tmp_path / "a", samples=4))
    assert a == _plan(_spec(tmp_path / "b", samples=4))
    assert [p for _, _, p in a] != [p for _, _, p in _plan(_spec(tmp_path / "c", seed=6, samples=4))]
    assert _plan(_spec(tmp_path / "d", samples=6))[:4][0][2] == a[0][2]
    for _, _, p in a:
        assert 0.15 <= p["fluids.0.max.1"] <= 0.25 and 0.25 <= p["obstacles.0.center.0"] <= 0.33
        assert p["material.viscosity"] in (0.001, 0.01)
    assert sorted(split for _, split, _ in a) == ["test", "test", "train", "train"]
    s = plan_samples(read_spec(tmp_path / "a" / "spec.toml"), tmp_path / "a", "spec")[0]
    assert s.lr.solver.particle_radius == 2 * s.hr.solver.particle_radius == 0.025


@pytest.mark.parametrize("extra, spec_text, named", [
    ('"material.viscosityy" = { choice = [0.1] }', None, "material.viscosityy"),
    ('"solver.particle_radius" = { uniform = [0.3, 0.2] }', None, "low <= high"),
    ('"material.viscosity" = { uniform = [-2, -1] }', None, "material.viscosity"),
    ("", "samples = 2\nname='x'\nseed=1\nsceness=[]", "sceness"),
    ("", None, "resolution.radius"),
    ("", None, "correspondence.projection_steps"),
])
def test_bad_spec_refused_before_anything_starts(tmp_path, extra, spec_text, named):
    """A wrong key, an inverted range, a drawn value the scene refuses, an unknown spec field,
    a bad resolution or projection: exit 2 naming it, and the output folder is not created."""
    p = _spec(tmp_path, extra=extra)
    if spec_text is not None:
        p.write_text(spec_text)
    edits = {"resolution.radius": ("radius = 0.0125", "radius = -0.01"),
             "correspondence.projection_steps": ("cells = 24", "cells = 24\nprojection_steps = -1")}
    if named in edits:
        p.write_text(p.read_text().replace(*edits[named]))
    out = tmp_path / "out"
    r = runner.invoke(app, ["dataset", str(p), "-o", str(out), "--no-progress"])
    assert r.exit_code == 2, r.output
    assert named in r.output and "spec" in r.output
    assert not out.exists()


def test_dataset_layout_correspondence_and_resume(ray_session, tmp_path):
    """A 2-sample dataset: dataset.json as contract A (format, version, spec, hash, seed,
    records with relative paths, split, status done); each sample an LR Sequence at 2r and
    an HR one at r holding several times the particles; the LR correspondence a Sequence of
    every LR frame with a finite float32 (N, 3) target_displacement paired with this HR run,
    which lands the LR particles at their LR depth under the HR surface (the level mismatch
    at least 40 % lower over the frames) without taking them out of the HR liquid; load_dataset
    returns them by split. Then one sample's correspondence removed and the dataset resumed:
    only it is made again, the other sample's files left untouched."""
    spec = _spec(tmp_path)
    out = tmp_path / "ds"
    r = runner.invoke(app, ["dataset", str(spec), "-o", str(out), "--workers", "2", "--no-progress"])
    assert r.exit_code == 0, r.output
    index = json.loads((out / "dataset.json").read_text())
    assert index["format"] == "embrun-dataset" and index["version"] == 1 and index["seed"] == 5
    assert index["spec"]["resolution"]["radius"] == 0.0125 and len(index["spec_hash"]) == 16
    assert [s["name"] for s in index["samples"]] == ["s0000", "s0001"]
    assert sorted(s["split"] for s in index["samples"]) == ["test", "train"]
    for rec in index["samples"]:
        assert rec["status"] == "done" and rec["error"] is None
        assert rec["lr"] == f"samples/{rec['name']}/lr" and rec["correspondence"] == rec["lr"] + "/correspondence"
        assert set(rec["wall_s"]) == {"lr", "hr", "correspondence"}
        lr, hr, corr = (read_sequence(out / rec[k]) for k in ("lr", "hr", "correspondence"))
        assert lr.particle_radius == 2 * hr.particle_radius
        assert 4 <= len(hr[0]) / len(lr[0]) <= 12
        assert len(corr) == len(lr) == 4
        assert corr.derived_from["params"]["other_identity"] == meta_identity(hr.meta)
        rows = []
        for i in range(len(corr)):
            d = corr[i]["target_displacement"]
            assert d.dtype == np.float32 and d.shape == (len(lr[i]), 3) and np.isfinite(d).all()
            np.testing.assert_array_equal(corr[i].position, lr[i].position)
            rows.append(pair_measures(lr, hr, common_grid(lr, hr, 48), lr[i].position, d, hr[i].position))
        m = mean_measures(rows)
        print(rec["name"], {k: (round(v["before"], 4), round(v["after"], 4)) for k, v in m.items()})
        assert m["level"]["after"] <= 0.6 * m["level"]["before"]
        assert m["outside"]["after"] <= m["outside"]["before"] + 1e-4
        assert set(rec["params"]) == {"material.viscosity", "fluids.0.max.1", "obstacles.0.center.0"}
    ds = load_dataset(out)
    assert [s.name for s in ds.samples()] == ["s0000", "s0001"]
    (test,) = ds.samples("test")
    assert test.correspondence == (out / "samples" / test.name / "lr" / "correspondence").resolve()
    assert test.lr.is_absolute() and read_sequence(test.hr)

    keep = next(s.name for s in ds.samples() if s.name != test.name)
    stamps = {p: p.stat().st_mtime_ns for p in (out / "samples" / keep).rglob("*.npz")}
    lr_stamps = {p: p.stat().st_mtime_ns for p in (out / "samples" / test.name).glob("[lh]r/frames/*.npz")}
    shutil.rmtree(test.correspondence)
    r = runner.invoke(app, ["dataset", str(spec), "-o", str(out), "--workers", "2", "--resume", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "1 kept from before" in r.output
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert {p: p.stat().st_mtime_ns for p in lr_stamps} == lr_stamps
    assert len(read_sequence(test.correspondence)) == 4
    assert [s["status"] for s in json.loads((out / "dataset.json").read_text())["samples"]] == ["done", "done"]

    r = runner.invoke(app, ["dataset", str(spec), "-o", str(out), "--no-progress"])
    assert r.exit_code == 2 and "--resume" in r.output


def test_failed_sample_is_recorded_and_the_others_finish(ray_session, tmp_path):
    """Two base scenes in turn, the second's domain thinner than an LR particle (valid, but
    the LR run finds no particle when its solver is built): its sample is recorded as failed with
    the run's error and without a correspondence, the other sample is done; exit 1 naming it;
    load_dataset returns the done one only."""
    thin = dict(SCENE, domain={"min": [0, 0, 0], "max": [0.4, 0.3, 0.04]}, obstacles=[],
                fluids=[{"shape": "box", "min": [0, 0, 0], "max": [0.12, 0.2, 0.04]}])
    spec = _spec(tmp_path, extra='[[scenes]]\npath = "thin.json"')
    (tmp_path / "thin.json").write_text(json.dumps(thin))
    spec.write_text(spec.read_text().replace("end_time = 0.1", "end_time = 0.034"))
    out = tmp_path / "ds"
    r = runner.invoke(app, ["dataset", str(spec), "-o", str(out), "--workers", "2", "--no-progress"])
    assert r.exit_code == 1, r.output
    assert "1 of 2 samples failed: s0001" in r.output
    good, bad = json.loads((out / "dataset.json").read_text())["samples"]
    assert good["status"] == "done" and len(read_sequence(out / good["correspondence"])) == 2
    assert bad["status"] == "failed" and bad["error"].startswith("lr run: ") and "no particle" in bad["error"]
    assert not (out / bad["correspondence"]).exists()
    assert [s.name for s in load_dataset(out).samples()] == ["s0000"]
