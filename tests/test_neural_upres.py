"""Neural up-resing, inference side: `embrun upres` writes a Sequence the other commands read,
follows the LR motion frame to frame, refuses bad input; torch stays out of the simulation path."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from neural_pairs import LR_RADIUS, make_tiny_dataset, tiny_scene
from typer.testing import CliRunner

import embrun
from embrun.cli import app
from embrun.neural.model import ModelConfig, UpresNet, save_model
from embrun.neural.upres import NeuralUpres, UpresParams
from embrun.scene import scene_from_dict

runner = CliRunner()


@pytest.fixture(scope="module")
def lr_run(tmp_path_factory) -> Path:
    return make_tiny_dataset(tmp_path_factory.getbasetemp() / "neural_tiny") / "samples" / "s0002" / "lr"


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    """A model with small random weights (its children move off the sub-lattice)."""
    torch.manual_seed(0)
    model = UpresNet(ModelConfig(hidden=8))
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0.0, 0.05)
    path = tmp_path_factory.mktemp("model") / "m.pt"
    save_model(model, path)
    return path


def flicker(seq: embrun.Sequence) -> float:
    """Mean |x(t+1) - 2 x(t) + x(t-1)| / dt^2 of the output particles, by id."""
    frames = [seq[i] for i in range(len(seq))]
    acc = []
    for a, b, c in zip(frames, frames[1:], frames[2:], strict=False):
        assert np.array_equal(a["id"], b["id"]) and np.array_equal(b["id"], c["id"])
        dt = b.time - a.time
        acc.append(np.linalg.norm(c.position - 2 * b.position + a.position, axis=1).mean() / dt**2)
    return float(np.mean(acc))


def test_upres_writes_a_sequence_that_export_render_and_surface_read(lr_run, model_file, tmp_path):
    """k = 8 children per LR particle at half the radius, distinct ids, every frame; the other
    commands read the output."""
    out = tmp_path / "up"
    r = runner.invoke(app, ["upres", str(lr_run), "-o", str(out), "--model", str(model_file)])
    assert r.exit_code == 0, r.output
    lr, up = embrun.read_sequence(lr_run), embrun.read_sequence(out)
    assert len(up) == len(lr) and up.particle_radius == pytest.approx(lr.particle_radius / 2)
    for i in (0, len(lr) - 1):
        assert len(up[i]) == 8 * len(lr[i]) and len(np.unique(up[i]["id"])) == len(up[i])
        lo, hi = up.bounds
        assert np.all(up[i].position >= lo - 1e-6) and np.all(up[i].position <= hi + 1e-6)
    assert up.derived_from["params"]["model"] == str(model_file)
    for cmd in (["export", str(out), "--format", "ply", "--frames", "0:2"],
                ["render", str(out), "--frames", "0:2", "--width", "160", "--height", "90"],
                ["surface", str(out), "--frames", "0:1"]):
        r = runner.invoke(app, cmd)
        assert r.exit_code == 0, (cmd, r.output)


class JitteryUpres(NeuralUpres):
    """A model whose predictions jitter from frame to frame (noise of 0.3 LR radii)."""

    def predict(self, now, before, radius):
        rng = np.random.default_rng(int(1e6 * float(now[0][0, 0])))
        pred = super().predict(now, before, radius)
        return pred + rng.normal(0.0, 0.3 * radius, size=pred.shape)


def test_upres_follows_the_lr_motion_without_flicker(lr_run, model_file, tmp_path):
    """Semi-Lagrangian coherence: with predictions that jitter from frame to frame, advecting
    the previous result and blending 0.35 of the way to each new prediction at least halves
    the mean frame-to-frame acceleration of jumping to it (blend 1); the first frame is the
    prediction itself."""
    lr = embrun.read_sequence(lr_run)
    JitteryUpres(model_file, UpresParams(blend=0.35)).run(lr, tmp_path / "smooth")
    JitteryUpres(model_file, UpresParams(blend=1.0)).run(lr, tmp_path / "jumpy")
    smooth, jumpy = embrun.read_sequence(tmp_path / "smooth"), embrun.read_sequence(tmp_path / "jumpy")
    np.testing.assert_array_equal(smooth[0].position, jumpy[0].position)
    assert flicker(smooth) < 0.5 * flicker(jumpy)


class FreshUpres(NeuralUpres):
    """The post-process recomputing frame t - 1's inputs, graph and encoding every frame."""

    def predict(self, now, before, radius):
        self.kept = None
        return super().predict(now, before, radius)


