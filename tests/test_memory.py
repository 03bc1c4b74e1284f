"""device_bytes: each Warp allocation reachable from an object, counted once."""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun import backend
from embrun.memory import device_bytes

backend.init()


class _Holder:
    def __init__(self, *arrays):
        self.arrays = list(arrays)
        self.nested = {"again": arrays[0], "pair": (arrays[-1], None)}
        self.me = self  # a cycle


def test_views_and_repeats_count_as_their_allocation():
    a = wp.zeros(1000, dtype=wp.vec3, device="cpu")
    b = wp.zeros(10, dtype=wp.int8, device="cpu")
    holder = _Holder(a, a[100:200], a[5:6], b)
    assert device_bytes(holder) == a.capacity + b.capacity == 1000 * 12 + 10


def test_arrays_wrapping_host_memory_are_not_counted():
    host = np.zeros(100, dtype=np.float32)
    wrapped = wp.array(host, dtype=float, device="cpu", copy=False)
    owned = wp.zeros(7, dtype=float, device="cpu")
    assert device_bytes([wrapped, owned]) == owned.capacity
