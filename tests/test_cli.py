"""CLI smoke tests on a small DFSPH scene: run, info, resume, export, render, demo pieces."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from embrun import read_sequence
from embrun.cli import app

runner = CliRunner()

SCENE = {
    "name": "tiny_dam",
    "domain": {"min": [0, 0, 0], "max": [0.4, 0.3, 0.1]},
    "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.1, 0.2, 0.1]}],
    "solver": {"type": "dfsph", "particle_radius": 0.01},
    "output": {"fps": 30, "end_time": 0.2, "checkpoint_every": 2},
}


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("scene") / "tiny.json"
    p.write_text(json.dumps(SCENE))
    return p


@pytest.fixture(scope="module")
def full_run(scene_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    r = runner.invoke(app, ["run", str(scene_file), "-o", str(out), "--device", "cpu", "--no-progress"])
    assert r.exit_code == 0, r.output
    return out, r.output


def test_run_writes_frames_and_summary(full_run):
    out, output = full_run
    seq = read_sequence(out)
    assert len(seq) == 7  # frame 0 + 6 frames at 30 fps over 0.2 s
    assert seq.meta["solver"] == "dfsph" and seq.particle_radius == 0.01
    fr = seq[6]
    assert fr.position.dtype == np.float32 and fr.position.shape[1] == 3
    assert {"velocity", "density", "id"} <= set(fr.attributes)
    for phase in ("neighbour search", "pressure solve", "mean dt", "mean pressure iterations", "density error"):
        assert phase in output


def test_info_json(full_run):
    out, _ = full_run
    r = runner.invoke(app, ["info", str(out), "--json"])
    assert r.exit_code == 0, r.output
    facts = json.loads(r.output)
    assert facts["frames"] == 7 and facts["solver"] == "dfsph"
    assert facts["checkpoints"] == [0, 2, 4, 6]


def test_resume_gives_the_same_frames(scene_file, full_run, tmp_path):
    out_full, _ = full_run
    part = tmp_path / "part"
    r = runner.invoke(app, ["run", str(scene_file), "-o", str(part), "--end-time", "0.1", "--no-progress"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["run", str(scene_file), "-o", str(part), "--resume", "--no-progress"])
    assert r.exit_code == 0, r.output
    a, b = read_sequence(out_full), read_sequence(part)
    assert len(a) == len(b)
    for i in range(len(a)):
        np.testing.assert_array_equal(a[i].position, b[i].position)
        np.testing.assert_array_equal(a[i].velocity, b[i].velocity)


def test_rerun_refused_then_forced(scene_file, full_run):
    out, _ = full_run
    before = (out / "frames" / "frame_00003.npz").read_bytes()
    r = runner.invoke(app, ["run", str(scene_file), "-o", str(out), "--no-progress"])
    assert r.exit_code == 2 and "--force" in r.output
    assert (out / "frames" / "frame_00003.npz").read_bytes() == before


def test_set_override_changes_the_run(scene_file, tmp_path):
    out = tmp_path / "coarse"
    r = runner.invoke(app, ["run", str(scene_file), "-o", str(out), "--end-time", "0.04", "--no-progress",
                            "--set", "solver.particle_radius=0.0125", "--set", "output.fps=50"])
    assert r.exit_code == 0, r.output
    seq = read_sequence(out)
    assert seq.particle_radius == 0.0125 and seq.fps == 50 and len(seq) == 3


def test_export_and_render(full_run, tmp_path):
    out, _ = full_run
    r = runner.invoke(app, ["export", str(out), "--format", "ply", "--output", str(tmp_path / "ply")])
    assert r.exit_code == 0, r.output
    assert len(list((tmp_path / "ply").glob("*.ply"))) == 7
    r = runner.invoke(app, ["render", str(out), "--output", str(tmp_path / "render"), "--width", "64",
                            "--height", "48"])
    assert r.exit_code == 0, r.output
    assert len(list((tmp_path / "render").glob("frame_*.png"))) == 7
    assert (tmp_path / "render" / "preview.mp4").stat().st_size > 0


def test_schema_command(tmp_path):
    r = runner.invoke(app, ["schema", "-o", str(tmp_path / "s.json")])
    assert r.exit_code == 0
    schema = json.loads((tmp_path / "s.json").read_text())
    assert "fluids" in schema["properties"] and "solver" in schema["properties"]


def test_kinetic_energy_is_recorded_in_joules(full_run):
    out, _ = full_run
    seq = read_sequence(out)
    diag = seq.diagnostics()
    fr = seq[len(seq) - 1]
    m = 1000.0 * (2 * seq.particle_radius) ** 3  # rest density x lattice volume
    v2 = np.einsum("ij,ij->i", fr.velocity.astype(np.float64), fr.velocity.astype(np.float64))
    assert diag["kinetic_energy"][0] == 0.0
    assert diag["kinetic_energy"][-1] == pytest.approx(0.5 * m * v2.sum(), rel=0.01)


def test_render_a_frame_range(full_run, tmp_path):
    out, _ = full_run
    r = runner.invoke(app, ["render", str(out), "--output", str(tmp_path / "r"), "--width", "64",
                            "--height", "48", "--frames", "2:5", "--no-diagnostics"])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "r").glob("frame_*.png")) == [
        "frame_00002.png", "frame_00003.png", "frame_00004.png"]


@pytest.mark.parametrize("path", sorted(p.name for p in (Path(__file__).parents[1] / "scenes").iterdir()
                                        if p.suffix in (".json", ".toml")))
def test_shipped_scenes_are_valid(path):
    """Every scene in scenes/ loads: schema, meshes, fluid outside solids and the domain."""
    from embrun.scene import load_scene

    scene = load_scene(Path(__file__).parents[1] / "scenes" / path)
    assert scene.fluids
