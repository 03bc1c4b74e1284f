"""Warp device choice: initialise Warp and map a device name to one of this machine's.

The CPU launch machinery (multi-core gather launches, direct argument packing) is
:mod:`embrun.launch`.
"""

from __future__ import annotations

import warp as wp


class DeviceError(ValueError):
    """The requested compute device does not exist on this machine."""


def init() -> None:
    """Initialise Warp quietly (idempotent)."""
    wp.config.log_level = wp.LOG_ERROR
    wp.init()


def resolve_device(name: str = "auto") -> str:
    """Map ``auto|cpu|cuda|cuda:N`` to a Warp device string, or raise DeviceError."""
    init()
    if name == "auto":
        return "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"
    if name == "cpu":
        return "cpu"
    if name == "cuda" or name.startswith("cuda:"):
        if wp.get_cuda_device_count() == 0:
            raise DeviceError(
                f"device '{name}' was asked for, but this machine has no CUDA device; "
                "use --device cpu or --device auto"
            )
        return "cuda:0" if name == "cuda" else name
    raise DeviceError(f"unknown device '{name}'; allowed: auto, cpu, cuda, cuda:N")

