"""`embrun wedge` on a local Ray of 2 CPUs (one Ray session for the module): tiny dam breaks
(large particles, 3 frames) varied in particle radius and column height."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from embrun import read_sequence, simulate
from embrun.batch import build_samples, parse_vary, wedge
from embrun.batch.samples import sample_names, split_values
from embrun.cli import app

runner = CliRunner()

SCENE = {
    "name": "tiny_dam",
    "domain": {"min": [0, 0, 0], "max": [0.4, 0.3, 0.1]},
    "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.1, 0.2, 0.1]}],
    "solver": {"type": "dfsph", "particle_radius": 0.02},
    "output": {"fps": 30, "end_time": 0.1, "checkpoint_every": 1},
}
VARY = ["solver.particle_radius=0.02,0.025", "fluids.0.max.1=0.2,0.15"]


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("scene") / "tiny.json"
    p.write_text(json.dumps(SCENE))
    return p


def _frames_equal(a, b) -> None:
    sa, sb = read_sequence(a), read_sequence(b)
    assert len(sa) == len(sb) == 4
    for i in range(len(sa)):
        fa, fb = sa[i], sb[i]
        assert set(fa.attributes) == set(fb.attributes)
        for k in fa.attributes:
            np.testing.assert_array_equal(fa[k], fb[k], err_msg=f"{a} frame {i} {k}")


def test_values_split_and_names_are_short_safe_and_unique():
    """Values split at top-level commas (a JSON list is one value) and parse like --set;
    sample names use each key's shortest unique tail and stay file-system safe."""
    assert split_values("[0.1,0.2],[0.3,0.4], 5") == ["[0.1,0.2]", "[0.3,0.4]", "5"]
    vary = parse_vary(["fluids.0.max=[0.1,0.2,0.1],[0.2,0.2,0.1]", "material.viscosity=0.001,0.01", "name=a b"])
    assert vary["fluids.0.max"] == [[0.1, 0.2, 0.1], [0.2, 0.2, 0.1]] and vary["name"] == ["a b"]
    rows = [{"fluids.0.max.1": 0.2, "fluids.0.max.0": 0.1}, {"fluids.0.max.1": 0.2, "fluids.0.max.0": 0.1}]
    names = sample_names("my dam/1", rows)
    assert names == ["my-dam-1_max.1=0.2_max.0=0.1_0", "my-dam-1_max.1=0.2_max.0=0.1_1"]


def test_wrong_key_or_value_refused_before_anything_starts(scene_file, tmp_path):
    """A key that is not in the schema, or a value it refuses, in any sample: exit 2 naming
    it, and the output folder is not even created."""
    out = tmp_path / "w"
    for vary, named in ((["material.viscosityy=0.1,0.2"], "material.viscosityy"),
                        (["solver.particle_radius=0.02,-1"], "solver.particle_radius"),
                        (["fluids.3.max.1=0.1"], "fluids.3")):
        r = runner.invoke(app, ["wedge", str(scene_file), *sum((["--vary", v] for v in vary), []),
                                "-o", str(out), "--no-progress"])
        assert r.exit_code == 2, r.output
        assert named in r.output and "--vary" in r.output
        assert not out.exists()


def test_missing_ray_names_the_extra(scene_file, tmp_path, monkeypatch):
    """Without Ray installed the wedge says which extra to install (exit 2), nothing written."""
    monkeypatch.setitem(sys.modules, "ray", None)
    r = runner.invoke(app, ["wedge", str(scene_file), "--vary", VARY[0], "-o", str(tmp_path / "w")])
    assert r.exit_code == 2 and "'batch' extra" in r.output
    assert not (tmp_path / "w").exists()


class _Stop(Exception):
    pass


