"""MP4 (H.264, yuv420p) from RGB frames, written atomically."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from embrun.io.atomic import atomic_path


def write_mp4(path: str | Path, images: Iterable[np.ndarray], fps: float) -> Path:
    """Encode (H, W, 3) uint8 images of even width and height with libx264."""
    import imageio.v2 as iio

    path = Path(path)
    with atomic_path(path) as tmp:
        writer = iio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264",
                                pixelformat="yuv420p", macro_block_size=2, quality=8,
                                ffmpeg_log_level="error")
        try:
            for img in images:
                writer.append_data(img)
        finally:
            writer.close()
    return path
