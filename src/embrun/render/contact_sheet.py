"""A contact sheet: one small render of the last frame of each of many Sequences, in a
grid, each labelled (the samples of a wedge)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from embrun.io.sequence import Sequence
from embrun.render.frame import background, render_frame
from embrun.render.preview import check_size, make_view, save_png, speed_scale
from embrun.render.text import draw_text

#: the gap between tiles, in pixels
GAP = 4


def _tile(seq: Sequence | None, label: str, width: int, height: int, speed_max: float) -> np.ndarray:
    """The last frame of ``seq`` (particles coloured by speed, one colour scale for the sheet);
    without a Sequence or frames, an empty tile saying so."""
    if seq is not None and len(seq) > 0:
        return render_frame(make_view(seq, width, height, speed_max), seq[len(seq) - 1], label=label)
    img = background(width, height).copy()
    size = max(7.0, height / 40.0)
    draw_text(img, label, int(0.5 * size), int(0.4 * size), 1.3 * size)
    draw_text(img, "no frames", int(0.5 * size), height // 2, 2.0 * size, color=(0.9, 0.4, 0.4))
    return (np.clip(img, 0, 1) * 255.0 + 0.5).astype(np.uint8)


def contact_sheet(tiles: list[tuple[str, Sequence | None]], path: str | Path, width: int = 320,
                  height: int = 180, columns: int | None = None) -> Path:
    """Write a PNG of ``(label, Sequence or None)`` tiles, each ``width`` x ``height``, in a
    grid of ``columns`` (default: about square); return its path."""
    check_size(width, height)
    n = max(len(tiles), 1)
    cols = columns or math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    speed = speed_scale([s for _, s in tiles if s is not None and len(s) > 0]) if tiles else 1.0
    sheet = np.zeros((rows * height + (rows - 1) * GAP, cols * width + (cols - 1) * GAP, 3), np.uint8)
    for k, (label, seq) in enumerate(tiles):
        r, c = divmod(k, cols)
        y, x = r * (height + GAP), c * (width + GAP)
        sheet[y : y + height, x : x + width] = _tile(seq, label, width, height, speed)
    out = Path(path)
    save_png(out, sheet)
    return out
