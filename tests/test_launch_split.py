"""embrun.launch gather contracts: a split launch runs every thread exactly once and gives
bitwise the outputs of one launch, whatever the thread count, chunking or tuner choice,
on the native worker threads (embrun.launch.native_pool) and on the Python ones."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
import warp as wp

from embrun import backend, launch
from embrun.grid.mac import Grid
from embrun.launch import native_pool, settings
from embrun.launch import split as splitting

backend.init()


@wp.kernel
def _visit(start: int, visits: wp.array(dtype=wp.int32), tid: wp.array(dtype=wp.int32)):
    i = wp.tid() + start
    visits[i] = visits[i] + 1  # a gather kernel: each thread writes only its own entry
    tid[i] = i


@wp.kernel
def _wave(start: int, x: wp.array(dtype=float), scale: float, y: wp.array(dtype=wp.vec3)):
    i = wp.tid() + start
    s = x[i] * scale
    y[i] = wp.vec3(wp.sin(s), wp.exp(-s * s), float(i) / (1.0 + s * s))


@wp.kernel
def _cells_of(start: int, x: wp.array(dtype=float), g: Grid, shift: wp.vec3i, scale: float, y: wp.array(dtype=wp.vec3)):
    i = wp.tid() + start
    p = wp.vec3(x[i], x[i] * scale, float(shift[i % 3]))
    y[i] = wp.cw_mul(p - g.origin, wp.vec3(float(g.dims[0]), float(g.dims[1]), float(g.dims[2]))) * g.h


@pytest.fixture(autouse=True, params=["native", "native-recorded", "python"])
def splitter(request, monkeypatch):
    """Every test on both ways of splitting (the native pool where it is available), the
    native one with the arguments packed by embrun.launch.packing and by wp.launch."""
    if request.param.startswith("native") and native_pool.get(launch.cpu_spin_us()) is None:
        pytest.skip("no native pool on this platform")
    if request.param == "native-recorded":
        monkeypatch.setattr(settings, "DIRECT_LAUNCH", False)
    if request.param == "python":
        monkeypatch.setattr(native_pool, "get", lambda spin_us: None)
    threads = launch.cpu_threads()
    yield request.param
    launch.set_cpu_threads(threads)


def _visits(n: int, split: bool | None) -> tuple[np.ndarray, np.ndarray]:
    visits = wp.zeros(n, dtype=wp.int32, device="cpu")
    tid = wp.full(n, -1, dtype=wp.int32, device="cpu")
    launch.launch(_visit, n, [visits, tid], "cpu", gather=True, split=split)
    return visits.numpy(), tid.numpy()


def _wave_out(x: wp.array, split: bool | None) -> np.ndarray:
    y = wp.zeros(len(x), dtype=wp.vec3, device="cpu")
    launch.launch(_wave, len(x), [x, 0.37, y], "cpu", gather=True, split=split)
    return y.numpy()


@wp.kernel
def _no_start(count: int, out: wp.array(dtype=wp.int32)):
    out[wp.tid()] = count


def test_gather_launches_need_a_start_parameter():
    """gather=True on a kernel without ``start: int`` first would split it on another
    parameter: refused, naming the convention."""
    out = wp.zeros(10, dtype=wp.int32, device="cpu")
    with pytest.raises(TypeError, match="'start: int'"):
        launch.launch(_no_start, 10, [out], "cpu", gather=True)


def test_split_options_are_for_gather_launches():
    visits = wp.zeros(10, dtype=wp.int32, device="cpu")
    with pytest.raises(TypeError, match="gather=True"):
        launch.launch(_visit, 10, [0, visits, visits], "cpu", split=True)


@pytest.mark.parametrize("threads", [2, 3])
@pytest.mark.parametrize("n", [1, 2, 7, 255, 256, 257, 1000, 4097, 65537])
def test_split_runs_every_thread_once(monkeypatch, threads, n):
    """Small chunks (MIN_CHUNK 4) so that tiny and odd ranges are cut into many chunks,
    the last one short: each index is visited once and sees its own tid."""
    launch.set_cpu_threads(threads)
    monkeypatch.setattr(splitting, "MIN_CHUNK", 4)
    visits, tid = _visits(n, split=True)
    np.testing.assert_array_equal(visits, np.ones(n, dtype=np.int32))
    np.testing.assert_array_equal(tid, np.arange(n, dtype=np.int32))


def test_range_smaller_than_a_chunk_is_one_launch():
    visits, tid = _visits(splitting.MIN_CHUNK - 1, split=True)
    assert visits.min() == visits.max() == 1
    np.testing.assert_array_equal(tid, np.arange(splitting.MIN_CHUNK - 1))


def test_split_single_and_tuned_are_bitwise_equal():
    """The tuner's first launches alternate both ways, later ones take the chosen way or
    explore the other: every output equals the single launch's."""
    launch.set_cpu_threads(2)
    n = 50_001
    x = wp.array(np.linspace(-3.0, 3.0, n, dtype=np.float32), device="cpu")
    reference = _wave_out(x, split=False)
    assert np.array_equal(_wave_out(x, split=True), reference)
    for _ in range(40):
        assert np.array_equal(_wave_out(x, split=None), reference)


