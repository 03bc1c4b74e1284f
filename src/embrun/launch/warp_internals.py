"""The Warp internals the CPU launch machinery relies on, checked in one place.

Packing a kernel's arguments directly, running its compiled entry point in chunks and
building the native pool use parts of Warp that are not its public API: the private
modules ``warp._src.{codegen,types,context,build}``, the C layout of the launch bounds,
a kernel's ``adj`` (its parameters) and compiled hooks, the recorded ``wp.Launch``'s
parameters and setters, and the runtime's LLVM loader. These change between Warp
releases without notice. So at first use :func:`get` checks the Warp version against
:data:`WARP_VERSIONS`, resolves every internal used, and runs a probe kernel the ways
the machinery runs kernels (arguments packed directly, chunks with their own ``start``
through the native layout and through a recorded launch), comparing the bytes packed
with Warp's and the outputs with one ``wp.launch``. Anything missing or different gives
one :class:`WarpInternalsWarning` naming it, and from then on every launch goes through
``wp.launch``: still correct, only slower (one core, Warp's own argument checks).
"""

from __future__ import annotations

import ctypes
import threading
import warnings
from typing import Any

import numpy as np
import warp as wp

#: the Warp releases the internals were checked against: at least the first (major,
#: minor), below the second
WARP_VERSIONS = ((1, 19), (1, 20))


class WarpInternalsWarning(RuntimeWarning):
    """This Warp lacks or changed an internal the CPU launch machinery relies on."""


class Internals:
    """The resolved Warp internals (one instance, made by :func:`get`)."""

    def __init__(self) -> None:
        from warp._src import build, codegen, context, types

        #: ``context.runtime`` is read per launch (a tape or a capture being recorded)
        self.context = context
        self.Struct = codegen.Struct
        self.is_array = types.is_array
        self.concrete_array_type = types.concrete_array_type
        self.array_t = types.array_t
        self.int_types = tuple(types.int_types)
        self.float_types = (types.float32, types.float64)
        self.bounds_1d = types._launch_bounds_classes[1]
        self.build_cpu = build.build_cpu
        _require(context.runtime.llvm, "warp runtime.llvm", "wp_load_obj", "wp_lookup")
        _require(context.runtime, "warp runtime", "tape")
        _require(wp.config, "wp.config", "print_launches", "launch_array_access_mode", "kernel_cache_dir",
                 "legacy_cpu_linker", "LaunchArrayAccessMode")
        _require(wp.config.LaunchArrayAccessMode, "wp.config.LaunchArrayAccessMode", "RELAXED")
        _require(wp.Launch, "wp.Launch", "set_param_at_index", "set_param_at_index_from_ctype", "set_dim", "launch")
        fields = dict(self.bounds_1d._fields_)
        shape = fields.get("shape")
        if getattr(shape, "_type_", None) is not ctypes.c_uint32 or fields.get("size") is not ctypes.c_size_t:
            raise _Changed("the launch bounds are no longer (uint32 shape[1], size_t size, ...)")


class _Changed(Exception):
    """An internal is missing or behaves differently from what the machinery expects."""


def _require(obj: Any, name: str, *attributes: str) -> None:
    for attribute in attributes:
        if not hasattr(obj, attribute):
            raise _Changed(f"{name} has no {attribute}")


@wp.struct
class _ProbeStruct:
    a: float
    b: wp.vec3i


@wp.kernel
def _probe_kernel(
    start: int, x: wp.array(dtype=float), p: _ProbeStruct, v: wp.vec3, s: float, k: int, out: wp.array(dtype=float)
):
    i = wp.tid() + start
    out[i] = x[i] * s + v[i % 3] + p.a + float(p.b[i % 3] + k + i)


