"""Whether to split a gather launch, measured per kernel and size.

The first launches of a key alternate one launch and a split one, then the faster way
is kept, and now and then the other way is tried again. Outputs are bitwise the same
either way (:mod:`embrun.launch.split`), so the choice changes only the time.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

from embrun.launch import split


class _Choice:
    """Recent timings (seconds per thread) of one key, single and split, and the choice."""

    __slots__ = ("single", "split", "use_split", "budget")

    def __init__(self, samples: int) -> None:
        self.single: deque[float] = deque(maxlen=samples)
        self.split: deque[float] = deque(maxlen=samples)
        self.use_split = False
        #: seconds of launches the chosen way before the next one the other way
        self.budget = 0.0


class Tuner:
    """Split or not, per key (kernel, log2 size, and the argument types of a generic kernel).

    The first launch of a key runs single and untimed (it may compile the module or
    build the overload). The next ones alternate split and single until each way has
    SAMPLES timings; from then on the way with the lower least time per thread over its
    last SAMPLES runs is used. One launch runs the other way whenever the chosen way
    has run EXPLORE times the time that exploring loses (the difference of the two), so
    that a choice made while the cores were busy with other work is revisited at a cost
    of at most 1 / EXPLORE of the time.
    """

    SAMPLES = 3
    EXPLORE = 50

    def __init__(self) -> None:
        self.choices: dict[tuple, _Choice] = {}

    def reset(self) -> None:
        self.choices.clear()

    def launch(self, kernel: Any, n: int, inputs: list[Any], device: str, min_chunk: int) -> None:
        """A gather kernel over ``n`` threads (``inputs``: the parameters after ``start``),
        split or not as measured."""
        key = (kernel, n.bit_length())
        if kernel.is_generic:
            key += tuple(getattr(a, "dtype", type(a)) for a in inputs)
        c = self.choices.get(key)
        if c is None:
            self.choices[key] = _Choice(self.SAMPLES)
            split.launch_whole(kernel, n, inputs, device)
            return
        warm = len(c.single) == len(c.split) == self.SAMPLES
        explore = warm and c.budget <= 0.0
        use_split = c.use_split != explore if warm else len(c.split) <= len(c.single)
        t0 = time.perf_counter()
        if use_split:
            split.launch_split(kernel, n, inputs, device, min_chunk)
        else:
            split.launch_whole(kernel, n, inputs, device)
        dt = time.perf_counter() - t0
        (c.split if use_split else c.single).append(dt / n)
        if not warm or explore:
            if len(c.single) == len(c.split) == self.SAMPLES:
                best_split, best_single = min(c.split), min(c.single)
                c.use_split = best_split < best_single
                c.budget = self.EXPLORE * abs(best_split - best_single) * n
        else:
            c.budget -= dt
            c.use_split = min(c.split) < min(c.single)
