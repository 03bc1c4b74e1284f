"""Direct CPU launches: a kernel's arguments packed straight into its C argument struct.

``wp.launch`` spends about 25 us packing the arguments of a 17-parameter kernel on the
CPU (checks and conversions per argument), and 0.3 us running a trivial one. A 64^3 FLIP
step makes about 240 launches (most of them small: multigrid levels, reductions), so
that packing was some 6 ms of a 73 ms step. Here the parameter kinds of a kernel are
read once from its signature, and a launch checks each argument with one or two
identity tests and builds the struct in one constructor call (the layout Warp's own
``invoke`` builds: the same field types in the same order).

Only what is plainly valid is packed: regular ``wp.array`` arguments of the parameter's
dtype and dimension count, Python (or NumPy) numbers for scalar parameters, instances of
the parameter's own vector, matrix or struct type, a non-generic kernel with a 1-D
launch. Anything else (an array of the wrong dtype, a tuple for a vector, a tape or a
graph capture recording launches, Warp's launch diagnostics switched on) makes
:func:`pack` return None, and the caller launches through ``wp.launch``, which converts
it or raises its own error. Results are bitwise those of ``wp.launch``: the same
compiled kernel runs on the same bytes. :func:`from_recorded` packs what Warp recorded
instead, so that the native workers (:mod:`embrun.cpu_pool`) run every launch from a
:class:`Packed`. ``EMBRUN_DIRECT_LAUNCH=0`` switches this off.
"""

from __future__ import annotations

import ctypes
import numbers
import os
from typing import Any

import warp as wp
import warp._src.codegen as _codegen
import warp._src.context as _context
import warp._src.types as _types

_ARRAY, _SCALAR, _VALUE, _STRUCT = range(4)
#: threads of one launch must be counted in a signed 32-bit integer (Warp's tid)
_MAX_THREADS = 2**31 - 1


class _Signature:
    """What each parameter of one kernel accepts, and its C argument struct type."""

    __slots__ = ("kinds", "expected", "struct", "start_offset")

    def __init__(self, kernel: Any) -> None:
        kinds, expected, fields = [], [], []
        for arg in kernel.adj.args:
            t = arg.type
            if _types.is_array(t):
                if _types.concrete_array_type(t) is not wp.array:
                    raise TypeError("only regular arrays")
                kinds.append(_ARRAY)
                expected.append((t.dtype, t.ndim))
                ctype = _types.array_t
            elif isinstance(t, _codegen.Struct):
                kinds.append(_STRUCT)
                expected.append(t)
                ctype = t.ctype
            elif isinstance(t, type) and issubclass(t, ctypes.Array):  # vectors, matrices
                kinds.append(_VALUE)
                expected.append(t)
                ctype = t
            elif t in _types.int_types or t in (_types.float32, _types.float64):
                kinds.append(_SCALAR)
                expected.append(int if t in _types.int_types else float)
                ctype = t._type_
            else:
                raise TypeError(f"parameter type {t} not packed here")
            fields.append((arg.label, ctype))
        self.kinds, self.expected = tuple(kinds), tuple(expected)
        self.struct = type(f"{kernel.key}_args", (ctypes.Structure,), {"_fields_": fields})
        self.start_offset = _start_offset(self.struct, fields)

    def pack(self, values: list[Any]) -> ctypes.Structure | None:
        if len(values) != len(self.kinds):
            return None
        out = []
        add = out.append
        array = wp.array
        for kind, want, v in zip(self.kinds, self.expected, values, strict=True):
            if kind == _ARRAY:
                if type(v) is not array or v.dtype is not want[0] or v.ndim != want[1]:
                    return None
                add(v.__ctype__())
            elif kind == _SCALAR:
                tv = type(v)
                if tv is not want and tv is not int:
                    # bool and NumPy numbers as wp.launch takes them; a float for an int is refused
                    if not isinstance(v, numbers.Integral if want is int else numbers.Real):
                        return None
                    v = want(v)
                add(v)
            elif kind == _VALUE:
                if type(v) is not want:
                    return None
                add(v)
            else:
                c = getattr(v, "_ctype", None)
                if type(c) is not want.ctype:
                    return None
                add(c)
        return self.struct(*out)


