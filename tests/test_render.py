"""Software preview renderer: camera, z-buffer, PNG/MP4 outputs, side by side, diagnostics."""

from __future__ import annotations

import imageio.v2 as iio
import numpy as np
import pytest
from synthetic_sequences import falling_sphere
from typer.testing import CliRunner

import embrun.cli.render  # noqa: F401  (registers the command)
from embrun.cli.common import EXIT_BAD_INPUT, app
from embrun.io.sequence import Frame
from embrun.post.surface import mesh_sequence
from embrun.render.camera import Camera, camera_for_bounds
from embrun.render.diagnostics import plot_diagnostics
from embrun.render.frame import background, render_frame
from embrun.render.preview import make_view, render_sequence, render_side_by_side
from embrun.render.raster import Canvas

W, H = 64, 48
runner = CliRunner()


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    return falling_sphere(tmp_path_factory.mktemp("seq") / "out", frames=3)


def liquid_pixels(img: np.ndarray, empty: np.ndarray) -> np.ndarray:
    return np.any(np.abs(img.astype(int) - empty.astype(int)) > 8, axis=2)


def test_camera_frames_the_whole_domain():
    cam = camera_for_bounds([0, 0, 0], [2, 1, 1], 320, 180)
    corners = np.array([[x, y, z] for x in (0, 2) for y in (0, 1) for z in (0, 1)])
    x, y, z = cam.project(corners)
    assert np.all(z > 0)
    assert x.min() >= 0 and x.max() <= 320 and y.min() >= 0 and y.max() <= 180
    assert max(x.max() - x.min(), (y.max() - y.min()) * 320 / 180) > 0.8 * 320  # and fills it