def test_one_thread_never_splits(monkeypatch):
    launch.set_cpu_threads(1)

    def no_split(*args):
        raise AssertionError("a split launch with one CPU thread")

    monkeypatch.setattr(splitting, "launch_split", no_split)
    for split in (True, None):
        visits, tid = _visits(10_000, split=split)
        assert visits.min() == visits.max() == 1
        np.testing.assert_array_equal(tid, np.arange(10_000))


def test_first_launch_of_a_key_runs_single(monkeypatch):
    """The first launch of a kernel and size may compile: it must not run in chunks."""
    launch.set_cpu_threads(2)  # also resets the tuner
    calls = []
    monkeypatch.setattr(splitting, "launch_split", lambda *a: calls.append("split"))
    visits, _ = _visits(100_000, split=None)
    assert calls == [] and visits.min() == visits.max() == 1


def test_concurrent_callers_get_correct_outputs():
    """Two Python threads launching at once: one of them runs its launch unsplit."""
    launch.set_cpu_threads(2)
    errors = []

    def caller():
        try:
            for _ in range(20):
                visits, tid = _visits(20_000, split=True)
                assert visits.min() == visits.max() == 1
                assert np.array_equal(tid, np.arange(20_000))
        except BaseException as e:  # reported by the main thread
            errors.append(e)

    threads = [threading.Thread(target=caller) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []


def test_native_pool_is_built_on_linux_x86_64(splitter):
    """Where it is meant to work, the pool builds (a silent fallback would cost 15-20 % of
    a step on 2 cores)."""
    if splitter == "python" or not native_pool.available():
        pytest.skip("the native pool is for Linux on x86-64")
    assert native_pool.get(launch.cpu_spin_us()) is not None


def test_native_pool_runs_kernels_with_struct_and_vector_arguments(splitter):
    """A kernel of the solvers (its Grid struct, vec3i and float arguments) split in many
    uneven chunks equals its single launch."""
    from embrun.grid.mac import MACGrid

    launch.set_cpu_threads(3)
    grid = MACGrid((0.0, 0.0, 0.0), 0.1, (13, 7, 5), True, "cpu")
    n = 20_011
    x = wp.array(np.linspace(-3.0, 3.0, n, dtype=np.float32), device="cpu")
    out = {}
    for split in (False, True):
        y = wp.zeros(n, dtype=wp.vec3, device="cpu")
        launch.launch(_cells_of, n, [x, grid.info, wp.vec3i(1, 2, 3), 0.25, y], "cpu", gather=True, split=split)
        out[split] = y.numpy()
    assert np.array_equal(out[True], out[False]) and np.abs(out[False]).sum() > 0


def test_split_launches_work_in_a_forked_child(splitter):
    """A child forked from a process whose pool has run has none of its threads: its own
    split launches must still finish and be right."""
    launch.set_cpu_threads(2)
    _visits(20_000, split=True)  # the parent's pool (or workers) running
    pid = os.fork()
    if pid == 0:  # the child: exit 0 only with correct outputs
        code = 1
        try:
            visits, tid = _visits(20_000, split=True)
            code = 0 if visits.min() == visits.max() == 1 and np.array_equal(tid, np.arange(20_000)) else 3
        finally:
            os._exit(code)
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            assert os.waitstatus_to_exitcode(status) == 0
            return
        time.sleep(0.05)
    os.kill(pid, 9)
    os.waitpid(pid, 0)
    raise AssertionError("a split launch in the forked child did not finish in 60 s")


_SLEEPY_CHILD = """
import numpy as np, warp as wp
from embrun import launch
from embrun.launch import native_pool
from tests.test_launch_split import _visits
launch.set_cpu_threads(3)
assert native_pool.get(launch.cpu_spin_us()) is not None
for _ in range(200):  # the workers sleep between launches: every launch wakes them
    visits, tid = _visits(30_000, split=True)
    assert visits.min() == visits.max() == 1 and np.array_equal(tid, np.arange(30_000))
print("ok")
"""


def test_native_workers_that_never_spin_still_finish_every_launch(splitter):
    """EMBRUN_SPIN_US=0: the workers sleep at once after each launch and are woken by the
    next (the futex path), in a fresh process (the pool's spin time is set when it starts)."""
    import subprocess
    import sys

    if splitter == "python" or not native_pool.available():
        pytest.skip("the native pool is for Linux on x86-64")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, EMBRUN_SPIN_US="0")
    done = subprocess.run([sys.executable, "-c", _SLEEPY_CHILD], cwd=root, env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]
