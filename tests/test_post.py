"""The post-process base: a toy post-process in a few lines, its derived Sequence, resume
(finished frames skipped, changed parameters or input refused), progress, claimed outputs,
file outputs, and `embrun run --force` clearing what post-processes of the run made."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
from synthetic_sequences import falling_sphere
from test_driver import ballistic, small_scene  # noqa: F401  (the stand-in solver fixture)
from typer.testing import CliRunner

import embrun.cli.info  # noqa: F401  (registers the command)
from embrun import simulation
from embrun.cli.common import app
from embrun.io.owned_outputs import MANIFEST, OutputCollisionError, claim_outputs
from embrun.io.sequence import META_FILE, SequenceError, read_sequence
from embrun.post.base import FilePostProcess, SequencePostProcess
from embrun.scene import SceneError


# --- a whole post-process: parameters with a check, and what it does to one frame ---
@dataclass
class ScaleParams:
    factor: float = 2.0

    def check(self) -> None:
        if not self.factor > 0:
            raise SceneError(f"factor must be > 0, got {self.factor}")


class ScaleVelocity(SequencePostProcess):
    name = "scale_velocity"
    params_type = ScaleParams

    def process_frame(self, frame, seq):
        return replace(frame, attributes={**frame.attributes, "velocity": frame.velocity * self.params.factor})
# ---


class Centroids(FilePostProcess):
    """A file post-process: the particles' centroid of each frame as a text file."""

    name = "centroid"
    params_type = ScaleParams

    def process_frame(self, frame, seq):
        return frame.position.mean(axis=0) * self.params.factor

    def frame_files(self, folder, index):
        return [folder / f"centroid_{index:05d}.txt"]

    def write_outputs(self, result, files):
        files[0].write_text(" ".join(map(str, result.tolist())))


@pytest.fixture
def src(tmp_path):
    return falling_sphere(tmp_path / "in", frames=4)


def test_toy_post_process_writes_a_derived_sequence(src):
    """INPUT/scale_velocity is a Sequence: the same frames with velocities scaled, the input's
    metadata, and derived_from naming the input, the post-process and its parameters."""
    assert ScaleVelocity(ScaleParams(3.0)).run(src) == [0, 1, 2, 3]
    out = read_sequence(src.path / "scale_velocity")
    assert len(out) == len(src)
    for a, b in zip(src, out, strict=True):
        assert b.time == a.time and b.step == a.step
        assert np.array_equal(b.position, a.position) and np.array_equal(b["id"], a["id"])
        assert np.array_equal(b.velocity, a.velocity * np.float32(3.0))
    assert (out.fps, out.particle_radius, out.scene) == (src.fps, src.particle_radius, src.scene)
    d = out.derived_from
    assert d["path"] == str(src.path) and d["process"] == "scale_velocity" and d["params"] == {"factor": 3.0}


def test_resume_skips_finished_frames(src):
    """Resuming processes only the frames whose outputs are missing; the others stay as they are."""
    assert ScaleVelocity().run(src, frames=[0, 1]) == [0, 1]
    out = src.path / "scale_velocity"
    before = (out / "frames" / "frame_00000.npz").stat().st_mtime_ns
    assert ScaleVelocity().run(src, resume=True) == [2, 3]
    (out / "frames" / "frame_00001.npz").unlink()
    assert ScaleVelocity().run(src, resume=True) == [1]
    assert (out / "frames" / "frame_00000.npz").stat().st_mtime_ns == before
    assert len(read_sequence(out)) == 4


def test_resume_refuses_changed_parameters_or_a_remade_input(src, tmp_path):
    """Other parameters (named with both values) or an input made again since are refused
    before anything is written."""
    ScaleVelocity().run(src, frames=[0])
    with pytest.raises(SequenceError, match=r"factor=2\.0, not factor=3\.0"):
        ScaleVelocity(ScaleParams(3.0)).run(src, resume=True)
    assert not (src.path / "scale_velocity" / "frames" / "frame_00001.npz").exists()
    remade = falling_sphere(tmp_path / "in", frames=4, fps=25.0)
    with pytest.raises(SequenceError, match="made again"):
        ScaleVelocity().run(remade, resume=True)


