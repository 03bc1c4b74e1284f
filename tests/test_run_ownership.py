"""Issue 15, data loss: ``run --force`` removes only what embrun wrote, a run is recognised by
its format marker, resume checks the settings it continues with, stale temporaries of a
killed run are cleaned, and ``info`` checks the frames it reports.

Every refusal is checked through the CLI: exit code 2, one message naming the file or field,
no traceback, and (a snapshot of the folder before and after) not one byte changed. Where
embrun proceeds, the files it did not write are byte for byte as they were.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from folder_snapshot import assert_untouched, snapshot
from test_driver import ballistic, small_scene  # noqa: F401  (the stand-in solver fixture)
from typer.testing import CliRunner

from embrun import simulation
from embrun.cli import app
from embrun.io.owned_outputs import MANIFEST
from embrun.io.sequence import META_FILE, read_sequence
from embrun.post.base import SequencePostProcess

runner = CliRunner()

SCENE = {"fluids": [{"shape": "box", "min": [0.2, 0.2, 0.2], "max": [0.8, 0.8, 0.8]}],
         "output": {"fps": 20, "end_time": 0.5, "checkpoint_every": 3}}


@dataclass
class NoParams:
    pass


class Copy(SequencePostProcess):
    """A post-process that copies each frame (its folder is claimed like any post-process's)."""

    name = "copied"
    params_type = NoParams

    def process_frame(self, frame, seq):
        return frame


def cli(*args: str):
    return runner.invoke(app, [*map(str, args)])


def run_cli(tmp_path: Path, out: Path, *extra: str, end_time: float | None = None):
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(SCENE))
    args = ["run", scene, "-o", out, "--device", "cpu", "--no-progress", *extra]
    return cli(*args, *(["--end-time", end_time] if end_time is not None else []))


def assert_refused(r, *named: str) -> None:
    """Exit 2, one `error:` message naming each of ``named``, no traceback."""
    text = " ".join(r.output.split())
    assert r.exit_code == 2, r.output
    assert "error:" in text and "Traceback" not in text, r.output
    for name in named:
        assert name in text, (name, r.output)


def user_files(root: Path) -> dict[str, bytes]:
    """The files below ``root`` that embrun did not write (the tests put them there)."""
    return {k: v for k, v in snapshot(root).items() if "mine" in k or "user" in k}


@pytest.fixture
def run(tmp_path, ballistic):  # noqa: F811
    out = tmp_path / "run"
    simulation.simulate(small_scene(end_time=0.5), out, device="cpu")  # frames 0..10, checkpoints 0, 3, 6, 9
    return out


# --------------------------------------------------------------------- 1. --force keeps what is not embrun's
@pytest.mark.parametrize("where", ["mine.txt", "frames/mine.npz", "checkpoints/user_state.npz",
                                   "copied/frames/mine.txt", "new/deep/mine.bin", "frames/frame_user.npz"])
def test_force_keeps_files_embrun_did_not_write(tmp_path, run, where):
    """Files of the user's anywhere in the run (beside the frames, inside a post-process's
    folder, in folders of their own) survive `--force` byte for byte and are named; embrun's
    own files are made again."""
    Copy().run(read_sequence(run))
    (run / where).parent.mkdir(parents=True, exist_ok=True)
    (run / where).write_bytes(os.urandom(64))
    before = user_files(run)
    r = run_cli(tmp_path, run, "--force", end_time=0.1)
    assert r.exit_code == 0, r.output
    assert user_files(run) == before
    assert where.split("/")[-1] in r.output and "kept" in r.output
    assert len(read_sequence(run)) == 3 and not (run / "frames" / "frame_00010.npz").exists()
    assert not (run / "checkpoints" / "state_00009.npz").exists()
    assert not (run / "copied" / "frames" / "frame_00000.npz").exists()


def test_force_removes_folders_it_emptied_and_keeps_the_users_empty_ones(tmp_path, run):
    """A post-process's folder that held only embrun's files goes; an empty folder of the
    user's stays."""
    Copy().run(read_sequence(run))
    (run / "user_empty").mkdir()
    r = run_cli(tmp_path, run, "--force", end_time=0.1)
    assert r.exit_code == 0, r.output
    assert not (run / "copied").exists() and (run / "user_empty").is_dir()


