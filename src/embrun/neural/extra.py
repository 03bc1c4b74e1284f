"""The check that PyTorch (the optional extra ``neural``) is installed, before anything imports it."""

from __future__ import annotations

import importlib.util

from embrun.errors import MissingExtraError


def require_torch(what: str) -> None:
    """MissingExtraError naming the extra when torch cannot be imported."""
    if importlib.util.find_spec("torch") is None:
        raise MissingExtraError(f"{what} needs PyTorch, which is not installed: install embrun's 'neural' extra "
                                "(pip install 'embrun[neural]', or uv sync --extra neural)")
