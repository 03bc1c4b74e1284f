"""Deterministic device reductions without atomics: per-block partial sums, then one sum.

Results stay on the device in a float64 ``scalars`` array, so iterative solvers read
them in later kernels without a host round trip.
"""

from __future__ import annotations

import warp as wp

from embrun.launch import launch
from embrun.launch.flags import REASSOCIATE
from embrun.neighbors import nonneg

# the block sums may add in the order the compiler likes (vectorised; still the same bits on
# every run and thread count)
wp.set_module_options({"cpu_compiler_flags": REASSOCIATE})

#: elements summed by one thread of the partial pass
_CHUNK = 256
#: fewest partial-pass threads in one chunk of a split launch (4 x 256 elements)
_MIN_SPLIT = 4


@wp.kernel
def _dot_partial(
    start: int, a: wp.array(dtype=float), b: wp.array(dtype=float), n: int, partial: wp.array(dtype=wp.float64)
):
    blk = wp.tid() + start
    s = wp.float64(0.0)
    for i in range(blk * _CHUNK, wp.min(n, blk * _CHUNK + _CHUNK)):
        s += wp.float64(a[i]) * wp.float64(b[i])
    partial[blk] = s


@wp.kernel
def _dot_partial_ids(
    start: int,
    ids: wp.array(dtype=wp.int32),
    a: wp.array(dtype=float),
    b: wp.array(dtype=float),
    n: int,
    partial: wp.array(dtype=wp.float64),
):
    blk = wp.tid() + start
    s = wp.float64(0.0)
    i = nonneg(blk * _CHUNK)
    end = wp.min(n, i + _CHUNK)
    while i < end:
        t = nonneg(ids[i])
        s += wp.float64(a[t]) * wp.float64(b[t])
        i += 1
    partial[blk] = s


@wp.kernel
def _max_norm_partial(start: int, v: wp.array(dtype=wp.vec3), n: int, partial: wp.array(dtype=wp.float64)):
    """Largest |v| of a block; NaN propagates (a NaN speed makes the block NaN)."""
    blk = wp.tid() + start
    s = wp.float64(0.0)
    for i in range(blk * _CHUNK, wp.min(n, blk * _CHUNK + _CHUNK)):
        m = wp.float64(wp.length(v[i]))
        if m > s or m != m:
            s = m
    partial[blk] = s


@wp.kernel
def _finish_sum(partial: wp.array(dtype=wp.float64), nblk: int, scalars: wp.array(dtype=wp.float64), slot: int):
    s = wp.float64(0.0)
    for k in range(nblk):
        s += partial[k]
    scalars[slot] = s


@wp.kernel
def _finish_max(partial: wp.array(dtype=wp.float64), nblk: int, scalars: wp.array(dtype=wp.float64), slot: int):
    s = wp.float64(0.0)
    for k in range(nblk):
        m = partial[k]
        if m > s or m != m:
            s = m
    scalars[slot] = s


class Reducer:
    """Dot products and max norms of arrays up to ``capacity`` long, into ``scalars[slot]``."""

    def __init__(self, capacity: int, num_slots: int, device: str) -> None:
        self.device = device
        self.partial = wp.zeros(max(1, (capacity + _CHUNK - 1) // _CHUNK), dtype=wp.float64, device=device)
        self.scalars = wp.zeros(num_slots, dtype=wp.float64, device=device)

    def dot(self, a: wp.array, b: wp.array, n: int, slot: int, ids: wp.array | None = None) -> None:
        """sum a[i] b[i] over i < n, or over i = ids[k], k < n."""
        nblk = max(1, (n + _CHUNK - 1) // _CHUNK)
        if ids is None:
            launch(_dot_partial, nblk, [a, b, n, self.partial], self.device, min_chunk=_MIN_SPLIT, gather=True)
        else:
            launch(_dot_partial_ids, nblk, [ids, a, b, n, self.partial], self.device, min_chunk=_MIN_SPLIT, gather=True)
        launch(_finish_sum, 1, [self.partial, nblk, self.scalars, slot], self.device)

    def max_norm(self, v: wp.array, n: int, slot: int) -> None:
        nblk = max(1, (n + _CHUNK - 1) // _CHUNK)
        launch(_max_norm_partial, nblk, [v, n, self.partial], self.device, min_chunk=_MIN_SPLIT, gather=True)
        launch(_finish_max, 1, [self.partial, nblk, self.scalars, slot], self.device)

    def max_blocks(self, partial_kernel, inputs: list, n: int, slot: int) -> None:
        """Largest of the per-block values of ``partial_kernel(start, *inputs, chunk, n,
        partial)`` over n entries (blocks of :data:`_CHUNK`; NaN propagates), into ``scalars[slot]``."""
        nblk = max(1, (n + _CHUNK - 1) // _CHUNK)
        if nblk > len(self.partial):
            raise ValueError(f"{n} entries exceed the reducer's capacity of {len(self.partial) * _CHUNK}")
        launch(partial_kernel, nblk, [*inputs, _CHUNK, n, self.partial], self.device, min_chunk=_MIN_SPLIT, gather=True)
        launch(_finish_max, 1, [self.partial, nblk, self.scalars, slot], self.device)

    def read(self, slot: int) -> float:
        """Host copy of one scalar (a device sync)."""
        return float(self.scalars[slot : slot + 1].numpy()[0])
