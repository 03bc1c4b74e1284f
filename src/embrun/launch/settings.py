"""The environment settings of the CPU launch machinery, each checked where it is read.

``EMBRUN_THREADS``: CPU threads for split gather launches (default: all cores).
``EMBRUN_SPIN_US``: how long a native worker spins for the next launch before it sleeps.
``EMBRUN_DIRECT_LAUNCH``, ``EMBRUN_NATIVE_POOL``: 0 switches the direct argument packing
or the native worker threads off (unset or 1: on).
"""

from __future__ import annotations

import os

from embrun.backend import DeviceError

#: how long a native worker spins for the next launch before it sleeps, in microseconds:
#: longer than the Python between two launches of a step, so that a worker is still awake
SPIN_US = 300.0
#: on/off switches of the CPU launch machinery (unset: on)
CPU_SWITCHES = ("EMBRUN_NATIVE_POOL", "EMBRUN_DIRECT_LAUNCH")

_num_threads: int | None = None
#: EMBRUN_DIRECT_LAUNCH=0 sends every launch through wp.launch (read once: it is asked per launch)
DIRECT_LAUNCH = os.environ.get("EMBRUN_DIRECT_LAUNCH", "1") != "0"


def cpu_threads() -> int:
    """Number of CPU threads for gather launches (EMBRUN_THREADS or all cores)."""
    global _num_threads
    if _num_threads is None:
        env = os.environ.get("EMBRUN_THREADS")
        if env and not (env.strip().isdigit() and int(env) >= 1):
            raise DeviceError(f"EMBRUN_THREADS={env!r}: give a whole number of CPU threads, 1 or more")
        _num_threads = int(env) if env else max(1, os.cpu_count() or 1)
    return _num_threads


def set_threads(n: int) -> int:
    """Record ``n`` (at least 1) CPU threads; the launch package resizes its workers."""
    global _num_threads
    _num_threads = max(1, int(n))
    return _num_threads


def cpu_spin_us() -> float:
    """The native workers' spin time: EMBRUN_SPIN_US or :data:`SPIN_US` (0 where several
    runs share the cores: the workers then sleep at once, as OpenMP's passive wait)."""
    env = os.environ.get("EMBRUN_SPIN_US")
    if env is None:
        return SPIN_US
    try:
        value = float(env)
    except ValueError:
        value = -1.0
    if not 0.0 <= value <= 1e6:
        raise DeviceError(f"EMBRUN_SPIN_US={env!r}: give the CPU workers' spin time in microseconds, 0 to 1000000")
    return value


def check_cpu_switches() -> None:
    """Refuse a CPU switch set to anything but 0 (off) or 1 (on): a misspelt "off" would
    otherwise leave it on without a word."""
    for name in CPU_SWITCHES:
        env = os.environ.get(name)
        if env is not None and env not in ("0", "1"):
            raise DeviceError(f"{name}={env!r}: give 0 (off) or 1 (on)")


def native_pool_enabled() -> bool:
    """Whether EMBRUN_NATIVE_POOL leaves the native worker threads on."""
    return os.environ.get("EMBRUN_NATIVE_POOL", "1") != "0"
