"""embrun.launch.packing contracts: the argument struct it packs is byte for byte the one
wp.launch packs, its launches give bitwise wp.launch's outputs, and whatever it does not
plainly support goes to wp.launch (which converts it or raises its own error)."""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np
import pytest
import warp as wp

from embrun import backend, launch
from embrun.grid.mac import Grid
from embrun.launch import packing, settings

backend.init()


@wp.struct
class _Pair:
    a: float
    b: wp.vec3i


@wp.kernel
def _every_kind(
    start: int,
    x: wp.array(dtype=float),
    v: wp.array(dtype=wp.vec3),
    m: wp.array(dtype=wp.mat33),
    flags: wp.array(dtype=wp.int8),
    table: wp.array2d(dtype=float),
    g: Grid,
    pair: _Pair,
    shift: wp.vec3i,
    rot: wp.mat33,
    scale: float,
    wide: wp.float64,
    count: int,
    out: wp.array(dtype=float),
):
    i = wp.tid() + start
    p = rot * v[i] + m[i] * wp.vec3(float(shift[0]), pair.a, float(pair.b[2]))
    s = x[i] * scale + float(wide) + float(count) + float(flags[i]) + table[i % 2, 1]
    out[i] = s + wp.length(p - g.origin) * g.h + float(g.dims[i % 3])


def _inputs(n: int = 37):
    rng = np.random.default_rng(3)
    g = Grid()
    g.origin = wp.vec3(0.1, -0.2, 0.3)
    g.h = 0.05
    g.dims = wp.vec3i(4, 5, 6)
    g.walls = 1
    pair = _Pair()
    pair.a = 2.5
    pair.b = wp.vec3i(1, 2, 3)
    arr = lambda a, dt: wp.array(a, dtype=dt, device="cpu")  # noqa: E731
    return [
        0,
        arr(rng.random(n).astype(np.float32), float),
        arr(rng.random((n, 3)).astype(np.float32), wp.vec3),
        arr(rng.random((n, 3, 3)).astype(np.float32), wp.mat33),
        arr(rng.integers(-3, 3, n).astype(np.int8), wp.int8),
        arr(rng.random((2, 2)).astype(np.float32), float),
        g,
        pair,
        wp.vec3i(7, 8, 9),
        wp.mat33(*rng.random(9).astype(np.float32)),
        0.75,
        1.25,
        5,
        wp.zeros(n, dtype=float, device="cpu"),
    ]


def _warp_struct_bytes(kernel, n: int, inputs: list) -> bytes:
    """The argument struct as Warp's own CPU invoke builds it from a recorded launch."""
    launch = wp.launch(kernel, dim=n, inputs=inputs, device="cpu", record_cmd=True)
    params = launch.params
    fields = [(a.label, type(params[1 + i])) for i, a in enumerate(kernel.adj.args)]
    struct = type("WarpArgs", (ctypes.Structure,), {"_fields_": fields})()
    for (name, _), value in zip(fields, params[1:], strict=True):
        setattr(struct, name, value)
    return bytes(struct)


def test_packed_arguments_are_warps_bytes():
    inputs = _inputs()
    packed = packing.pack(_every_kind, 37, inputs)
    assert packed is not None
    assert bytes(packed.args) == _warp_struct_bytes(_every_kind, 37, inputs)
    assert packed.bounds.size == 37 and packed.bounds.shape[0] == 37
    assert packed.start_offset == 0


def test_a_recorded_launch_packs_to_the_same_bytes():
    """What Warp packed (the path for arguments packing leaves to wp.launch) becomes the
    same struct, bounds and start offset for the native workers."""
    inputs = _inputs()
    direct = packing.pack(_every_kind, 37, inputs)
    recorded = packing.from_recorded(wp.launch(_every_kind, dim=37, inputs=inputs, device="cpu", record_cmd=True))
    assert recorded is not None
    assert bytes(recorded.args) == bytes(direct.args)
    assert bytes(recorded.bounds) == bytes(direct.bounds)
    assert recorded.start_offset == direct.start_offset == 0


def test_numbers_are_converted_as_warp_converts_them():
    inputs = _inputs()
    inputs[10], inputs[11], inputs[12] = np.float32(0.75), 2, True  # float, float64 and int parameters
    packed = packing.pack(_every_kind, 37, inputs)
    assert packed is not None
    assert bytes(packed.args) == _warp_struct_bytes(_every_kind, 37, inputs)


