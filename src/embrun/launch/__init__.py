"""Launches of Warp kernels, split over the CPU cores where that is safe and faster.

Warp runs one CPU launch on one thread. Gather kernels (each thread writes only its own
outputs) can be split into chunks that run on several threads at once; kernels that use
atomics must never be split: CPU atomics are not atomic across threads.

Convention for gather kernels: the first parameter is ``start: int`` and the thread
index is ``i = wp.tid() + start``. Launch one with ``launch(kernel, n, inputs, device,
gather=True)``, ``inputs`` being the parameters after ``start``; any other kernel with
``launch(kernel, n, inputs, device)``, ``inputs`` all its parameters, as ``wp.launch``.

The parts, one job each:
  * :mod:`~embrun.launch.settings`: EMBRUN_THREADS, EMBRUN_SPIN_US and the on/off switches;
  * :mod:`~embrun.launch.warp_internals`: the Warp internals used below, checked at first
    use (where they changed, every launch goes through ``wp.launch``);
  * :mod:`~embrun.launch.packing`: one CPU launch with the arguments packed straight into
    the kernel's C struct, without ``wp.launch``'s per-argument checks;
  * :mod:`~embrun.launch.split`: a gather launch in chunks over all threads, on the native
    pthread workers (:mod:`~embrun.launch.native_pool`, chunks taken from an atomic counter
    without the GIL) or on Python ones (:mod:`~embrun.launch.python_pool`);
  * :mod:`~embrun.launch.tuner`: whether a split is faster, measured per kernel and size;
  * :mod:`~embrun.launch.flags`: compiler flags that let list loops vectorise.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from embrun.launch import packing, settings, warp_internals
from embrun.launch import split as splitting
from embrun.launch.settings import check_cpu_switches, cpu_spin_us, cpu_threads
from embrun.launch.tuner import Tuner

_tuner = Tuner()
#: kernels whose first parameter was checked to be ``start: int``
_gather_kernels: set[Any] = set()


def launch(
    kernel: Any,
    dim: int,
    inputs: list[Any],
    device: str,
    *,
    gather: bool = False,
    split: bool | None = None,
    min_chunk: int | None = None,
) -> None:
    """Launch ``kernel`` over ``dim`` threads on ``device``.

    ``gather=False``: ``inputs`` are all the kernel's parameters, and it runs in one
    launch, never split (kernels with atomics). ``gather=True``: a gather kernel (first
    parameter ``start: int``, see the module notes), ``inputs`` the parameters after
    ``start``. On CUDA that is one launch; on the CPU with several threads the range is
    split into chunks that run at once where that was measured to be faster for this
    kernel and size (``split`` forces one way). ``min_chunk``: fewest threads in a chunk
    (default :data:`embrun.launch.split.MIN_CHUNK`; fewer for kernels whose threads each
    do a block of work, as the reductions' partial passes). Outputs are bitwise the same
    whichever way a gather kernel runs.
    """
    if not gather:
        if split is not None or min_chunk is not None:
            raise TypeError("split and min_chunk are for gather kernels (gather=True)")
        packing.launch_once(kernel, dim, inputs, device)
        return
    if dim <= 0:
        return
    if kernel not in _gather_kernels:
        _check_gather_kernel(kernel)
    min_chunk = splitting.MIN_CHUNK if min_chunk is None else max(1, int(min_chunk))
    if device != "cpu" or split is False or cpu_threads() == 1 or warp_internals.get() is None:
        splitting.launch_whole(kernel, dim, inputs, device)
    elif split:
        splitting.launch_split(kernel, dim, inputs, device, min_chunk)
    elif dim < 2 * min_chunk:
        splitting.launch_whole(kernel, dim, inputs, device)
    else:
        _tuner.launch(kernel, dim, inputs, device, min_chunk)


def _check_gather_kernel(kernel: Any) -> None:
    """Refuse ``gather=True`` for a kernel whose first parameter is not ``start: int``
    (its threads would be split on another parameter)."""
    args = getattr(getattr(kernel, "adj", None), "args", None)
    if args is not None:  # (a Warp without kernel.adj: wp.launch checks the argument count)
        first = args[0] if args else None
        if first is None or first.label != "start" or first.type is not wp.int32:
            raise TypeError(
                f"kernel {kernel.key}: gather=True needs a first parameter 'start: int' (i = wp.tid() + start)"
            )
    _gather_kernels.add(kernel)


def set_cpu_threads(n: int) -> None:
    """Split gather launches over ``n`` CPU threads (at least 1) from now on."""
    splitting.resize(settings.set_threads(n))
    _tuner.reset()


__all__ = ["check_cpu_switches", "cpu_spin_us", "cpu_threads", "launch", "set_cpu_threads"]
