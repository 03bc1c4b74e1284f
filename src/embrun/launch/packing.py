"""Direct CPU launches: a kernel's arguments packed straight into its C argument struct.

``wp.launch`` checks and converts every argument of every launch, and a solver step
makes hundreds of mostly small launches, so on the CPU that packing is a sizeable part
of a step. Here the parameter kinds of a kernel are read once from its signature, and a
launch checks each argument with one or two identity tests and builds the struct in one
constructor call (the layout Warp's own ``invoke`` builds: the same field types in the
same order).

Only what is plainly valid is packed: regular ``wp.array`` arguments of the parameter's
dtype and dimension count, Python (or NumPy) numbers for scalar parameters, instances of
the parameter's own vector, matrix or struct type, a non-generic kernel with a 1-D
launch. Anything else (an array of the wrong dtype, a tuple for a vector, a tape or a
graph capture recording launches, Warp's launch diagnostics switched on) makes
:func:`pack` return None, and the caller launches through ``wp.launch``, which converts
it or raises its own error; so does a Warp whose internals
:mod:`embrun.launch.warp_internals` found changed. Results are bitwise those of
``wp.launch``: the same compiled kernel runs on the same bytes. :func:`from_recorded`
packs what Warp recorded instead, so that the native workers run every launch from a
:class:`Packed`. ``EMBRUN_DIRECT_LAUNCH=0`` switches this off.
"""

from __future__ import annotations

import ctypes
import numbers
from typing import Any

import warp as wp

from embrun.launch import settings, warp_internals

_ARRAY, _SCALAR, _VALUE, _STRUCT = range(4)
#: threads of one launch must be counted in a signed 32-bit integer (Warp's tid)
_MAX_THREADS = 2**31 - 1


class _Signature:
    """What each parameter of one kernel accepts, and its C argument struct type."""

    __slots__ = ("kinds", "expected", "struct", "start_offset")

    def __init__(self, wi: warp_internals.Internals, kernel: Any) -> None:
        kinds, expected, fields = [], [], []
        for arg in kernel.adj.args:
            t = arg.type
            if wi.is_array(t):
                if wi.concrete_array_type(t) is not wp.array:
                    raise TypeError("only regular arrays")
                kinds.append(_ARRAY)
                expected.append((t.dtype, t.ndim))
                ctype = wi.array_t
            elif isinstance(t, wi.Struct):
                kinds.append(_STRUCT)
                expected.append(t)
                ctype = t.ctype
            elif isinstance(t, type) and issubclass(t, ctypes.Array):  # vectors, matrices
                kinds.append(_VALUE)
                expected.append(t)
                ctype = t
            elif t in wi.int_types or t in wi.float_types:
                kinds.append(_SCALAR)
                expected.append(int if t in wi.int_types else float)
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


_signatures: dict[Any, _Signature | None] = {}
_cpu: Any = None


def _signature(wi: warp_internals.Internals, kernel: Any) -> _Signature | None:
    sig = _signatures.get(kernel, False)
    if sig is False:
        try:
            sig = _Signature(wi, kernel)
        except (TypeError, AttributeError):
            sig = None
        _signatures[kernel] = sig
    return sig


def _recording(wi: warp_internals.Internals) -> bool:
    """Whether Warp must see every launch (a tape, a graph capture, launch diagnostics)."""
    rt = wi.context.runtime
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
    if not settings.DIRECT_LAUNCH:
        return None
    wi = warp_internals.get()
    if wi is None or _recording(wi):
        return None
    return pack_arguments(wi, kernel, n, inputs)


def pack_arguments(wi: warp_internals.Internals, kernel: Any, n: int, inputs: list[Any]) -> Packed | None:
    """:func:`pack` whatever the switches and Warp's recording state (the internals'
    check runs it on its probe kernel)."""
    global _cpu
    if kernel.is_generic or not 0 < n <= _MAX_THREADS:
        return None
    sig = _signature(wi, kernel)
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
    return Packed(forward, wi.bounds_1d(n), args, sig.start_offset)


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


def launch_once(kernel: Any, n: int, inputs: list[Any], device: str) -> None:
    """One launch of ``kernel`` over ``n`` threads (``inputs``: all its parameters): on
    the CPU packed here where it can be, else through ``wp.launch``."""
    if device == "cpu":
        packed = pack(kernel, n, inputs)
        if packed is not None:
            packed.run()
            return
        if n <= 0:
            return
    wp.launch(kernel, dim=n, inputs=inputs, device=device)


__all__ = ["Packed", "from_recorded", "launch_once", "pack", "pack_arguments"]
