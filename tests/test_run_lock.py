"""One writer per run folder: run, resume and the post-processes that write into a run hold
an exclusive lock (embrun.io.lock). A second writer gets exit 2 and a message naming the
holder (pid, host, since when) and changes nothing; a lock whose holder died is taken over;
a post-process that writes elsewhere only reads the run and is not held up."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from folder_snapshot import assert_untouched, snapshot
from typer.testing import CliRunner

from embrun import read_sequence
from embrun.cli import app
from embrun.io import lock as lock_mod
from embrun.io.lock import LOCK_FILE, RunLockedError, run_lock

runner = CliRunner()

SCENE = {
    "name": "locked",
    "domain": {"min": [0, 0, 0], "max": [1, 1, 1]},
    "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.3, 0.3, 0.3]}],
    "solver": {"type": "dfsph", "particle_radius": 0.05},
    "output": {"end_time": 0.1, "checkpoint_every": 1},
}

HOLD = """
import sys
from embrun.io.lock import run_lock
with run_lock(sys.argv[1], "embrun run"):
    print("held", flush=True)
    sys.stdin.read()
"""


def cli(*args: str):
    return runner.invoke(app, [*args])


def write_scene(folder: Path, **changes) -> Path:
    path = folder / f"{changes.get('name', 'scene')}.json"
    path.write_text(json.dumps({**SCENE, **changes}))
    return path


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A complete tiny run (4 frames, a checkpoint each)."""
    base = tmp_path_factory.mktemp("lock")
    out = base / "run"
    r = cli("run", str(write_scene(base)), "-o", str(out), "--device", "cpu", "--no-progress")
    assert r.exit_code == 0, r.output
    return out