def test_zbuffer_nearest_wins_whatever_the_order():
    cam = Camera(np.array([0.0, 0, 5]), np.zeros(3), np.array([0.0, 1, 0]), np.radians(40), W, H)
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    sq = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float)
    light = np.array([0.0, 0, 1])
    for order in ((0.5, 0.0), (0.0, 0.5)):  # near square drawn first, then last
        c = Canvas(np.zeros((H, W, 3), np.float32))
        for zoff in order:
            color = (1.0, 0, 0) if zoff > 0 else (0, 0, 1.0)
            c.triangles(cam, sq * (0.5 if zoff > 0 else 1.0) + [0, 0, zoff], quad, color, light)
        img = c.image()
        assert img[H // 2, W // 2, 0] > 200 and img[H // 2, W // 2, 2] == 0  # red, in front
        assert img[H // 2, W // 2 - 10, 2] > 200  # blue around it (red spans +-7 px)


def test_ball_appears_where_and_as_large_as_projected(seq):
    view = make_view(seq, W * 4, H * 4, 1.0)
    fr = seq[0]
    img = render_frame(view, fr)
    none = np.zeros((0, 3), np.float32)
    empty = Frame(index=0, time=fr.time, attributes={"position": none, "velocity": none})
    mask = liquid_pixels(img, render_frame(view, empty))  # same legend and time stamp
    cam = view.camera
    c = fr.position.mean(axis=0)
    cx, cy, cz = cam.project(c[None])
    rad = 0.1 + seq.particle_radius
    expected = np.pi * (cam.focal_px * rad / cz[0]) ** 2
    assert mask.sum() == pytest.approx(expected, rel=0.2)
    ys, xs = np.nonzero(mask)
    assert abs(xs.mean() + 0.5 - cx[0]) < 2 and abs(ys.mean() + 0.5 - cy[0]) < 2


def test_render_sequence_pngs_and_mp4(seq, tmp_path):
    pngs, mp4 = render_sequence(seq, tmp_path, W, H)
    assert len(pngs) == len(seq)
    empty = (background(W, H) * 255 + 0.5).astype(np.uint8)
    for p in pngs:
        img = iio.imread(p)
        assert img.shape == (H, W, 3)
        assert liquid_pixels(img, empty).sum() > 30
    reader = iio.get_reader(mp4)
    frames = [f for f in reader]
    reader.close()
    assert len(frames) == len(seq) and frames[0].shape == (H, W, 3)


def test_surface_render_needs_meshes_then_draws_them(tmp_path):
    s = falling_sphere(tmp_path / "s", frames=2)
    r = runner.invoke(app, ["render", str(s.path), "--surface", "--width", str(W),
                            "--height", str(H)])
    assert r.exit_code == EXIT_BAD_INPUT and "embrun surface" in r.output
    mesh_sequence(s)
    pngs, mp4 = render_sequence(s, None, W, H, surface=True)
    view = make_view(s, W, H, 1.0)
    empty = render_frame(view, None)
    assert liquid_pixels(iio.imread(pngs[0]), empty).sum() > 15
    assert mp4 == s.path / "render" / "surface.mp4" and mp4.is_file()


def test_side_by_side_two_labelled_panels(seq, tmp_path):
    other = falling_sphere(tmp_path / "b", frames=2)
    pngs, mp4 = render_side_by_side([seq, other], tmp_path / "r", ("A", "B"), W, H)
    img = iio.imread(pngs[0])
    assert img.shape == (H, 2 * W, 3)
    assert len(pngs) == len(seq)
    reader = iio.get_reader(mp4)
    assert sum(1 for _ in reader) == len(seq)
    reader.close()


def test_cli_side_by_side_three_panels_each_its_sequence(seq, tmp_path):
    """`--side-by-side B --side-by-side C` (input | upsampled | fine run): one video of three
    labelled panels W wide, none blank, the right one showing C (larger particles) and not the
    input, one video frame per input frame; a label count that does not match exits 2."""
    b = falling_sphere(tmp_path / "b", frames=2)
    c = falling_sphere(tmp_path / "c", frames=3, particle_radius=0.02)
    r = runner.invoke(app, ["render", str(seq.path), "--side-by-side", str(b.path), "--side-by-side",
                            str(c.path), "--labels", "input,upsampled,fine", "--output", str(tmp_path / "r"),
                            "--width", str(W), "--height", str(H), "--no-diagnostics"])
    assert r.exit_code == 0, r.output
    img = iio.imread(tmp_path / "r" / "compare_00000.png")
    assert img.shape == (H, 3 * W, 3)
    panels = [img[:, k * W:(k + 1) * W] for k in range(3)]
    assert all(p.std() > 5 for p in panels)
    assert not np.array_equal(panels[0][:, 1:-1], panels[2][:, 1:-1])   # C's particles are larger
    reader = iio.get_reader(tmp_path / "r" / "compare.mp4")
    assert sum(1 for _ in reader) == len(seq)
    reader.close()
    r = runner.invoke(app, ["render", str(seq.path), "--side-by-side", str(b.path), "--side-by-side",
                            str(c.path), "--labels", "A,B", "--output", str(tmp_path / "r2"),
                            "--width", str(W), "--height", str(H)])
    assert r.exit_code == 2 and "3 comma-separated labels" in r.output


def test_cli_render_with_diagnostics(seq, tmp_path):
    r = runner.invoke(app, ["render", str(seq.path), "--output", str(tmp_path), "--width",
                            str(W), "--height", str(H)])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "preview.mp4").is_file()
    diag = iio.imread(tmp_path / "diagnostics.png")
    assert diag.ndim == 3 and diag.shape[0] > 100


def test_diagnostics_plots_whatever_exists(seq, tmp_path):
    path = plot_diagnostics(seq, tmp_path / "d.png")
    img = iio.imread(path)
    assert img.std() > 5  # not a blank canvas


@pytest.mark.parametrize("args, needle", [(["--width", "63"], "--width"),
                                          (["--labels", "A,B"], "--side-by-side")])
def test_cli_bad_options_exit_2(seq, tmp_path, args, needle):
    r = runner.invoke(app, ["render", str(seq.path), "--output", str(tmp_path),
                            "--height", str(H), *args])
    assert r.exit_code == EXIT_BAD_INPUT and needle in r.output


def test_cli_corrupt_frame_exits_2_and_keeps_earlier_frames(tmp_path):
    s = falling_sphere(tmp_path / "s", frames=3)
    pngs, _ = render_sequence(s, None, W, H)
    first = iio.imread(pngs[0])
    s.frame_path(2).write_bytes(b"garbage")
    r = runner.invoke(app, ["render", str(s.path), "--width", str(W), "--height", str(H)])
    assert r.exit_code == EXIT_BAD_INPUT and "frame 2" in r.output
    assert np.array_equal(iio.imread(pngs[0]), first) and pngs[1].is_file()
