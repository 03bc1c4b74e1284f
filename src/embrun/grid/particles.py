"""Particle arrays of a FLIP solver, double-buffered for compaction without allocation."""

from __future__ import annotations

import numpy as np
import warp as wp

_FIELDS = ("x", "v", "c", "id")


class _Buffers:
    def __init__(self, capacity: int, device: str) -> None:
        self.x = wp.zeros(capacity, dtype=wp.vec3, device=device)
        self.v = wp.zeros(capacity, dtype=wp.vec3, device=device)
        #: APIC affine matrices, row a = grad of velocity component a
        self.c = wp.zeros(capacity, dtype=wp.mat33, device=device)
        self.id = wp.zeros(capacity, dtype=wp.int32, device=device)


class ParticleArrays:
    """Positions, velocities, affine matrices and stable ids of ``n`` of ``capacity`` particles."""

    #: device bytes per particle slot (two buffers, plus the cell grid's sort and scratch arrays)
    BYTES_PER_PARTICLE = 2 * (12 + 12 + 36 + 4) + 4 * 4 + (12 + 12 + 36 + 4) + 8

    def __init__(self, capacity: int, device: str) -> None:
        self.capacity = int(capacity)
        self.device = device
        self.front = _Buffers(self.capacity, device)
        self.back = _Buffers(self.capacity, device)
        self.n = 0
        self.next_id = 0

    def __getattr__(self, name: str):
        if name in _FIELDS:
            return getattr(self.front, name)
        raise AttributeError(name)

    def swap(self, n: int) -> None:
        """Make the back buffers (filled with ``n`` particles) current."""
        self.front, self.back = self.back, self.front
        self.n = int(n)

    def load(self, x: np.ndarray, v: np.ndarray, c: np.ndarray | None = None, ids: np.ndarray | None = None) -> None:
        n = len(x)
        if n > self.capacity:
            raise ValueError(f"{n} particles exceed the capacity {self.capacity}")
        self.n = n
        for name, arr in (("x", x), ("v", v)):
            host = np.zeros((self.capacity, 3), dtype=np.float32)
            host[:n] = arr
            getattr(self.front, name).assign(host)
        cc = np.zeros((self.capacity, 3, 3), dtype=np.float32)
        if c is not None:
            cc[:n] = c
        self.front.c.assign(cc)
        ii = np.zeros(self.capacity, dtype=np.int32)
        ii[:n] = np.arange(n) if ids is None else ids
        self.front.id.assign(ii)

    def host(self) -> dict[str, np.ndarray]:
        n = self.n
        return {
            "x": self.front.x.numpy()[:n].copy(),
            "v": self.front.v.numpy()[:n].copy(),
            "c": self.front.c.numpy()[:n].copy(),
            "id": self.front.id.numpy()[:n].copy(),
        }
