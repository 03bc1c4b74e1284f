"""embrun.launch.warp_internals contracts: this Warp passes the check of the internals the
CPU launch machinery relies on; a Warp outside the checked versions, or one with an
internal missing or behaving differently (simulated here), gives one WarpInternalsWarning,
and from then on every launch goes through wp.launch, unsplit and unpacked, with bitwise
the outputs of wp.launch."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import warp as wp

from embrun import backend, launch
from embrun.launch import native_pool, packing, python_pool, warp_internals
from embrun.launch import split as splitting
from embrun.launch.warp_internals import WarpInternalsWarning

backend.init()


@wp.kernel
def _scaled(start: int, x: wp.array(dtype=float), scale: float, y: wp.array(dtype=wp.vec3)):
    i = wp.tid() + start
    y[i] = wp.vec3(x[i] * scale, wp.cos(x[i]), float(i))


@wp.kernel
def _histogram(x: wp.array(dtype=float), bins: wp.array(dtype=wp.int32)):
    i = wp.tid()
    wp.atomic_add(bins, wp.clamp(int((x[i] + 3.0) * 2.0), 0, 11), 1)  # atomics: launched whole


@pytest.fixture
def unchecked(monkeypatch):
    """The check not yet run (the verdict of this process is restored afterwards)."""
    monkeypatch.setattr(warp_internals, "_state", warp_internals._UNCHECKED)
    threads = launch.cpu_threads()
    yield monkeypatch
    launch.set_cpu_threads(threads)


def test_this_warp_passes_the_check(unchecked):
    with warnings.catch_warnings():
        warnings.simplefilter("error", WarpInternalsWarning)
        assert warp_internals.get() is not None


def test_the_check_records_nothing_on_an_active_tape(unchecked):
    """The first launch may come under a wp.Tape: the probe's launches stay off it."""
    tape = wp.Tape()
    with tape:
        assert warp_internals.get() is not None
    assert tape.launches == []


def _ignore_ctype(self, index, value, adjoint=False):
    """A setter that no longer sets (a behaviour change no attribute check would see)."""


CHANGES = {
    "untested-version": lambda mp: mp.setattr(warp_internals, "WARP_VERSIONS", ((1, 0), (1, 1))),
    "missing-internal": lambda mp: mp.delattr(wp.Launch, "set_param_at_index_from_ctype"),
    "changed-behaviour": lambda mp: mp.setattr(wp.Launch, "set_param_at_index_from_ctype", _ignore_ctype),
}
REASONS = {
    "untested-version": "checked with Warp >=1.0,<1.1",
    "missing-internal": "wp.Launch has no set_param_at_index_from_ctype",
    "changed-behaviour": "differs from one wp.launch",
}


@pytest.mark.parametrize("change", CHANGES)
def test_changed_internals_fall_back_to_wp_launch(unchecked, change):
    n = 20_000
    x = wp.array(np.linspace(-3.0, 3.0, n, dtype=np.float32), device="cpu")
    y_ref = wp.zeros(n, dtype=wp.vec3, device="cpu")
    wp.launch(_scaled, dim=n, inputs=[0, x, 0.37, y_ref], device="cpu")
    bins_ref = wp.zeros(12, dtype=wp.int32, device="cpu")
    wp.launch(_histogram, dim=n, inputs=[x, bins_ref], device="cpu")

    CHANGES[change](unchecked)
    launch.set_cpu_threads(2)

    def not_taken(*args, **kwargs):
        raise AssertionError("the launch machinery ran a kernel after its check failed")

    for module, name in ((splitting, "launch_split"), (python_pool, "run"), (native_pool, "get")):
        unchecked.setattr(module, name, not_taken)
    pack = packing.pack

    def pack_nothing(*args):
        if pack(*args) is not None:
            raise AssertionError("arguments packed directly after the check failed")

    unchecked.setattr(packing, "pack", pack_nothing)
    with pytest.warns(WarpInternalsWarning) as caught:
        for split in (True, None, None, None, None):
            y = wp.zeros(n, dtype=wp.vec3, device="cpu")
            launch.launch(_scaled, n, [x, 0.37, y], "cpu", gather=True, split=split)
            assert np.array_equal(y.numpy(), y_ref.numpy())
        bins = wp.zeros(12, dtype=wp.int32, device="cpu")
        launch.launch(_histogram, n, [x, bins], "cpu")
        assert np.array_equal(bins.numpy(), bins_ref.numpy())
    ours = [w for w in caught if issubclass(w.category, WarpInternalsWarning)]
    assert len(ours) == 1 and REASONS[change] in str(ours[0].message) and "wp.launch" in str(ours[0].message)
