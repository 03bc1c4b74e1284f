"""MP4 (H.264, yuv420p) from RGB frames, written atomically."""

from __future__ import annotations

import errno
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
        if not mp4_complete(tmp):  # ffmpeg reports a failed write (a full disk) only in its log
            raise OSError(errno.EIO, "ffmpeg could not finish the video (is the disk full?)")
    return path


def mp4_complete(path: Path) -> bool:
    """Whether the MP4 file's top-level boxes fill it exactly and include the index ('moov')."""
    data = path.read_bytes()
    pos, kinds = 0, set()
    while pos + 8 <= len(data):
        size = int.from_bytes(data[pos:pos + 4], "big")
        kinds.add(data[pos + 4:pos + 8])
        if size == 1 and pos + 16 <= len(data):  # a 64-bit size follows the type
            size = int.from_bytes(data[pos + 8:pos + 16], "big")
        if size < 8:
            return False
        pos += size
    return pos == len(data) and b"moov" in kinds
