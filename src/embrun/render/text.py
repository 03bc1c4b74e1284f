"""Text and colour legends drawn into RGB images (matplotlib's FreeType, no GUI)."""

from __future__ import annotations

import functools

import numpy as np


@functools.lru_cache(maxsize=1)
def _font_path() -> str:
    from matplotlib import font_manager

    return font_manager.findfont("DejaVu Sans")


def text_mask(text: str, size_px: float) -> np.ndarray:
    """Anti-aliased coverage (h, w) float in 0..1 of ``text`` at ``size_px`` pixels."""
    from matplotlib.ft2font import FT2Font, LoadFlags

    font = FT2Font(_font_path())
    font.set_size(size_px, 72)  # at 72 dpi, points are pixels
    font.set_text(text, 0.0, flags=LoadFlags.DEFAULT)
    font.draw_glyphs_to_bitmap(antialiased=True)
    return np.asarray(font.get_image(), dtype=np.float32) / 255.0


def draw_text(img: np.ndarray, text: str, x: int, y: int, size_px: float,
              color=(1.0, 1.0, 1.0), anchor: str = "left") -> None:
    """Blend ``text`` into ``img`` (H, W, 3 float 0..1) with its top-left (or top-right) at x, y."""
    m = text_mask(text, size_px)
    h, w = m.shape
    if anchor == "right":
        x -= w
    H, W = img.shape[:2]
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, W), min(y + h, H)
    if x1 <= x0 or y1 <= y0:
        return
    a = m[y0 - y : y1 - y, x0 - x : x1 - x, None]
    img[y0:y1, x0:x1] = img[y0:y1, x0:x1] * (1 - a) + a * np.asarray(color, dtype=np.float32)


def draw_colorbar(img: np.ndarray, cmap, vmax: float, label: str) -> None:
    """A vertical colour bar at the right edge with 0 and ``vmax`` marks and a label."""
    H, W = img.shape[:2]
    size = max(7.0, H / 45.0)
    bw = max(3, W // 80)
    bh = max(8, int(0.35 * H))
    x1 = W - max(2, int(size * 0.8))
    x0 = x1 - bw
    y0 = int(0.5 * (H - bh))
    ramp = cmap(np.linspace(1.0, 0.0, bh))[:, :3].astype(np.float32)
    img[y0 : y0 + bh, max(x0, 0) : x1] = ramp[:, None, :]
    draw_text(img, f"{vmax:.2g}", x0 - 3, y0 - int(0.4 * size), size, anchor="right")
    draw_text(img, "0", x0 - 3, y0 + bh - int(0.8 * size), size, anchor="right")
    draw_text(img, label, x1, y0 - int(2.0 * size), size, anchor="right")