def test_progress_reports_each_frame(src):
    """progress(done, total, frame_index) after each frame processed."""
    calls = []
    ScaleVelocity().run(src, frames=[1, 3], progress=lambda *a: calls.append(a))
    assert calls == [(1, 2, 1), (2, 2, 3)]


def test_bad_parameter_refused_naming_it(src):
    """The parameters' check() runs when the post-process is made; the message names the field."""
    with pytest.raises(SceneError, match="factor must be > 0"):
        ScaleVelocity(ScaleParams(0.0))


def test_files_of_others_are_never_replaced(src, tmp_path):
    """An output folder holding someone else's files (or the input Sequence itself) is
    refused and left as it was."""
    mine = tmp_path / "mine"
    (mine / "frames").mkdir(parents=True)
    (mine / "frames" / "frame_00000.npz").write_bytes(b"not ours")
    with pytest.raises(OutputCollisionError, match="frame_00000.npz"):
        ScaleVelocity().run(src, output=mine)
    assert (mine / "frames" / "frame_00000.npz").read_bytes() == b"not ours"
    assert not (mine / META_FILE).exists()
    before = (src.path / META_FILE).read_bytes()
    with pytest.raises(OutputCollisionError, match=META_FILE):
        ScaleVelocity().run(src, output=src.path)
    assert (src.path / META_FILE).read_bytes() == before


def test_file_post_process_records_parameters_and_resumes(src):
    """A file post-process writes its files and <name>.json; resuming checks the parameters."""
    assert Centroids().run(src, frames=[0, 1]) == [0, 1]
    folder = src.path / "centroid"
    assert json.loads((folder / "centroid.json").read_text()) == {"factor": 2.0}
    got = np.array([float(w) for w in (folder / "centroid_00001.txt").read_text().split()])
    assert np.allclose(got, 2.0 * src[1].position.mean(axis=0))
    assert Centroids().run(src, resume=True) == [2, 3]
    with pytest.raises(SequenceError, match=r"factor=2\.0, not factor=1\.0"):
        Centroids(ScaleParams(1.0)).run(src, resume=True)


def test_force_rerun_clears_what_post_processes_of_the_run_made(tmp_path, ballistic):  # noqa: F811
    """`--force` removes the folders that post-processes, renders and exports of the run
    claimed (found by their manifests, not by name) and leaves other folders alone."""
    out = tmp_path / "run"
    simulation.simulate(small_scene(end_time=0.1), out, device="cpu")
    ScaleVelocity().run(read_sequence(out))
    Centroids().run(read_sequence(out))
    (nested,) = claim_outputs(out / "export" / "ply", [out / "export" / "ply" / "frame_00000.ply"])
    nested.write_text("ply")
    (out / "notes").mkdir()
    (out / "notes" / "mine.txt").write_text("keep me")
    simulation.simulate(small_scene(end_time=0.1), out, device="cpu", force=True)
    left = sorted(p.name for p in Path(out).iterdir())
    assert left == [MANIFEST, "checkpoints", "frames", "notes", META_FILE, "summary.json"]
    assert (out / "notes" / "mine.txt").read_text() == "keep me"


def test_frames_outside_the_input_refused(src):
    """A frame index the input does not have is refused before anything is written."""
    with pytest.raises(SequenceError, match="frame 7 is not in"):
        ScaleVelocity().run(src, frames=[0, 7])
    assert not (src.path / "scale_velocity").exists()


def test_info_shows_where_a_derived_sequence_came_from(src):
    """`embrun info` of a post-process's output names its post-process."""
    ScaleVelocity().run(src)
    r = CliRunner().invoke(app, ["info", str(src.path / "scale_velocity"), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["derived_from"]["process"] == "scale_velocity"
