"""SPH runs are sized from the scene before sampling (embrun.sph.memory_estimate): the
particle counts match the sampling's, the byte estimate bounds the solver's memory, and a
scene beyond the machine's memory or the sampling's work limit is refused before any
sampling, with exit 2, the estimate and the field in the message, and nothing written."""

from __future__ import annotations

import json

import pytest
from folder_snapshot import assert_untouched, snapshot
from typer.testing import CliRunner

from embrun.cli import app
from embrun.memory import device_bytes
from embrun.scene import scene_from_dict
from embrun.solver import make_solver
from embrun.sph import memory_estimate
from embrun.sph import particles as sph_particles
from embrun.sph.memory_estimate import estimate

runner = CliRunner()
UNIT = {"min": [0, 0, 0], "max": [1, 1, 1]}

SCENES = {
    "box": {"fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.5, 0.5, 0.5]}]},
    "sphere": {"fluids": [{"shape": "sphere", "center": [0.5, 0.5, 0.5], "radius": 0.3}]},
    "obstacles": {"fluids": [{"shape": "box", "min": [0, 0, 0], "max": [1, 0.3, 1]}],
                  "obstacles": [{"shape": "box", "min": [0.2, 0.5, 0.2], "max": [0.5, 0.8, 0.5]},
                                {"shape": "sphere", "center": [0.7, 0.7, 0.7], "radius": 0.15}]},
    "open domain with a floor": {"domain": {**UNIT, "walls": False},
                                 "fluids": [{"shape": "box", "min": [0, 0.1, 0], "max": [0.5, 0.5, 0.5]}],
                                 "obstacles": [{"shape": "box", "min": [-0.1, -0.1, -0.1], "max": [1.1, 0.1, 1.1]}]},
}


@pytest.mark.parametrize("name", sorted(SCENES))
@pytest.mark.parametrize("solver", ["dfsph", "wcsph"])
def test_the_estimate_matches_the_sampling_and_bounds_the_memory(name, solver):
    """Fluid count exact for boxes, at most 30 % high otherwise; boundary count at least
    the sampled one and at most 50 % high (a thin obstacle's shell is its whole volume);
    the bytes at least the solver's Warp memory, at most three times it."""
    scene = scene_from_dict({"domain": UNIT, **SCENES[name], "solver": {"type": solver, "particle_radius": 0.02}})
    est = estimate(scene)
    s = make_solver(scene, "cpu")
    assert s.n <= est.fluid <= 1.3 * s.n
    if all(f.shape == "box" for f in scene.fluids):
        assert est.fluid == s.n
    assert s.boundary.n <= est.boundary <= 1.5 * s.boundary.n
    assert device_bytes(s) <= est.bytes <= 3 * device_bytes(s)


def _no_sampling(*args, **kwargs):
    raise AssertionError("the scene was sampled before it was refused")


def refused(tmp_path, monkeypatch, scene: dict, memory_gib: float) -> str:
    """Run ``scene`` with ``memory_gib`` of memory; assert the refusal contract; return the message."""
    monkeypatch.setattr(memory_estimate, "available_memory", lambda device: int(memory_gib * 2**30))
    monkeypatch.setattr(sph_particles, "sample_fluids", _no_sampling)
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene))
    before = snapshot(tmp_path)
    result = runner.invoke(app, ["run", str(path), "-o", str(tmp_path / "out"), "--no-progress", "--device", "cpu"])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and isinstance(result.exception, SystemExit)
    assert_untouched(before, snapshot(tmp_path))
    return " ".join(result.output.split())


def _scene(solver="dfsph", r=0.01, domain=UNIT, fluids=None, obstacles=()):
    return {"domain": domain, "fluids": fluids or [{"shape": "box", "min": [0, 0, 0], "max": [0.3, 0.3, 0.3]}],
            "obstacles": list(obstacles), "solver": {"type": solver, "particle_radius": r}}


BEYOND_MEMORY = {
    "tiny radius (dfsph)": _scene(r=1e-4),
    "tiny radius (wcsph)": _scene("wcsph", r=5e-5),
    "a radius of 1e-300": _scene(r=1e-300),
    "a 10 km domain": _scene(domain={"min": [0, 0, 0], "max": [1e4, 1e4, 10]}),
    "a 10 km obstacle": _scene(domain={"min": [0, 0, 0], "max": [1e4, 1, 1]}, obstacles=[
        {"shape": "box", "min": [1, 0.5, 0], "max": [1e4, 0.9, 1]}]),
    "a sphere fluid filling the domain": _scene(r=4e-4, fluids=[{"shape": "sphere", "center": [0.5] * 3,
                                                                 "radius": 0.5}]),
}


@pytest.mark.parametrize("case", sorted(BEYOND_MEMORY))
def test_beyond_memory_refused_before_sampling(tmp_path, monkeypatch, case):
    message = refused(tmp_path, monkeypatch, BEYOND_MEMORY[case], memory_gib=16)
    assert message.startswith("error: solver.particle_radius: at ")
    assert "GiB, more than 75 % of the 16.0 GiB of 'cpu'" in message and "fluid and" in message, message


def test_too_much_sampling_work_refused(tmp_path, monkeypatch):
    """1000 fluid slabs: each sampled against all the earlier ones (5e9 tests) on ample memory."""
    slabs = [{"shape": "box", "min": [k / 1000, 0, 0], "max": [(k + 1) / 1000, 1, 1]} for k in range(1000)]
    message = refused(tmp_path, monkeypatch, _scene(r=0.005, fluids=slabs), memory_gib=1024)
    assert "1000 fluid volumes and 0 obstacles" in message and "point-shape tests, more than 1e+09" in message


def test_a_scene_within_the_estimate_runs(tmp_path):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps({**_scene(r=0.05), "output": {"end_time": 0.04}}))
    result = runner.invoke(app, ["run", str(path), "-o", str(tmp_path / "out"), "--no-progress", "--device", "cpu"])
    assert result.exit_code == 0, result.output