def test_force_keeps_a_symlink_and_its_target(tmp_path, run):
    """A link the user put in frames/ stays, and the file it points to is not touched."""
    target = tmp_path / "user_target.bin"
    target.write_bytes(b"outside")
    (run / "frames" / "mine_link").symlink_to(target)
    r = run_cli(tmp_path, run, "--force", end_time=0.1)
    assert r.exit_code == 0, r.output
    assert (run / "frames" / "mine_link").is_symlink() and target.read_bytes() == b"outside"


@pytest.mark.parametrize("name", ["copied/frames/frame_00002.npz", "copied/sequence.json",
                                  "export/ply/frame_00004.ply"])
def test_force_keeps_an_edited_post_process_output(tmp_path, run, name):
    """An output of a post-process or an export that the user changed since embrun wrote it
    (size or time differ) is kept and named; the library returns it in RunSummary.kept."""
    Copy().run(read_sequence(run))
    assert cli("export", run, "--format", "ply").exit_code == 0
    edited = run / name
    edited.write_bytes(edited.read_bytes() + b"user edit")
    data = edited.read_bytes()
    s = simulation.simulate(small_scene(end_time=0.1), run, device="cpu", force=True)
    assert s.kept == [str(edited)] and edited.read_bytes() == data
    assert not (run / "copied" / "frames" / "frame_00001.npz").exists()
    assert not (run / "export" / "ply" / "frame_00001.ply").exists()


@pytest.mark.parametrize("name", ["frames/frame_00001.npz", "checkpoints/state_00000.npz", "summary.json",
                                  "frames/frame_00009.npz", "checkpoints/state_00009.npz"])
def test_force_refuses_to_overwrite_an_edited_file(tmp_path, run, name):
    """An edited file of the run's own (one the new run writes again, or a frame or
    checkpoint beyond it, which would be read as part of it): refused before anything is
    removed."""
    edited = run / name
    edited.write_bytes(b"user edit")
    before = snapshot(run)
    r = run_cli(tmp_path, run, "--force", end_time=0.1)
    assert_refused(r, Path(name).name, "changed since embrun wrote it")
    assert_untouched(before, snapshot(run))


def test_force_on_a_run_made_before_manifests(tmp_path, run):
    """A run without the outputs manifest (older embrun): its own files, by their exact
    names, are replaced; other files stay."""
    (run / MANIFEST).unlink()
    (run / "frames" / "mine.txt").write_text("keep")
    r = run_cli(tmp_path, run, "--force", end_time=0.1)
    assert r.exit_code == 0, r.output
    assert (run / "frames" / "mine.txt").read_text() == "keep" and len(read_sequence(run)) == 3


# --------------------------------------------------------------------- 2. a run is known by its format marker
def foreign(tmp_path: Path, meta) -> Path:
    other = tmp_path / "other_tool"
    (other / "frames").mkdir(parents=True)
    (other / META_FILE).write_text(meta if isinstance(meta, str) else json.dumps(meta))
    (other / "frames" / "frame_00000.npz").write_bytes(os.urandom(100))
    return other


@pytest.mark.parametrize("meta, named", [
    ({"frames": 10, "fps": 24}, "'format'"),
    ({"format": "houdini-cache", "version": 1}, "houdini-cache"),
    ({"format": "embrun-sequence", "version": 7}, "'version'"),
    ([1, 2, 3], "list"),
    ("not json {", "corrupt"),
])
def test_force_refuses_another_tools_folder(tmp_path, ballistic, meta, named):  # noqa: F811
    """A folder whose sequence.json is not embrun's (no or another format marker, a newer
    version, a list, not JSON) is never replaced by `--force`."""
    other = foreign(tmp_path, meta)
    before = snapshot(other)
    r = run_cli(tmp_path, other, "--force")
    assert_refused(r, "not an embrun run", META_FILE, named)
    assert_untouched(before, snapshot(other))


BAD_META = {
    "a list": ("[]", "list"),
    "not JSON": ("{", "corrupt"),
    "no fps": (lambda m: m.pop("fps"), "'fps'"),
    "negative fps": (lambda m: m.update(fps=-20), "'fps'"),
    "NaN radius": (lambda m: m.update(particle_radius=float("nan")), "'particle_radius'"),
    "no domain": (lambda m: m.pop("domain"), "'domain'"),
    "no scene": (lambda m: m.pop("scene"), "'scene'"),
    "solver a number": (lambda m: m.update(solver=3), "'solver'"),
}
COMMANDS = {
    "info": lambda out: ["info", out],
    "export": lambda out: ["export", out, "--format", "ply"],
    "render": lambda out: ["render", out],
    "surface": lambda out: ["surface", out],
}