def test_upres_reusing_the_previous_frames_encoding_changes_nothing(lr_run, model_file, tmp_path):
    """Each frame's prediction reuses the previous frame's inputs, graph and encoding for t - 1:
    the output is bitwise what recomputing them from the previous frame's particles gives."""
    lr = embrun.read_sequence(lr_run)
    NeuralUpres(model_file).run(lr, tmp_path / "kept")
    FreshUpres(model_file).run(lr, tmp_path / "fresh")
    kept, fresh = embrun.read_sequence(tmp_path / "kept"), embrun.read_sequence(tmp_path / "fresh")
    assert len(kept) == len(fresh) == len(lr) > 2
    for i in range(len(lr)):
        np.testing.assert_array_equal(kept[i].position, fresh[i].position)
    assert not np.array_equal(kept[1].position, kept[0].position)


def _one_error(r) -> str:
    lines = [line for line in r.output.strip().splitlines() if line.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error:"), r.output
    return lines[0]


def test_a_wrong_model_file_exits_2_and_writes_nothing(lr_run, tmp_path):
    """A file that is not a model: one message naming --model and the file; no output folder."""
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    out = tmp_path / "up"
    line = _one_error(runner.invoke(app, ["upres", str(lr_run), "-o", str(out), "--model", str(bad)]))
    assert "--model" in line and "bad.pt" in line
    assert not out.exists()


def test_a_sequence_without_velocity_exits_2_and_writes_nothing(model_file, tmp_path):
    """An LR run recorded without velocities: one message naming the attribute; no output."""
    scene = tiny_scene(0.15, 0.25, LR_RADIUS, end_time=0.05)
    scene["output"]["attributes"] = ["position"]
    embrun.simulate(scene_from_dict(scene), tmp_path / "lr", device="cpu")
    out = tmp_path / "up"
    line = _one_error(runner.invoke(app, ["upres", str(tmp_path / "lr"), "-o", str(out), "--model", str(model_file)]))
    assert "'velocity'" in line
    assert not out.exists()


def test_train_refuses_a_folder_that_is_no_dataset(tmp_path):
    """`embrun train` on a folder without dataset.json: one message, no model file."""
    line = _one_error(runner.invoke(app, ["train", str(tmp_path), "-o", str(tmp_path / "m.pt")]))
    assert "dataset.json" in line
    assert not (tmp_path / "m.pt").exists()


def test_missing_torch_names_the_extra(monkeypatch, lr_run, tmp_path):
    """Without PyTorch, `embrun upres` says which extra to install (exit 2)."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "torch" else real(name, *a))
    line = _one_error(runner.invoke(app, ["upres", str(lr_run), "-o", str(tmp_path / "up")]))
    assert "'neural' extra" in line


def test_the_simulation_path_does_not_import_torch(tmp_path):
    """`import embrun`, the CLI and `embrun run` load no PyTorch (a user who only simulates needs
    none of the extra)."""
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps(tiny_scene(0.15, 0.25, LR_RADIUS, end_time=0.05)))
    args = ["run", str(scene), "-o", str(tmp_path / "run"), "--device", "cpu"]
    code = ("import sys; import embrun; from typer.testing import CliRunner; from embrun.cli import app; "
            f"r = CliRunner().invoke(app, {args!r}); "
            "assert r.exit_code == 0, r.output; "
            "print('torch' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "False"


def test_the_shipped_model_is_small_has_a_card_and_is_the_default(lr_run, tmp_path):
    """The model in the package: under 10 MB, a model card beside it, and what `upres` uses
    without a model (its output carries its name)."""
    from embrun.neural.upres import DEFAULT_MODEL, upres

    assert DEFAULT_MODEL.is_file() and DEFAULT_MODEL.stat().st_size < 10 * 2**20
    card = (DEFAULT_MODEL.parent / "README.md").read_text()
    assert DEFAULT_MODEL.name in card and "Chamfer" in card
    upres(embrun.read_sequence(lr_run), tmp_path / "up")
    up = embrun.read_sequence(tmp_path / "up")
    assert up.derived_from["params"]["model"] == str(DEFAULT_MODEL)
    assert len(up[0]) == 8 * len(embrun.read_sequence(lr_run)[0])
