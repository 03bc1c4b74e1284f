"""Every failure a user can cause ends with one message naming the file or field, exit code
2 and no traceback, and leaves every byte that embrun did not write as it was:

- writing fails (a full disk, a read-only or forbidden folder, ``-o`` at a file or a
  dangling link, a name too long): one OutputError from the atomic writer; a run keeps its
  complete frames and ``--resume`` then finishes it, bitwise as an uninterrupted run;
- impossible solver settings;
- damaged inputs of the readers (summary.json for ``info``, frames with non-finite
  positions for ``surface``, frames whose attributes do not fit for render and export);
- Python API arguments of the wrong type raise the documented error types.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from folder_snapshot import snapshot
from typer.testing import CliRunner

import embrun
from embrun.cli import app

runner = CliRunner()

SCENE = {
    "name": "probe",
    "domain": {"min": [0, 0, 0], "max": [1, 1, 1]},
    "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.3, 0.3, 0.3]}],
    "solver": {"type": "flip", "resolution": 8},
    "output": {"end_time": 0.2, "fps": 30, "checkpoint_every": 2},
}


def scene_file(folder: Path, scene: dict = SCENE) -> Path:
    path = folder / "scene.json"
    path.write_text(json.dumps(scene))
    return path


def refused(args: list[str], *named: str):
    """Run the command; assert exit 2, one message, no traceback, naming ``named``."""
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 2, result.output
    assert isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    assert result.output.count("error:") == 1, result.output
    text = " ".join(result.output.split())
    for name in named:
        assert name in text, (name, result.output)
    return text


def assert_kept(before: dict[str, bytes], after: dict[str, bytes], written: tuple[str, ...] = ()) -> None:
    """Nothing of ``before`` changed or removed; new entries only under embrun's ``written``
    folders (relative paths)."""
    lost = sorted(k for k in before if after.get(k) != before[k])
    foreign = sorted(k for k in set(after) - set(before) if not k.startswith(written))
    assert not lost and not foreign, f"changed or removed {lost}, added {foreign}"


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Path:
    """A finished small FLIP run (7 frames), copied by each test that changes it."""
    root = tmp_path_factory.mktemp("run")
    result = runner.invoke(app, ["run", str(scene_file(root)), "-o", str(root / "run"),
                                 "--no-progress", "--device", "cpu"])
    assert result.exit_code == 0, result.output
    return root / "run"


@pytest.fixture
def run(run_folder, tmp_path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(run_folder, copy)
    (copy / "my_notes.txt").write_text("the user's own file")
    return copy


# -- 1. writing fails --------------------------------------------------------------------


def failing_savez(monkeypatch, after: int, code: int = errno.ENOSPC) -> None:
    """np.savez writes ``after`` files, then part of one and fails with ``code``."""
    real = np.savez
    calls = {"n": 0}

    def savez(f, **arrays):
        calls["n"] += 1
        if calls["n"] > after:
            f.write(b"PK\x03\x04 half a frame")
            raise OSError(code, os.strerror(code))
        return real(f, **arrays)

    monkeypatch.setattr(np, "savez", savez)


@pytest.mark.parametrize("after, lost, kept", [(9, "frame_00006", "up to frame 5"), (4, "state_00002", "up to frame 2"),
                                               (0, "frame_00000", "no frame was written")])
def test_full_disk_keeps_complete_frames_and_resume_finishes_bitwise(tmp_path, run_folder, monkeypatch,
                                                                     after, lost, kept):
    """A full disk in the middle of a run: exit 2 naming the file, 'no space left' and the
    frames kept; no half frame or temporary is left; --resume (once there is space) finishes
    the run with frames bitwise equal to an uninterrupted run's."""
    scene = scene_file(tmp_path)
    (tmp_path / "my_notes.txt").write_text("the user's own file")
    before = snapshot(tmp_path)
    out = tmp_path / "out"
    failing_savez(monkeypatch, after)
    text = refused(["run", scene, "-o", out, "--no-progress", "--device", "cpu"], "no space left", lost, kept)
    monkeypatch.undo()
    assert_kept(before, snapshot(tmp_path), ("out",))
    assert not list(out.rglob(".tmp-*")), "a temporary was left"
    frames = sorted(p.name for p in (out / "frames").glob("*.npz"))
    for name in frames:  # every frame left is whole
        with np.load(out / "frames" / name) as data:
            assert "position" in data.files
    if after == 0:
        assert "--resume" not in text
        return
    assert "--resume" in text
    result = runner.invoke(app, ["run", str(scene), "-o", str(out), "--resume", "--no-progress", "--device", "cpu"])
    assert result.exit_code == 0, result.output
    for p in sorted((run_folder / "frames").glob("*.npz")):
        assert (out / "frames" / p.name).read_bytes() == p.read_bytes(), p.name