@pytest.mark.parametrize("command", [*COMMANDS, "resume"])
@pytest.mark.parametrize("case", list(BAD_META))
def test_bad_metadata_refused_everywhere_it_is_read(tmp_path, run, command, case):
    """sequence.json that is a list, not JSON, or lacks a field or has a bad one: every
    command that reads it says which file and which field, exit 2, nothing written."""
    change, named = BAD_META[case]
    meta_path = run / META_FILE
    if isinstance(change, str):
        meta_path.write_text(change)
    else:
        meta = json.loads(meta_path.read_text())
        change(meta)
        meta_path.write_text(json.dumps(meta))
    before = snapshot(run)
    r = run_cli(tmp_path, run, "--resume") if command == "resume" else cli(*COMMANDS[command](run))
    assert_refused(r, META_FILE, named)
    assert_untouched(before, snapshot(run))


# --------------------------------------------------------------------- 3. resume checks its settings
def edit_meta(out: Path, change) -> None:
    meta = json.loads((out / META_FILE).read_text())
    change(meta)
    (out / META_FILE).write_text(json.dumps(meta))


@pytest.mark.parametrize("change, named", [
    (lambda m: m.update(fps=10), "fps"),
    (lambda m: m.update(fps=40.0), "fps"),
    (lambda m: m["scene"]["output"].update(fps=10), "scene.output"),
    (lambda m: m["scene"].update(gravity=[0.0, -1.0, 0.0]), "scene.gravity"),
    (lambda m: m.update(particle_radius=0.02), "particle_radius"),
    (lambda m: m.pop("settings"), "no record of the settings"),
])
def test_resume_refuses_edited_metadata(tmp_path, run, change, named):
    """Resume continues only with the settings the run was started with: an edited
    sequence.json (fps that would give a negative dt, gravity, radius, the record itself)
    is refused naming what changed."""
    edit_meta(run, change)
    before = snapshot(run)
    r = run_cli(tmp_path, run, "--resume")
    assert_refused(r, META_FILE, named, "--force")
    assert_untouched(before, snapshot(run))


def test_resume_accepts_an_edited_end_time(tmp_path, run):
    """output.end_time is the one setting a resumed run may change."""
    edit_meta(run, lambda m: m["scene"]["output"].update(end_time=9.0))
    assert run_cli(tmp_path, run, "--resume").exit_code == 0


def rewrite_checkpoint(path: Path, **changes) -> None:
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data.update(changes)
    np.savez(path, **data)


@pytest.mark.parametrize("changes, named", [
    ({"__time": np.float64(0.44)}, "time"),
    ({"__frame": np.int64(3)}, "holds frame 3"),
    ({"__settings": np.str_("0123456789abcdef")}, "other settings"),
])
def test_resume_refuses_an_edited_checkpoint(tmp_path, run, changes, named):
    """A checkpoint whose time, frame or settings hash is not its own is refused by name."""
    rewrite_checkpoint(run / "checkpoints" / "state_00009.npz", **changes)
    before = snapshot(run)
    r = run_cli(tmp_path, run, "--resume")
    assert_refused(r, "checkpoint 9", named)
    assert_untouched(before, snapshot(run))


def test_resume_refuses_another_runs_checkpoint(tmp_path, run, ballistic):  # noqa: F811
    """A checkpoint copied from a run of another scene is refused."""
    other = tmp_path / "other"
    simulation.simulate(small_scene(end_time=0.5).model_copy(update={"gravity": (0.0, -1.0, 0.0)}),
                        other, device="cpu")
    (run / "checkpoints" / "state_00009.npz").write_bytes((other / "checkpoints" / "state_00009.npz").read_bytes())
    before = snapshot(run)
    assert_refused(run_cli(tmp_path, run, "--resume"), "checkpoint 9", "other settings")
    assert_untouched(before, snapshot(run))


@pytest.mark.parametrize("damage", ["delete", "truncate", "garbage"])
@pytest.mark.parametrize("frame", [4, 7, 10])
def test_resume_rewrites_a_missing_middle_frame_bitwise(tmp_path, run, ballistic, damage, frame):  # noqa: F811
    """A deleted or damaged frame is written again from the checkpoint before it, and the
    run continues bitwise as it first ran; it is never reported complete."""
    full = tmp_path / "full"
    simulation.simulate(small_scene(end_time=0.5), full, device="cpu")
    p = run / "frames" / f"frame_{frame:05d}.npz"
    {"delete": p.unlink, "truncate": lambda: p.write_bytes(p.read_bytes()[:50]),
     "garbage": lambda: p.write_bytes(b"x" * 300)}[damage]()
    s = simulation.simulate(small_scene(end_time=0.5), run, device="cpu", resume=True)
    assert s.steps > 0 and s.resumed_from_frame == (frame - 1) // 3 * 3
    a, b = read_sequence(full), read_sequence(run)
    assert len(a) == len(b) == 11
    for i in range(len(a)):
        assert a[i].time == b[i].time
        np.testing.assert_array_equal(a[i].position, b[i].position)
        np.testing.assert_array_equal(a[i].velocity, b[i].velocity)


