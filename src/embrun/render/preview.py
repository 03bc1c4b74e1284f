"""Preview renders of Sequences: PNG frames and an MP4, headless on the CPU.

``render_sequence`` draws every frame of one Sequence (particles coloured by speed, or
its surface meshes); ``render_side_by_side`` puts two or more Sequences next to each other
(e.g. input | upsampled | fine run),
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
from embrun.io.owned_outputs import claim_outputs, stamp_outputs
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


def save_png(path: Path, img: np.ndarray) -> None:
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
            save_png(path, img)
            if progress is not None:
                progress(k + 1, n)
            yield img

    write_mp4(mp4, frames(), fps)
    stamp_outputs(out, [*pngs, mp4])  # --force then keeps a file someone changed since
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


def render_side_by_side(seqs: list[Sequence], out_dir: str | Path | None,
                        labels: tuple[str, ...], width: int = 960, height: int = 540,
                        surface: bool = False,
                        progress: Progress | None = None,
                        frames: list[int] | None = None) -> tuple[list[Path], Path]:
    """Two or more Sequences next to each other (left to right, one label each), same camera
    and colour scale, at the first one's frame times (each other's nearest frame in time);
    images are len(seqs) x width wide. Default folder: the first one's ``render/``."""
    check_size(width, height)
    if len(seqs) < 2 or len(labels) != len(seqs):
        raise SceneError(f"needs two or more Sequences and one label each, got {len(seqs)} and "
                         f"{len(labels)}", param="labels")
    for s in seqs:
        if len(s) == 0:
            raise SequenceError(f"'{s.path}' has no frames to render")
    lo = np.min([s.bounds[0] for s in seqs], axis=0)
    hi = np.max([s.bounds[1] for s in seqs], axis=0)
    speed = speed_scale(seqs)
    views = [make_view(s, width, height, speed, (lo, hi)) for s in seqs]
    times = [s.times() for s in seqs]
    first = seqs[0]
    out = Path(out_dir) if out_dir is not None else first.path / "render"

    def image(i: int) -> np.ndarray:
        panels = []
        for view, s, t, label in zip(views, seqs, times, labels, strict=True):
            j = i if s is first else int(np.argmin(np.abs(t - times[0][i])))
            panels.append(_image(view, s, j, surface, label))
        for left, right in zip(panels, panels[1:], strict=False):
            left[:, -1] = right[:, 0] = 0  # a thin dark divider
        return np.concatenate(panels, axis=1)

    indices = list(range(len(first))) if frames is None else list(frames)
    return _write(out, "compare", "compare.mp4", indices, first.fps, image, progress)