@pytest.fixture
def run_copy(finished_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    return out


class Holder:
    """Another process that holds a folder's lock until stopped."""

    def __init__(self, folder: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout.readline().strip() == "held"

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def held_run(finished_run, tmp_path_factory):
    """A copy of the finished run (with a file of the user's) whose lock another process holds."""
    out = tmp_path_factory.mktemp("held") / "run"
    shutil.copytree(finished_run, out)
    (out / "frames" / "my_notes.txt").write_text("the user's")
    h = Holder(out)
    yield out, h
    h.stop()


def assert_refused_by(result, holder: Holder, folder: Path) -> None:
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and isinstance(result.exception, SystemExit)
    message = " ".join(result.output.split())
    assert f"pid {holder.proc.pid} on host {socket.gethostname()}" in message, message
    assert "since 20" in message and "is in use" in message and folder.name in message


SECOND_WRITERS = {
    "run": lambda scene, out: ("run", str(scene), "-o", str(out), "--no-progress", "--device", "cpu"),
    "run --force": lambda scene, out: ("run", str(scene), "-o", str(out), "--no-progress", "--device", "cpu",
                                       "--force"),
    "run --resume": lambda scene, out: ("run", str(scene), "-o", str(out), "--no-progress", "--device", "cpu",
                                        "--resume", "--end-time", "0.2"),
    "surface": lambda scene, out: ("surface", str(out)),
    "export": lambda scene, out: ("export", str(out), "-f", "ply"),
    "export into the run": lambda scene, out: ("export", str(out), "-f", "vtk", "-o", str(out / "mine")),
    "render": lambda scene, out: ("render", str(out), "--width", "64", "--height", "48"),
    "demo": lambda scene, out: ("demo", "-o", str(out), "--device", "cpu"),
}


@pytest.mark.parametrize("writer", sorted(SECOND_WRITERS))
def test_a_second_writer_is_refused_and_changes_nothing(held_run, tmp_path, writer):
    out, holder = held_run
    scene = write_scene(tmp_path, name="other")
    before = snapshot(out), snapshot(tmp_path)
    result = cli(*SECOND_WRITERS[writer](scene, out))
    assert_refused_by(result, holder, out)
    assert_untouched(before[0], snapshot(out))
    assert_untouched(before[1], snapshot(tmp_path))


def test_a_post_process_writing_elsewhere_only_reads_the_run(held_run, tmp_path):
    out, _ = held_run
    before = snapshot(out)
    result = cli("export", str(out), "-f", "ply", "-o", str(tmp_path / "elsewhere"))
    assert result.exit_code == 0, result.output
    assert len(list((tmp_path / "elsewhere").glob("*.ply"))) == 4
    assert_untouched(before, snapshot(out))


def _default_interrupt() -> None:
    # A shell starts background jobs with SIGINT ignored, and an ignored signal stays ignored
    # across exec: the child would then never see the test's interrupt.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _embrun(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "from embrun.cli import app; app()", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=_default_interrupt)


def _wait_for_lock(folder: Path, pid: int, proc: subprocess.Popen, timeout: float = 300.0) -> None:
    """Until ``proc`` holds the folder's lock and has written its first frame (an interrupt
    before that frame would leave an empty Sequence, on a loaded machine)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        assert proc.poll() is None, proc.stdout.read()
        try:
            if (json.loads((folder / LOCK_FILE).read_text()).get("pid") == pid
                    and any((folder / "frames").glob("frame_*.npz"))):
                return
        except (FileNotFoundError, ValueError):
            pass
        time.sleep(0.05)
    raise AssertionError(f"{folder} was not locked by pid {pid} within {timeout} s")


def test_two_runs_into_one_folder_exactly_one_proceeds(tmp_path):
    """A long run in another process holds the folder; a second run (another scene) is refused;
    the folder holds the first run's frames only, and the lock goes with the first run."""
    out = tmp_path / "run"
    # a run far longer than the test: it is interrupted below
    first = _embrun("run", str(write_scene(tmp_path, name="first", output={"end_time": 3600.0})), "-o", str(out),
                    "--device", "cpu", "--no-progress")
    try:
        _wait_for_lock(out, first.pid, first)
        second = cli("run", str(write_scene(tmp_path, name="second")), "-o", str(out), "--no-progress",
                     "--device", "cpu")
        assert second.exit_code == 2, second.output
        assert f"pid {first.pid}" in " ".join(second.output.split())
        assert json.loads((out / LOCK_FILE).read_text())["command"] == "embrun run"
    finally:
        first.send_signal(signal.SIGINT)
        first.wait(timeout=60)
    assert first.returncode == 130, first.stdout.read()
    assert not (out / LOCK_FILE).exists()
    seq = read_sequence(out)
    assert seq.meta["scene"]["name"] == "first" and len(seq) >= 1


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.mark.parametrize("how", ["killed holder", "dead pid in the file"])
def test_a_stale_lock_is_taken_over(run_copy, tmp_path, how):
    if how == "killed holder":
        h = Holder(run_copy)
        h.proc.kill()
        h.proc.wait()
    else:
        info = {"pid": _dead_pid(), "host": socket.gethostname(), "command": "embrun run", "since": "earlier"}
        (run_copy / LOCK_FILE).write_text(json.dumps(info))
    result = cli("run", str(write_scene(tmp_path)), "-o", str(run_copy), "--no-progress", "--device", "cpu",
                 "--resume", "--end-time", "0.2")
    assert result.exit_code == 0, result.output
    assert len(read_sequence(run_copy)) == 7 and not (run_copy / LOCK_FILE).exists()


def test_without_flock_the_recorded_holder_decides(tmp_path, monkeypatch):
    """Where the file system has no flock: a live holder on this host or any holder on another
    host refuses; a dead pid on this host is taken over."""
    monkeypatch.setattr(lock_mod, "fcntl", None)
    folder = tmp_path / "run"
    folder.mkdir()
    lock = folder / LOCK_FILE
    for info, refused in (({"pid": os.getppid(), "host": socket.gethostname()}, True),
                          ({"pid": 1, "host": "elsewhere"}, True),
                          ({"pid": _dead_pid(), "host": socket.gethostname()}, False)):
        lock.write_text(json.dumps(info))
        if refused:
            with pytest.raises(RunLockedError, match=f"pid {info['pid']} on host {info['host']}"):
                with run_lock(folder):
                    pass
        else:
            with run_lock(folder):
                assert json.loads(lock.read_text())["pid"] == os.getpid()
            assert not lock.exists()


def test_the_lock_is_reentrant_and_leaves_no_trace(tmp_path):
    """Nested holds in one process; a refused run leaves none of the folders the lock made."""
    folder = tmp_path / "a" / "b" / "run"
    with run_lock(folder), run_lock(folder):
        assert (folder / LOCK_FILE).is_file()
    assert not (tmp_path / "a").exists()
    bad = write_scene(tmp_path, fluids=[])
    result = cli("run", str(bad), "-o", str(folder), "--no-progress")
    assert result.exit_code == 2 and not (tmp_path / "a").exists()


@pytest.mark.parametrize("kind", ["file", "dangling link"])
def test_an_output_that_cannot_be_a_folder_is_refused(tmp_path, kind):
    out = tmp_path / "out_here"
    if kind == "file":
        out.write_text("not a folder")
    else:
        out.symlink_to(tmp_path / "gone")
    scene = write_scene(tmp_path)
    before = snapshot(tmp_path)
    result = cli("run", str(scene), "-o", str(out), "--no-progress")
    assert result.exit_code == 2 and "Traceback" not in result.output
    message = " ".join(result.output.split())
    assert "out_here" in message and ("is a file, not a folder" in message or "which does not exist" in message)
    assert_untouched(before, snapshot(tmp_path))


def test_a_foreign_file_of_the_lock_name_is_kept(tmp_path):
    """A file named like the lock that embrun did not write is neither used nor removed."""
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / LOCK_FILE).write_text("my own notes")
    before = snapshot(tmp_path)
    with pytest.raises(RunLockedError, match="is not an embrun lock file"):
        with run_lock(folder):
            pass
    assert_untouched(before, snapshot(tmp_path))


def test_the_python_api_holds_the_lock_too(held_run, tmp_path):
    """simulate() into a folder another process holds raises RunLockedError (a SequenceError)."""
    from embrun import simulate
    from embrun.scene import scene_from_dict

    out, holder = held_run
    before = snapshot(out)
    with pytest.raises(RunLockedError, match=f"pid {holder.proc.pid}"):
        simulate(scene_from_dict(SCENE), out, device="cpu", force=True)
    assert_untouched(before, snapshot(out))