def _probe(wi: Internals) -> None:
    """Run the probe kernel the ways the machinery runs kernels; raise _Changed where an
    outcome differs from Warp's own."""
    from embrun.launch import packing, python_pool

    n, cut = 37, 20
    x = wp.array(np.linspace(-1.0, 1.0, n, dtype=np.float32), device="cpu")
    p = _ProbeStruct()
    p.a, p.b = 0.5, wp.vec3i(1, 2, 3)
    out = wp.zeros(n, dtype=float, device="cpu")
    inputs = [0, x, p, wp.vec3(1.0, 2.0, 3.0), 1.5, 4, out]

    def launch(**kw: Any) -> Any:
        return wp.launch(_probe_kernel, dim=n, inputs=inputs, device="cpu", record_tape=False, **kw)

    launch()
    reference = out.numpy().copy()
    recorded = launch(record_cmd=True)
    direct = packing.pack_arguments(wi, _probe_kernel, n, inputs)
    if direct is None:
        raise _Changed("the probe kernel's arguments were not packed")
    warps = packing.from_recorded(recorded)
    if warps is None or bytes(direct.args) != bytes(warps.args) or bytes(direct.bounds) != bytes(warps.bounds):
        raise _Changed("the arguments packed directly differ from the ones wp.launch packs")
    if direct.start_offset != 0:
        raise _Changed("the probe kernel's start is not at the head of its argument struct")

    def check(way: str) -> None:
        if not np.array_equal(out.numpy(), reference):
            raise _Changed(f"the probe kernel run in chunks {way} differs from one wp.launch")
        out.zero_()

    out.zero_()
    direct.run()
    check("(one chunk, packed directly)")
    # the chunks as the native pool runs them: start and the bounds' size written in place
    args = type(direct.args).from_buffer_copy(direct.args)
    bounds = type(direct.bounds).from_buffer_copy(direct.bounds)
    btype = type(bounds)
    for start, dim in ((0, cut), (cut, n - cut)):
        ctypes.c_int32.from_buffer(args, direct.start_offset).value = start
        ctypes.c_uint32.from_buffer(bounds, btype.shape.offset).value = dim
        ctypes.c_size_t.from_buffer(bounds, btype.size.offset).value = dim
        direct.forward(ctypes.byref(bounds), ctypes.byref(args))
    check("through the native layout")
    # the chunks as the Python workers run them: on a copy of the recorded launch, on the original
    for way, own in (("through a recorded launch's copy", True), ("through a recorded launch", False)):
        job = python_pool.Job(recorded, n, cut)
        job.work(job.own_launch() if own else recorded)
        if job.error is not None:
            raise job.error
        check(way)


def _version() -> tuple[int, ...]:
    return tuple(int(part) for part in wp.config.version.split(".")[:2])


def _check() -> Internals | None:
    low, high = WARP_VERSIONS
    try:
        version = _version()
    except ValueError:
        version = None
    if version is None or not low <= version < high:
        reason = f"it was checked with Warp >={low[0]}.{low[1]},<{high[0]}.{high[1]}, this is Warp {wp.config.version}"
    else:
        try:
            wi = Internals()
            _probe(wi)
            return wi
        except Exception as e:  # anything missing or changed: wp.launch from now on
            reason = str(e) if isinstance(e, _Changed) else f"{type(e).__name__}: {e}"
    warnings.warn(
        f"embrun's CPU launch machinery relies on Warp internals, and {reason}; every launch now goes "
        "through wp.launch (results are the same, CPU launches slower and on one core)",
        WarpInternalsWarning,
        stacklevel=4,
    )
    return None


_UNCHECKED: Any = object()
_state: Any = _UNCHECKED
_lock = threading.Lock()


def get() -> Internals | None:
    """The checked internals, or None where this Warp lacks or changed one (warned once)."""
    state = _state
    if state is _UNCHECKED:
        state = _check_once()
    return state


def _check_once() -> Internals | None:
    global _state
    from embrun.backend import init

    init()
    with _lock:
        if _state is _UNCHECKED:
            _state = _check()
        return _state
