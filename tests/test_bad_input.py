"""Bad input gets one clear message naming the problem, exit code 2, no traceback, nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from embrun.cli import app

runner = CliRunner()

GOOD = {
    "domain": {"min": [0, 0, 0], "max": [1, 1, 1]},
    "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.3, 0.3, 0.3]}],
    "solver": {"type": "dfsph", "particle_radius": 0.05},
    "output": {"end_time": 0.05},
}


def with_(**changes):
    d = json.loads(json.dumps(GOOD))
    for path, value in changes.items():
        node = d
        keys = path.split("__")
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        node[keys[-1]] = value
    return d


PADDLE = {"shape": "box", "min": [0.5, 0, 0], "max": [0.6, 0.5, 1]}
OPEN_MESH = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\n"  # one face missing


def run_cli(tmp_path: Path, scene_text: str, suffix=".json", extra=()):
    scene = tmp_path / f"scene{suffix}"
    scene.write_text(scene_text)
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(scene), "-o", str(out), "--no-progress", *extra])
    return result, out


CASES = {
    "malformed json": ('{"fluids": [', ".json", (), "malformed JSON at line 1"),
    "malformed toml": ("fluids = [[", ".toml", (), "malformed TOML"),
    "unknown format": ("{}", ".yaml", (), "allowed: .json, .toml"),
    "unknown field": (json.dumps(with_(solver__viscosityy=1)), ".json", (), "solver.dfsph.viscosityy: unknown field"),
    "wrong type": (json.dumps(with_(solver__particle_radius="big")), ".json", (), "solver.dfsph.particle_radius"),
    "zero size": (json.dumps(with_(solver__particle_radius=0)), ".json", (), "greater than 0"),
    "negative box": (json.dumps(with_(fluids__0__max=[-0.3, 0.3, 0.3])), ".json", (), "must be greater than min"),
    "no fluid": (json.dumps(with_(fluids=[])), ".json", (), "fluids"),
    "unknown solver": (json.dumps(with_(solver__type="iisph")), ".json", (), "solver"),
    "fluid outside domain": (json.dumps(with_(fluids__0__max=[0.3, 1.5, 0.3])), ".json", (), "outside the domain"),
    "unknown device": (json.dumps(GOOD), ".json", ("--device", "tpu"), "unknown device 'tpu'"),
    "bad override": (json.dumps(GOOD), ".json", ("--set", "solver.particle_radius"), "expected key=value"),
    "override wrong value": (json.dumps(GOOD), ".json", ("--set", "output.fps=-3"), "output.fps"),
    "zero threads": (json.dumps(GOOD), ".json", ("--threads", "0"), "give 1 or more CPU threads"),
    "moving obstacle with sph": (
        json.dumps(with_(obstacles=[dict(PADDLE, velocity=[1, 0, 0])])), ".json", (),
        "obstacles.0.velocity: moving obstacles need solver.type = 'flip'"),
    "surface tension with flip": (
        json.dumps(with_(solver={"type": "flip", "resolution": 16}, material={"surface_tension": 0.5})), ".json", (),
        "material.surface_tension: the flip solver has no surface tension or adhesion"),
    "hybrid band narrower than the support": (
        json.dumps(with_(solver={"type": "hybrid", "band_width": 2})), ".json", (),
        "band_width 2 diameters is narrower than the kernel support"),
    "hybrid coarse factor below 2": (
        json.dumps(with_(solver={"type": "hybrid", "coarse_factor": 1})), ".json", (),
        "solver.hybrid.coarse_factor"),
    "negative stop time": (json.dumps(with_(obstacles=[dict(PADDLE, stop_time=-1)])), ".json", (),
                           "obstacles.0.box.stop_time"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scene_refused(tmp_path, case):
    text, suffix, extra, message = CASES[case]
    result, out = run_cli(tmp_path, text, suffix, extra)
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert "Traceback" not in result.output
    assert not out.exists()


def test_missing_scene_file(tmp_path):
    result = runner.invoke(app, ["run", str(tmp_path / "nope.json"), "-o", str(tmp_path / "o")])
    assert result.exit_code == 2 and "does not exist" in result.output


def test_missing_mesh_refused(tmp_path):
    scene = with_(obstacles=[{"shape": "mesh", "path": "missing.obj"}])
    result, out = run_cli(tmp_path, json.dumps(scene))
    assert result.exit_code == 2 and "missing.obj" in result.output
    assert not out.exists()


def test_open_mesh_refused(tmp_path):
    (tmp_path / "open.obj").write_text(OPEN_MESH)
    scene = with_(obstacles=[{"shape": "mesh", "path": "open.obj", "translate": [0.5, 0.5, 0.5], "scale": 0.2}])
    result, out = run_cli(tmp_path, json.dumps(scene))
    assert result.exit_code == 2 and "not closed" in result.output, result.output
    assert not out.exists()


def test_fluid_overlapping_obstacle_refused(tmp_path):
    scene = with_(obstacles=[{"shape": "sphere", "center": [0.2, 0.2, 0.2], "radius": 0.1}])
    result, out = run_cli(tmp_path, json.dumps(scene))
    assert result.exit_code == 2 and "overlaps obstacles.0" in result.output, result.output
    assert not out.exists()


def test_resume_of_nothing_refused(tmp_path):
    result, out = run_cli(tmp_path, json.dumps(GOOD), extra=("--resume",))
    assert result.exit_code == 2 and "no embrun run to resume" in result.output


def test_info_on_a_folder_that_is_not_a_sequence(tmp_path):
    result = runner.invoke(app, ["info", str(tmp_path)])
    assert result.exit_code == 2 and "not an embrun Sequence" in result.output


def test_cuda_asked_for_without_a_gpu(tmp_path):
    from conftest import HAS_CUDA

    if HAS_CUDA:
        pytest.skip("this machine has a CUDA device")
    result, out = run_cli(tmp_path, json.dumps(GOOD), extra=("--device", "cuda"))
    assert result.exit_code == 2 and "no CUDA device" in result.output
    assert not out.exists()


def test_malformed_thread_count_in_the_environment(tmp_path, monkeypatch):
    from embrun.launch import settings

    monkeypatch.setattr(settings, "_num_threads", None)
    monkeypatch.setenv("EMBRUN_THREADS", "two")
    result, out = run_cli(tmp_path, json.dumps(GOOD))
    assert result.exit_code == 2 and "EMBRUN_THREADS='two'" in result.output
    assert "Traceback" not in result.output and not out.exists()


@pytest.mark.parametrize("value", ["fast", "-5", "nan"])
def test_malformed_worker_spin_time_in_the_environment(tmp_path, monkeypatch, value):
    monkeypatch.setenv("EMBRUN_SPIN_US", value)
    result, out = run_cli(tmp_path, json.dumps(GOOD))
    assert result.exit_code == 2 and f"EMBRUN_SPIN_US={value!r}" in result.output
    assert "Traceback" not in result.output and not out.exists()


@pytest.mark.parametrize("name", ["EMBRUN_DIRECT_LAUNCH", "EMBRUN_NATIVE_POOL"])
@pytest.mark.parametrize("value", ["off", "yes", "2"])
def test_malformed_cpu_switch_in_the_environment(tmp_path, monkeypatch, name, value):
    monkeypatch.setenv(name, value)
    result, out = run_cli(tmp_path, json.dumps(GOOD))
    assert result.exit_code == 2 and f"{name}={value!r}: give 0 (off) or 1 (on)" in result.output
    assert "Traceback" not in result.output and not out.exists()