def test_interrupted_wedge_resumes_only_the_missing_samples(ray_session, scene_file, tmp_path):
    """A wedge of 4 stopped once 2 samples finished (the running ones killed; one of the
    others made a part run to frame 2), then run again with resume: only the others run, the
    part run continues from its checkpoint, the finished ones are left untouched, and every
    sample's frames are bitwise those of the same run made on its own."""
    out = tmp_path / "w"

    def stop_after_two(records):
        if sum(r["status"] == "ok" for r in records) >= 2:
            raise _Stop

    with pytest.raises(_Stop):
        wedge(scene_file, VARY, out, workers=2, progress=stop_after_two)
    first = json.loads((out / "wedge.json").read_text())
    done = [r["sample"] for r in first["samples"] if r["status"] == "ok"]
    assert len(done) >= 2
    stamps = {n: sorted((p.name, p.stat().st_mtime_ns) for p in (out / n / "frames").iterdir()) for n in done}
    # one of the others as a task killed after frame 2 leaves it (whatever the stop left there)
    samples = build_samples(scene_file, parse_vary(VARY))
    part = next(s for s in samples if s.name not in done)
    simulate(part.scene, out / part.name, device="cpu", end_time=2 / 30, force=True)

    r = runner.invoke(app, ["wedge", str(scene_file), *sum((["--vary", v] for v in VARY), []), "-o", str(out),
                            "--workers", "2", "--resume", "--no-progress"])
    assert r.exit_code == 0, r.output
    index = json.loads((out / "wedge.json").read_text())
    assert [s["status"] for s in index["samples"]] == ["ok"] * 4 and index["failed"] == 0
    assert f"{len(done)} kept from before" in r.output
    for n in done:
        assert sorted((p.name, p.stat().st_mtime_ns) for p in (out / n / "frames").iterdir()) == stamps[n]
    csv = (out / "wedge.csv").read_text().splitlines()
    assert csv[0] == "sample,solver.particle_radius,fluids.0.max.1,status,wall_time,error" and len(csv) == 5
    assert (out / "contact_sheet.png").stat().st_size > 0
    assert index["samples"][part.index]["resumed_from_frame"] == 2

    for s in samples:
        alone = tmp_path / "alone" / s.name
        simulate(s.scene, alone, device="cpu")
        _frames_equal(out / s.name, alone)


def test_failed_sample_is_recorded_and_the_others_finish(ray_session, scene_file, tmp_path):
    """A particle radius too large for the column (no particle: fails when the solver is
    built) fails its sample with the error in the index; the other sample finishes; exit 1."""
    out = tmp_path / "w"
    r = runner.invoke(app, ["wedge", str(scene_file), "--vary", "solver.particle_radius=0.02,0.2",
                            "-o", str(out), "--workers", "2", "--no-progress"])
    assert r.exit_code == 1, r.output
    index = json.loads((out / "wedge.json").read_text())
    records = {s["parameters"]["solver.particle_radius"]: s for s in index["samples"]}
    assert records[0.02]["status"] == "ok" and records[0.02]["error"] is None
    assert records[0.2]["status"] == "failed" and "no particle" in records[0.2]["error"]
    assert len(read_sequence(out / records[0.02]["sample"])) == 4
    assert "1 of 2 samples failed" in r.output


def test_sample_killed_before_its_metadata_starts_afresh(tmp_path):
    """A task killed after claiming its files but before writing sequence.json leaves only
    embrun's bookkeeping (manifest, a temporary, the lock): the sample runs again from the
    start instead of being refused as "not an embrun run"; a stranger's file there is kept
    and the sample fails naming the folder."""
    from embrun.batch.task import run_sample
    from embrun.io.atomic import temp_name
    from embrun.io.owned_outputs import claim_outputs
    from embrun.scene import scene_from_dict

    scene = scene_from_dict(SCENE).model_dump(mode="json")
    out = tmp_path / "s"
    (out / "frames").mkdir(parents=True)
    claim_outputs(out, [out / "sequence.json", out / "frames" / "frame_00000.npz"])
    (out / "frames" / temp_name("frame_00000.npz")).write_bytes(b"part")
    (out / ".embrun.lock").write_text("")
    r = run_sample(scene, str(out), 1, "cpu")
    assert r["status"] == "ok", r["error"]
    assert len(read_sequence(out)) == 4

    other = tmp_path / "t"
    other.mkdir()
    claim_outputs(other, [other / "sequence.json"])
    (other / "notes.txt").write_text("mine")
    r = run_sample(scene, str(other), 1, "cpu")
    assert r["status"] == "failed" and "not an embrun run" in r["error"]
    assert (other / "notes.txt").read_text() == "mine"