@pytest.mark.parametrize("code, reason", [(errno.EROFS, "read-only"), (errno.EACCES, "permission denied"),
                                          (errno.EDQUOT, "quota")])
@pytest.mark.parametrize("command", [["export", "-f", "ply"], ["export", "-f", "vtk"], ["export", "-f", "bgeo"],
                                     ["render", "--width", "32", "--height", "32", "--no-diagnostics"]])
def test_post_process_write_failure_names_file_and_reason(run, monkeypatch, code, reason, command):
    """An export or render whose files cannot be written (read-only, forbidden, over quota:
    the rename onto the final name fails) stops with the file and the reason; the run's
    files are untouched and no temporary is left."""
    before = snapshot(run)
    real_replace = os.replace

    def replace(src, dst):
        if Path(dst).name.startswith(("frame_", "preview_")):
            raise OSError(code, os.strerror(code), str(dst))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    refused([command[0], run, *command[1:]], reason, "cannot write", str(run))
    assert_kept(before, snapshot(run), ("export/", "render/"))
    assert not list(run.rglob(".tmp-*"))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_output_folder(run, tmp_path):
    """A real read-only -o folder: exit 2 naming it."""
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        refused(["export", run, "-o", ro / "ply"], str(ro), "permission denied")
    finally:
        ro.chmod(0o755)