def test_resume_refuses_when_no_checkpoint_precedes_the_gap(tmp_path, run):
    """Frame 0 missing: no checkpoint can write it again, so resume refuses naming it."""
    (run / "frames" / "frame_00000.npz").unlink()
    before = snapshot(run)
    assert_refused(run_cli(tmp_path, run, "--resume"), "frame 0", "missing", "--force")
    assert_untouched(before, snapshot(run))


# --------------------------------------------------------------------- 4. stale temporaries
STALE = ["frames/.tmp-99999-frame_00003.npz", "checkpoints/.tmp-4242-state_00006.npz",
         ".tmp-77-sequence.json", ".tmp-77-summary.json", f".tmp-1-{MANIFEST}"]
NOT_OURS = ["frames/.tmp-abc-frame_00003.npz", "frames/.tmp-1-frame_00003.npz.bak", "frames/tmp-1-frame_00003.npz",
            ".tmp-1-notes.txt", "frames/.tmp-1-mine.npz", "checkpoints/.tmp-2-frame_00001.npz"]


@pytest.mark.parametrize("how", ["resume", "force"])
def test_stale_temporaries_cleaned_and_look_alikes_kept(tmp_path, run, how):
    """The temporaries a killed run left (exactly the atomic writer's names) go on the next
    run or resume; files that only look like them stay byte for byte."""
    for name in STALE + NOT_OURS:
        (run / name).write_bytes(os.urandom(32))
    before = {k: v for k, v in snapshot(run).items() if k in NOT_OURS}
    r = run_cli(tmp_path, run, f"--{how}", end_time=0.6)
    assert r.exit_code == 0, r.output
    assert not [n for n in STALE if (run / n).exists()]
    assert {k: v for k, v in snapshot(run).items() if k in NOT_OURS} == before


# --------------------------------------------------------------------- 5. info checks the frames
def write_npz(path: Path, **arrays) -> None:
    with open(path, "wb") as f:
        np.savez(f, **arrays)


FRAME_DAMAGE = {
    "missing": (lambda p: p.unlink(), "missing"),
    "truncated": (lambda p: p.write_bytes(p.read_bytes()[:40]), "not a readable archive"),
    "no position": (lambda p: write_npz(p, time=np.float64(0.15)), "no time or position"),
    "flat position": (lambda p: write_npz(p, time=np.float64(0.15), position=np.zeros((50, 2), np.float32)),
                      "'position' has shape (50, 2)"),
    "short velocity": (lambda p: write_npz(p, time=np.float64(0.15), position=np.zeros((50, 3), np.float32),
                                           velocity=np.zeros((49, 3), np.float32)), "'velocity' has shape (49, 3)"),
    "time an array": (lambda p: write_npz(p, time=np.zeros(3), position=np.zeros((50, 3), np.float32)),
                      "'time' has shape (3,)"),
}


@pytest.mark.parametrize("as_json", [False, True])
@pytest.mark.parametrize("case", list(FRAME_DAMAGE))
def test_info_names_missing_and_damaged_frames(run, case, as_json):
    """`info` checks every frame it reports: a missing or damaged one is named with what is
    wrong, exit 2, the folder unchanged."""
    damage, named = FRAME_DAMAGE[case]
    damage(run / "frames" / "frame_00003.npz")
    before = snapshot(run)
    r = cli("info", run, *(["--json"] if as_json else []))
    assert_refused(r, "frame 3", named, "1 of 11 frames")
    assert_untouched(before, snapshot(run))


def test_info_warns_of_stray_files_and_passes_a_whole_run(run):
    """A whole run: exit 0, no warning. A file in frames/ that is no frame: named in a
    warning (the frames are whole, so exit 0)."""
    r = cli("info", run)
    assert r.exit_code == 0 and "warning" not in r.output, r.output
    (run / "frames" / "notes.txt").write_text("mine")
    r = cli("info", run, "--json")
    assert r.exit_code == 0 and "notes.txt" in r.output and "warning" in r.output, r.output