class Packed:
    """One CPU launch ready to run: the compiled entry point, the bounds and the arguments."""

    __slots__ = ("forward", "bounds", "args", "start_offset")

    def __init__(self, forward: Any, bounds: ctypes.Structure, args: ctypes.Structure, start_offset: int) -> None:
        self.forward, self.bounds, self.args, self.start_offset = forward, bounds, args, start_offset

    def run(self) -> None:
        self.forward(ctypes.byref(self.bounds), ctypes.byref(self.args))


#: EMBRUN_DIRECT_LAUNCH=0 sends every launch through wp.launch
ENABLED = os.environ.get("EMBRUN_DIRECT_LAUNCH", "1") != "0"
_signatures: dict[Any, _Signature | None] = {}
_cpu: Any = None
_bounds_1d = _types._launch_bounds_classes[1]


def _signature(kernel: Any) -> _Signature | None:
    sig = _signatures.get(kernel, False)
    if sig is False:
        try:
            sig = _Signature(kernel)
        except (TypeError, AttributeError):
            sig = None
        _signatures[kernel] = sig
    return sig


def _recording() -> bool:
    """Whether Warp must see every launch (a tape, a graph capture, launch diagnostics)."""
    rt = _context.runtime
    cfg = wp.config
    return bool(
        rt is None
        or rt.tape
        or getattr(rt, "_apic_capture", None) is not None
        or cfg.print_launches
        or cfg.launch_array_access_mode != cfg.LaunchArrayAccessMode.RELAXED
    )


def pack(kernel: Any, n: int, inputs: list[Any]) -> Packed | None:
    """The CPU launch of ``kernel`` over ``n`` threads with ``inputs`` (all parameters),
    or None where ``wp.launch`` must do it (see the module notes)."""
    global _cpu
    if not ENABLED or kernel.is_generic or not 0 < n <= _MAX_THREADS or _recording():
        return None
    sig = _signature(kernel)
    if sig is None:
        return None
    args = sig.pack(inputs)
    if args is None:
        return None
    if _cpu is None:
        _cpu = wp.get_device("cpu")
    module_exec = kernel.module.load(_cpu, 1)
    # kernel_dim (the tid's dimensions) is known once the module is built
    if not module_exec or getattr(kernel.adj, "kernel_dim", None) != 1:
        return None
    forward = module_exec.get_kernel_hooks(kernel).forward
    if forward is None:
        return None
    return Packed(forward, _bounds_1d(n), args, sig.start_offset)


_recorded_structs: dict[tuple, tuple[type, int]] = {}


def from_recorded(launch: Any) -> Packed | None:
    """A launch ``wp.launch(..., record_cmd=True)`` packed (what :func:`pack` left to Warp),
    its struct built as Warp's own ``invoke`` builds it from the packed parameters, once
    per kernel and parameter types; None for a cooperative (block) launch."""
    if launch.block_dim > 1:
        return None
    params = launch.params
    key = (launch.kernel, tuple(type(p) for p in params[1:]))
    found = _recorded_structs.get(key)
    if found is None:
        fields = [(a.label, type(params[1 + i])) for i, a in enumerate(launch.kernel.adj.args)]
        struct = type("ArgsStruct", (ctypes.Structure,), {"_fields_": fields})
        found = (struct, _start_offset(struct, fields))
        _recorded_structs[key] = found
    struct, start_offset = found
    return Packed(launch.hooks.forward, params[0], struct(*params[1:]), start_offset)


def _start_offset(struct: type, fields: list) -> int:
    """Offset of the first parameter (``start`` of a gather kernel) when it is an int32, else -1."""
    if fields and fields[0][1] is ctypes.c_int32:
        return getattr(struct, fields[0][0]).offset
    return -1


def launch(kernel: Any, n: int, inputs: list[Any]) -> None:
    """Launch ``kernel`` on the CPU over ``n`` threads: packed here where it can be,
    else through ``wp.launch``."""
    packed = pack(kernel, n, inputs)
    if packed is not None:
        packed.run()
    elif n > 0:
        wp.launch(kernel, dim=n, inputs=inputs, device="cpu")


__all__ = ["Packed", "from_recorded", "launch", "pack"]
