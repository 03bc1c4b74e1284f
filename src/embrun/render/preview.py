"""Preview renders of Sequences: PNG frames and an MP4, headless on the CPU.

``render_sequence`` draws every frame of one Sequence (particles coloured by speed, or
its surface meshes); ``render_side_by_side`` puts two Sequences next to each other,
each panel ``width`` x ``height`` and labelled, matched by frame time. Default output
folder: ``OUT/render/``. Files: ``frame_00000.png`` + ``preview.mp4`` (particles),
``surface_00000.png`` + ``surface.mp4`` (--surface), ``compare_00000.png`` +
``compare.mp4`` (side by side).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from embrun.errors import SceneError, SequenceError
from embrun.io.atomic import atomic_path
from embrun.io.owned_outputs import claim_outputs
from embrun.io.sequence import Sequence
from embrun.io.surface_mesh import read_surface_mesh, surface_mesh_path
from embrun.render.camera import camera_for_bounds
from embrun.render.frame import View, obstacle_meshes, render_frame, visible_particles
from embrun.render.video import write_mp4

Progress = Callable[[int, int], None]
SPEED_SAMPLE_FRAMES = 24


def check_size(width: int, height: int) -> None:
    for name, v in (("width", width), ("height", height)):
        if v < 16 or v > 8192 or v % 2:
            raise SceneError(f"{v} is not an even number of pixels in 16..8192 "
                             "(H.264 with yuv420p needs even sizes)", param=name)


def speed_scale(seqs: list[Sequence]) -> float:
    """A colour-scale top shared by all frames: the largest 99.5th-percentile particle speed
    over (up to 24 evenly spaced) frames."""
    top = 0.0
    for seq in seqs:
        for i in np.unique(np.linspace(0, len(seq) - 1, SPEED_SAMPLE_FRAMES).astype(int)):
            fr = seq[int(i)]
            if "velocity" in fr and len(fr):
                s = np.linalg.norm(fr.velocity[visible_particles(fr)], axis=1)
                if len(s):
                    top = max(top, float(np.percentile(s, 99.5)))
    return top if top > 1e-6 else 1.0


def make_view(seq: Sequence, width: int, height: int, speed_max: float,
              bounds: tuple[np.ndarray, np.ndarray] | None = None) -> View:
    import matplotlib

    lo, hi = bounds if bounds is not None else seq.bounds
    cam = camera_for_bounds(lo, hi, width, height, up_axis=seq.meta.get("up_axis", "y"))
    return View(cam, lo, hi, obstacle_meshes(seq.meta.get("scene", {})), seq.particle_radius,
                speed_max, matplotlib.colormaps["turbo"])


def _image(view: View, seq: Sequence, i: int, surface: bool, label: str | None = None):
    fr = seq[i]
    mesh = None
    if surface:
        path = surface_mesh_path(seq.path, i)
        if not path.is_file():
            raise SequenceError(f"surface mesh of frame {i} '{path}' is missing "
                                f"(run `embrun surface {seq.path}` first)")
        mesh = read_surface_mesh(path)
    return render_frame(view, fr, mesh, label)


def _save_png(path: Path, img: np.ndarray) -> None:
    import imageio.v2 as iio

    data = iio.imwrite("<bytes>", img, format="PNG")  # encoded first: a failing write is ours to report
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _write(out: Path, prefix: str, video: str, indices: list[int], fps: float,
           images: Callable[[int], np.ndarray], progress: Progress | None):
    pngs = [out / f"{prefix}_{i:05d}.png" for i in indices]
    mp4 = out / video
    claim_outputs(out, pngs + [mp4])
    n = len(indices)

    def frames() -> Iterator[np.ndarray]:
        for k, (i, path) in enumerate(zip(indices, pngs, strict=True)):
            img = images(i)
            _save_png(path, img)
            if progress is not None:
                progress(k + 1, n)
            yield img

    write_mp4(mp4, frames(), fps)
    return pngs, mp4


def render_sequence(seq: Sequence, out_dir: str | Path | None, width: int = 960,
                    height: int = 540, surface: bool = False,
                    progress: Progress | None = None,
                    frames: list[int] | None = None) -> tuple[list[Path], Path]:
    """Render the frames of ``seq`` (all, or the indices ``frames``); return (PNG paths, MP4 path)."""
    check_size(width, height)
    if len(seq) == 0:
        raise SequenceError(f"'{seq.path}' has no frames to render")
    out = Path(out_dir) if out_dir is not None else seq.path / "render"
    view = make_view(seq, width, height, speed_scale([seq]))
    prefix, video = ("surface", "surface.mp4") if surface else ("frame", "preview.mp4")
    indices = list(range(len(seq))) if frames is None else list(frames)
    return _write(out, prefix, video, indices, seq.fps, lambda i: _image(view, seq, i, surface), progress)


def render_side_by_side(a: Sequence, b: Sequence, out_dir: str | Path | None,
                        labels: tuple[str, str], width: int = 960, height: int = 540,
                        surface: bool = False,
                        progress: Progress | None = None,
                        frames: list[int] | None = None) -> tuple[list[Path], Path]:
    """Two Sequences next to each other (a left, b right), same camera and colour scale,
    at ``a``'s frame times (``b``'s nearest frame in time); images are 2 x width wide."""
    check_size(width, height)
    if len(a) == 0 or len(b) == 0:
        raise SequenceError(f"'{a.path if len(a) == 0 else b.path}' has no frames to render")
    lo = np.minimum(a.bounds[0], b.bounds[0])
    hi = np.maximum(a.bounds[1], b.bounds[1])
    speed = speed_scale([a, b])
    va = make_view(a, width, height, speed, (lo, hi))
    vb = make_view(b, width, height, speed, (lo, hi))
    tb = b.times()
    ta = a.times()
    out = Path(out_dir) if out_dir is not None else a.path / "render"

    def image(i: int) -> np.ndarray:
        j = int(np.argmin(np.abs(tb - ta[i])))
        left = _image(va, a, i, surface, labels[0])
        right = _image(vb, b, j, surface, labels[1])
        left[:, -1] = right[:, 0] = 0  # a thin dark divider
        return np.concatenate([left, right], axis=1)

    indices = list(range(len(a))) if frames is None else list(frames)
    return _write(out, "compare", "compare.mp4", indices, a.fps, image, progress)