def test_direct_launch_gives_bitwise_the_outputs_of_wp_launch():
    inputs = _inputs()
    ref = wp.zeros(37, dtype=float, device="cpu")
    wp.launch(_every_kind, dim=37, inputs=[*inputs[:-1], ref], device="cpu")
    launch.launch(_every_kind, 37, inputs, "cpu")
    np.testing.assert_array_equal(inputs[-1].numpy(), ref.numpy())
    assert np.all(ref.numpy() != 0.0)  # the kernel wrote every entry


def test_split_launches_of_packed_arguments_match_one_launch():
    n = 5000
    inputs = _inputs(n)
    launch.set_cpu_threads(2)
    ref = wp.zeros(n, dtype=float, device="cpu")
    wp.launch(_every_kind, dim=n, inputs=[*inputs[:-1], ref], device="cpu")
    launch.launch(_every_kind, n, inputs[1:], "cpu", gather=True, split=True)
    np.testing.assert_array_equal(inputs[-1].numpy(), ref.numpy())


def _replace(index: int, value):
    inputs = _inputs()
    inputs[index] = value
    return inputs


@pytest.mark.parametrize(
    "inputs",
    [
        _replace(1, wp.zeros(37, dtype=wp.float64, device="cpu")),  # wrong dtype
        _replace(5, wp.zeros(74, dtype=float, device="cpu")),  # 1-D for a 2-D parameter
        _replace(12, 5.0),  # a float for an int
        _replace(8, (7, 8, 9)),  # a tuple for a vec3i (wp.launch converts it)
        _replace(6, _Pair()),  # another struct type
        _replace(1, np.zeros(37, dtype=np.float32)),  # a NumPy array (wp.launch converts it)
    ],
    ids=["dtype", "ndim", "float-for-int", "tuple-for-vector", "struct-type", "numpy-array"],
)
def test_what_is_not_plainly_valid_is_left_to_wp_launch(inputs):
    assert packing.pack(_every_kind, 37, inputs) is None


def test_wp_launch_errors_still_reach_the_caller():
    with pytest.raises(RuntimeError, match="dtype"):
        launch.launch(_every_kind, 37, _replace(1, wp.zeros(37, dtype=wp.float64, device="cpu")), "cpu")
    with pytest.raises(RuntimeError):
        launch.launch(_every_kind, 37, _replace(12, 5.0), "cpu")


def test_conversions_wp_launch_makes_still_work():
    inputs = _replace(8, (7, 8, 9))
    ref = wp.zeros(37, dtype=float, device="cpu")
    wp.launch(_every_kind, dim=37, inputs=[*_inputs()[:-1], ref], device="cpu")
    launch.launch(_every_kind, 37, inputs, "cpu")
    np.testing.assert_array_equal(inputs[-1].numpy(), ref.numpy())


@wp.kernel
def _generic(start: int, x: wp.array(dtype=Any), y: wp.array(dtype=Any)):
    i = wp.tid() + start
    y[i] = x[i] + x[i]


def test_generic_kernels_launch_through_wp_launch():
    x = wp.array(np.arange(5, dtype=np.float32), device="cpu")
    y = wp.zeros(5, dtype=float, device="cpu")
    assert packing.pack(_generic, 5, [0, x, y]) is None
    launch.launch(_generic, 5, [0, x, y], "cpu")
    np.testing.assert_array_equal(y.numpy(), 2 * np.arange(5, dtype=np.float32))


@wp.kernel
def _square(start: int, x: wp.array(dtype=float), y: wp.array(dtype=float)):
    i = wp.tid() + start
    y[i] = x[i] * x[i]


def test_launches_under_a_tape_are_recorded_by_warp():
    x = wp.array(np.arange(4, dtype=np.float32), device="cpu", requires_grad=True)
    y = wp.zeros(4, dtype=float, device="cpu", requires_grad=True)
    tape = wp.Tape()
    with tape:
        assert packing.pack(_square, 4, [0, x, y]) is None
        launch.launch(_square, 4, [0, x, y], "cpu")
    assert len(tape.launches) == 1  # (embrun builds kernels without adjoints: no backward here)
    np.testing.assert_array_equal(y.numpy(), np.arange(4, dtype=np.float32) ** 2)


def test_switched_off_everything_goes_through_wp_launch(monkeypatch):
    monkeypatch.setattr(settings, "DIRECT_LAUNCH", False)
    assert packing.pack(_every_kind, 37, _inputs()) is None
    test_direct_launch_gives_bitwise_the_outputs_of_wp_launch()