def blockers(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """-o values that cannot be folders, and what the message says about them."""
    a_file = tmp_path / "a_file.txt"
    a_file.write_text("not a folder")
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere")
    return {
        "a file": (a_file, "is a file, not a folder"),
        "inside a file": (a_file / "ply", "is a file, not a folder"),
        "a dangling link": (dangling, "which does not exist"),
        "below a dangling link": (dangling / "ply", "which does not exist"),
        "a name too long": (tmp_path / ("n" * 300), "too long"),
    }


@pytest.mark.parametrize("case", ["a file", "inside a file", "a dangling link", "below a dangling link",
                                  "a name too long"])
@pytest.mark.parametrize("command", [["export"], ["export", "-f", "usd"], ["render", "--width", "32",
                                                                             "--height", "32"]])
def test_output_that_cannot_be_a_folder(run, tmp_path, case, command):
    """export/render -o at a file, inside a file, at or below a dangling link, or with a name
    too long: exit 2 naming the path; nothing changes."""
    target, says = blockers(tmp_path)[case]
    before = snapshot(tmp_path)
    refused([command[0], run, "-o", target, *command[1:]], says, str(target)[:40])
    assert_kept(before, snapshot(tmp_path))


@pytest.mark.parametrize("case", ["a file", "a dangling link", "below a dangling link", "a name too long"])
def test_run_output_that_cannot_be_a_folder(tmp_path, case):
    """run -o at a file, at or below a dangling link, or with a name too long: exit 2
    naming it; nothing changes."""
    target, _ = blockers(tmp_path)[case]
    scene = scene_file(tmp_path)
    before = snapshot(tmp_path)
    refused(["run", scene, "-o", target, "--no-progress", "--device", "cpu"], str(target)[:40])
    assert_kept(before, snapshot(tmp_path))


def test_long_scene_name_still_exports(run):
    """A scene name longer than a file name may be: the USD and VTK files take its first 100
    characters."""
    meta = json.loads((run / "sequence.json").read_text())
    meta["scene"]["name"] = "n" * 400
    (run / "sequence.json").write_text(json.dumps(meta))
    for fmt, name in (("usd", "n" * 100 + ".usdc"), ("vtk", "n" * 100 + ".pvd")):
        result = runner.invoke(app, ["export", str(run), "-f", fmt])
        assert result.exit_code == 0, result.output
        assert (run / "export" / fmt / name).is_file()


# -- 2. impossible solver settings -------------------------------------------------------

IMPOSSIBLE = {
    "FLIP cell far too small": ({"type": "flip", "cell_size": 1e-300}, "solver.cell_size"),
    "FLIP cell too large": ({"type": "flip", "cell_size": 0.9}, "solver.cell_size"),
    "FLIP grid beyond memory": ({"type": "flip", "resolution": 1024}, "solver.resolution"),
    "FLIP steps across the whole grid": ({"type": "flip", "resolution": 8, "cfl": 1e300}, "solver.cfl"),
    "SPH particles larger than the fluid": ({"type": "dfsph", "particle_radius": 1.0}, "particle_radius"),
    "WCSPH particles larger than the fluid": ({"type": "wcsph", "particle_radius": 3.0}, "particle_radius"),
    "SPH particles far too small": ({"type": "wcsph", "particle_radius": 1e-300}, "solver.particle_radius"),
}


@pytest.mark.parametrize("case", IMPOSSIBLE)
def test_impossible_solver_settings(tmp_path, case):
    """Settings no solver can run: exit 2 naming the field; nothing written."""
    solver, field = IMPOSSIBLE[case]
    scene = scene_file(tmp_path, {**SCENE, "solver": solver})
    before = snapshot(tmp_path)
    refused(["run", scene, "-o", tmp_path / "out", "--no-progress", "--device", "cpu"], field)
    assert_kept(before, snapshot(tmp_path))


def test_no_particle_in_a_thin_domain(tmp_path):
    """A fluid thinner than a FLIP particle spacing holds no particle: exit 2 saying so."""
    scene = {**SCENE, "domain": {"min": [0, 0, 0], "max": [1, 1e-3, 1]},
             "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.3, 1e-3, 0.3]}]}
    before = snapshot(tmp_path)
    refused(["run", scene_file(tmp_path, scene), "-o", tmp_path / "out", "--no-progress", "--device", "cpu"],
            "no FLIP particles")
    assert_kept(before, snapshot(tmp_path), ("scene.json",))


def test_checkpoint_of_another_scene(run, tmp_path):
    """A checkpoint copied in from a run of another scene: --resume refuses it naming it."""
    other = dict(SCENE, solver={"type": "flip", "resolution": 12},
                 fluids=[{"shape": "box", "min": [0, 0, 0], "max": [0.5, 0.5, 0.5]}])
    runner.invoke(app, ["run", str(scene_file(tmp_path, other)), "-o", str(tmp_path / "other"),
                        "--no-progress", "--device", "cpu"])
    for p in (run / "checkpoints").glob("*.npz"):
        p.unlink()
    shutil.copy(tmp_path / "other" / "checkpoints" / "state_00002.npz", run / "checkpoints" / "state_00002.npz")
    for i in (3, 4, 5, 6):
        (run / "frames" / f"frame_{i:05d}.npz").unlink()
    before = snapshot(run)
    refused(["run", scene_file(run.parent), "-o", run, "--resume", "--no-progress", "--device", "cpu"],
            "checkpoint")
    assert_kept(before, snapshot(run))


# -- 3. readers ----------------------------------------------------------------------------

SUMMARIES = {"truncated": b'{"steps": 4', "a list": b"[1, 2]", "not UTF-8": b"\xff\xfe{",
             "null": b"null", "empty": b""}


@pytest.mark.parametrize("case", SUMMARIES)
def test_info_with_a_corrupt_summary(run, case):
    """info on a run whose summary.json is damaged: exit 2 naming the file; nothing changes."""
    (run / "summary.json").write_bytes(SUMMARIES[case])
    before = snapshot(run)
    refused(["info", run], "summary.json", "corrupt")
    assert_kept(before, snapshot(run))


def damage(run: Path, index: int, **arrays) -> None:
    """Frame ``index`` of ``run`` with ``arrays`` replaced."""
    path = run / "frames" / f"frame_{index:05d}.npz"
    with np.load(path) as data:
        content = {k: data[k] for k in data.files}
    content.update(arrays)
    with open(path, "wb") as f:
        np.savez(f, **content)


def positions(run: Path, index: int) -> np.ndarray:
    with np.load(run / "frames" / f"frame_{index:05d}.npz") as data:
        return data["position"].copy()


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("index", [0, 3])
def test_surface_of_a_frame_with_non_finite_positions(run, value, index):
    """surface on a frame holding NaN/±inf positions: exit 2 naming the frame (not a panic)."""
    pos = positions(run, index)
    pos[5, 1] = value
    damage(run, index, position=pos)
    before = snapshot(run)
    refused(["surface", run], f"frame {index}", f"frame_{index:05d}.npz", "non-finite")
    assert_kept(before, snapshot(run), ("surface/",))


def test_surface_with_a_zero_particle_radius(run):
    """surface on a Sequence whose particle radius is 0: exit 2 naming sequence.json."""
    meta = json.loads((run / "sequence.json").read_text())
    meta["particle_radius"] = 0.0
    (run / "sequence.json").write_text(json.dumps(meta))
    before = snapshot(run)
    refused(["surface", run], "sequence.json", "particle_radius")
    assert_kept(before, snapshot(run))


def test_surface_of_a_far_particle(run):
    """A particle 1e30 m away: splashsurf cannot build its grid; exit 2 naming the frame."""
    pos = positions(run, 2)
    pos[0] = 1e30
    damage(run, 2, position=pos)
    before = snapshot(run)
    refused(["surface", run], "frame 2", "cannot be meshed")
    assert_kept(before, snapshot(run), ("surface/",))


DAMAGED = {
    "velocity of another length": {"velocity": np.zeros((2, 3), np.float32)},
    "ids of another length": {"id": np.arange(7)},
    "text attribute": {"label": np.array(["a"] * 125)},
    "scalar attribute": {"density": np.float32(1000)},
}


@pytest.mark.parametrize("case", DAMAGED)
@pytest.mark.parametrize("command", [["export", "-f", "ply"], ["export", "-f", "vtk"], ["export", "-f", "usd"],
                                     ["export", "-f", "bgeo"], ["render", "--width", "32", "--height", "32"],
                                     ["surface"]])
def test_damaged_frame_named(run, case, command):
    """render/export/surface of a frame whose attributes do not fit its particles: exit 2
    naming the frame and the attribute."""
    damage(run, 4, **DAMAGED[case])
    before = snapshot(run)
    name = next(iter(DAMAGED[case]))
    refused([command[0], run, *command[1:]], "frame 4", "frame_00004.npz", f"'{name}'")
    assert_kept(before, snapshot(run), ("export/", "render/", "surface/"))


# -- 4. Python API arguments ---------------------------------------------------------------


def api_cases(scene_path: Path, out: Path):
    scene = embrun.load_scene(scene_path)
    return {
        "simulate(42)": (lambda: embrun.simulate(42, out), embrun.SceneError, "scene"),
        "simulate(a dict)": (lambda: embrun.simulate(SCENE, out), embrun.SceneError, "scene"),
        "simulate(a path)": (lambda: embrun.simulate(str(scene_path), out), embrun.SceneError, "scene"),
        "out_dir=None": (lambda: embrun.simulate(scene, out_dir=None), embrun.SequenceError, "out_dir"),
        "out_dir=3": (lambda: embrun.simulate(scene, 3), embrun.SequenceError, "out_dir"),
        "out_dir=''": (lambda: embrun.simulate(scene, ""), embrun.SequenceError, "out_dir"),
        "device=0": (lambda: embrun.simulate(scene, out, device=0), embrun.DeviceError, "device"),
        "end_time='1'": (lambda: embrun.simulate(scene, out, end_time="1"), embrun.SceneError, "end_time"),
        "end_time=inf": (lambda: embrun.simulate(scene, out, end_time=float("inf")), embrun.SceneError,
                         "end_time"),
        "resume='no'": (lambda: embrun.simulate(scene, out, resume="no"), embrun.SceneError, "resume"),
        "force=1": (lambda: embrun.simulate(scene, out, force=1), embrun.SceneError, "force"),
        "read_sequence(3.5)": (lambda: embrun.read_sequence(3.5), embrun.SequenceError, "path"),
        "read_sequence(None)": (lambda: embrun.read_sequence(None), embrun.SequenceError, "path"),
        "Sequence([1])": (lambda: embrun.Sequence([1]), embrun.SequenceError, "path"),
        "load_scene(None)": (lambda: embrun.load_scene(None), embrun.SceneError, "path"),
        "load_scene(a dict)": (lambda: embrun.load_scene(SCENE), embrun.SceneError, "path"),
        "overrides='a=1'": (lambda: embrun.load_scene(scene_path, "a=1"), embrun.SceneError, "overrides"),
        "overrides=[1]": (lambda: embrun.load_scene(scene_path, [1]), embrun.SceneError, "overrides"),
    }


@pytest.mark.parametrize("case", [
    "simulate(42)", "simulate(a dict)", "simulate(a path)", "out_dir=None", "out_dir=3", "out_dir=''",
    "device=0", "end_time='1'", "end_time=inf", "resume='no'", "force=1", "read_sequence(3.5)",
    "read_sequence(None)", "Sequence([1])", "load_scene(None)", "load_scene(a dict)", "overrides='a=1'",
    "overrides=[1]"])
def test_api_arguments_of_the_wrong_type(tmp_path, case):
    """The Python API refuses arguments of the wrong type with its documented error types,
    naming the parameter; nothing is written."""
    scene_path = scene_file(tmp_path)
    call, error, param = api_cases(scene_path, tmp_path / "out")[case]
    before = snapshot(tmp_path)
    with pytest.raises(error, match=f"^{param}: "):
        call()
    assert_kept(before, snapshot(tmp_path))


# -- the file system refuses a path given on the command line ------------------------------


@pytest.mark.parametrize("args", [
    ["info", "TOO_LONG"],
    ["run", "TOO_LONG/scene.json", "-o", "out", "--no-progress"],
    ["render", "TOO_LONG", "--width", "32", "--height", "32"],
    ["schema", "-o", "TOO_LONG/schema.json"],
    ["schema", "-o", "A_FILE/schema.json"],
])
def test_paths_the_file_system_refuses(tmp_path, monkeypatch, args):
    """Any command given a path the file system refuses (a name too long, a file where a
    folder belongs): exit 2 naming it; nothing changes."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("not a folder")
    says = "too long" if any("TOO_LONG" in a for a in args) else "is a file, not a folder"
    args = [a.replace("TOO_LONG", str(tmp_path / ("n" * 300))).replace("A_FILE", str(tmp_path / "a_file"))
            for a in args]
    before = snapshot(tmp_path)
    refused(args, says, str(tmp_path))
    assert_kept(before, snapshot(tmp_path))


@pytest.fixture
def small_disk(tmp_path):
    """A 256 KiB tmpfs at ``tmp_path/disk`` (root only; skipped where mounting is refused)."""
    import subprocess

    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield disk
    finally:
        subprocess.run(["umount", str(disk)], check=False)


def test_a_real_full_disk_then_resume(small_disk, run_folder):
    """A real full disk (a small tmpfs): exit 2 saying so, the complete frames kept; after
    space is freed (the tmpfs made larger) --resume finishes bitwise as an uninterrupted run."""
    import subprocess

    scene = dict(SCENE, output=dict(SCENE["output"], end_time=2.0, checkpoint_every=1))
    path = scene_file(small_disk.parent, scene)
    out = small_disk / "run"
    refused(["run", path, "-o", out, "--no-progress", "--device", "cpu"], "no space left", "is kept", "--resume")
    assert not list(out.rglob(".tmp-*"))
    subprocess.run(["mount", "-o", "remount,size=16m", str(small_disk)], check=True)
    result = runner.invoke(app, ["run", str(path), "-o", str(out), "--resume", "--no-progress", "--device", "cpu"])
    assert result.exit_code == 0, result.output
    assert len(list((out / "frames").glob("*.npz"))) == 61
    for p in sorted((run_folder / "frames").glob("*.npz")):  # the first 7 frames, as the short run's
        assert (out / "frames" / p.name).read_bytes() == p.read_bytes(), p.name


@pytest.mark.parametrize("command", [["export", "-f", "usd"], ["export", "-f", "ply"], ["surface"],
                                     ["render", "--width", "32", "--height", "32"],
                                     ["run", "--resume", "--end-time", "0.4", "--no-progress", "--device", "cpu"]])
def test_a_real_read_only_file_system(small_disk, run_folder, command):
    """A run on a file system mounted read-only: every writer stops with exit 2 saying so,
    naming the folder; not a byte changes."""
    import subprocess

    run = small_disk / "run"
    shutil.copytree(run_folder, run, ignore=shutil.ignore_patterns("checkpoints"))
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    before = snapshot(small_disk)
    target = [scene_file(small_disk.parent), "-o", run] if command[0] == "run" else [run]
    refused([command[0], *target, *command[1:]], "read-only", str(run))
    assert_kept(before, snapshot(small_disk))


def test_a_real_full_disk_under_a_render(small_disk, run_folder):
    """render onto a full disk: exit 2 naming the image and 'no space left'; no temporary."""
    import subprocess

    subprocess.run(["mount", "-o", "remount,size=24k", str(small_disk)], check=True)
    refused(["render", run_folder, "-o", small_disk / "render", "--width", "640", "--height", "480"],
            "no space left", "frame_00000.png")
    assert not list(small_disk.rglob(".tmp-*"))


def test_an_unfinished_video_is_refused(tmp_path):
    """ffmpeg reports a failed write only in its log: a video whose boxes do not fill it, or
    without its index, counts as unfinished (write_mp4 then raises OutputError)."""
    from embrun.render.video import mp4_complete, write_mp4

    path = write_mp4(tmp_path / "v.mp4", [np.zeros((16, 16, 3), np.uint8)] * 3, 10)
    assert mp4_complete(path)
    data = path.read_bytes()
    for cut in (len(data) - 1, len(data) // 2, 7):
        (tmp_path / "cut.mp4").write_bytes(data[:cut])
        assert not mp4_complete(tmp_path / "cut.mp4"), cut


FRAME_DAMAGE = {
    "time of two numbers": ("time", np.array([0.0, 1.0])),
    "text step": ("step", np.array(["a"])),
    "kinetic energy per particle": ("kinetic_energy", np.zeros(3)),
    "complex positions": ("position", np.zeros((125, 3), np.complex64)),
    "text diagnostics": ("step_dt", np.array(["x"])),
}


@pytest.mark.parametrize("case", FRAME_DAMAGE)
@pytest.mark.parametrize("command", [["info"], ["export"], ["render", "--width", "32", "--height", "32"]])
def test_frame_arrays_of_the_wrong_kind(run, case, command):
    """A frame file whose single numbers are arrays, or whose arrays hold no numbers:
    exit 2 naming the frame and the array."""
    name, value = FRAME_DAMAGE[case]
    damage(run, 0, **{name: value})  # frame 0: the one info reads
    before = snapshot(run)
    refused([command[0], run, *command[1:]], "frame 0", "frame_00000.npz", f"'{name}'")
    assert_kept(before, snapshot(run), ("export/", "render/"))
