"""Frames of the hybrid solver (band particles over a grid level set of the whole liquid):
`embrun surface` meshes the union of the band's liquid and the grid's as one closed surface
with no sheet at the band's inner edge; renders, info and exports show / keep the whole."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_sequences import hybrid_slab
from test_surface import edge_use_counts, mesh_volume
from typer.testing import CliRunner

import embrun.cli.surface  # noqa: F401  (registers the command)
from embrun.cli.common import EXIT_BAD_INPUT, app
from embrun.io.bgeo import read_bgeo
from embrun.io.export_ply import read_ply
from embrun.io.export_vtk import read_pvd, read_vti_levelset, read_vtu_points
from embrun.io.exporters import export_sequence
from embrun.io.grid_levelset import decode_levelset
from embrun.io.sequence import Frame
from embrun.io.surface_mesh import read_surface_mesh, surface_mesh_path
from embrun.post.surface import SurfaceParams, reconstruct_frame

runner = CliRunner()


@pytest.fixture(scope="module")
def slab(tmp_path_factory):
    """0.4 x 0.3 x 0.4 m of liquid: 4 layers of band particles (r = 1 cm) over the grid's part."""
    return hybrid_slab(tmp_path_factory.mktemp("slab") / "run", frames=2)


def inner_edge_vertices(v: np.ndarray, geo, s: float) -> np.ndarray:
    """Vertices within one particle spacing of the band's inner edge, away from the sides."""
    lo, hi = geo.lower[[0, 2]] + 2 * s, geo.upper[[0, 2]] - 2 * s
    return (np.abs(v[:, 1] - geo.band_bottom) < s) & np.all((v[:, [0, 2]] > lo) & (v[:, [0, 2]] < hi), axis=1)


@pytest.mark.parametrize("jitter", [0.0, 0.3])
def test_union_is_one_closed_surface_without_a_sheet(slab, jitter):
    """The mesh of a hybrid frame is closed (every edge in two triangles), has no vertex at the
    band's inner edge inside the liquid (no internal sheet between band and grid), and encloses
    the slab's volume (band + grid) within 3 %: with the band on the rest lattice and with its
    particles moved off it by up to 0.3 spacings (disordered, as a run leaves them)."""
    seq, geo = slab
    s = 2 * seq.particle_radius
    fr = seq[0]
    moved = fr.position + np.random.default_rng(0).uniform(-jitter, jitter, fr.position.shape) * s
    fr = Frame(0, 0.0, {**fr.attributes, "position": moved.astype(np.float32)}, fr.steps)
    m = reconstruct_frame(fr, seq.particle_radius, SurfaceParams())
    assert set(edge_use_counts(m.triangles)) == {2}
    assert inner_edge_vertices(m.vertices, geo, s).sum() == 0
    assert mesh_volume(m.vertices, m.triangles) == pytest.approx(geo.volume, rel=0.03)


def test_the_band_alone_has_the_sheet(slab):
    """Without the grid's liquid the band is a thin closed shell: its underside is the sheet at
    the inner edge that the union removes (so the check above sees one where it is)."""
    seq, geo = slab
    band = reconstruct_frame(Frame(0, 0.0, seq[0].attributes), seq.particle_radius, SurfaceParams())
    assert inner_edge_vertices(band.vertices, geo, 2 * seq.particle_radius).sum() > 100
    assert mesh_volume(band.vertices, band.triangles) < 0.4 * geo.volume


def test_grid_offset_deeper_than_the_band_leaves_a_gap(slab):
    """The check above can fail: meshing the grid's liquid only from deeper than the band
    (offset 6 diameters, band 4 thick) leaves a layer without liquid under the band -- a sheet
    of vertices at its inner edge and a volume short by more than that layer's."""
    seq, geo = slab
    s = 2 * seq.particle_radius
    m = reconstruct_frame(seq[0], seq.particle_radius, SurfaceParams(grid_offset=12.0))
    assert inner_edge_vertices(m.vertices, geo, s).sum() > 100
    assert mesh_volume(m.vertices, m.triangles) < 0.95 * geo.volume


def test_cli_surface_meshes_the_whole_liquid(slab):
    """`embrun surface` on a hybrid Sequence writes a mesh per frame spanning the whole depth."""
    seq, geo = slab
    res = runner.invoke(app, ["surface", str(seq.path), "--frames", "0:1"])
    assert res.exit_code == 0, res.output
    m = read_surface_mesh(surface_mesh_path(seq.path, 0))
    assert m.vertices[:, 1].min() < geo.lower[1] + seq.particle_radius
    assert m.vertices[:, 1].max() > geo.upper[1] - seq.particle_radius


def grid_side_pixels(view, geo) -> list[tuple[int, int]]:
    """Pixels of the centres of the slab's side faces the camera sees, half way down the
    grid's part (below the band)."""
    y = 0.5 * (geo.lower[1] + geo.band_bottom)
    mid = 0.5 * (geo.lower + geo.upper)
    out = []
    for axis in (0, 2):
        for side, normal in ((geo.lower, -1.0), (geo.upper, 1.0)):
            c = mid.copy()
            c[1], c[axis] = y, side[axis]
            n = np.zeros(3)
            n[axis] = normal
            if n @ (view.camera.eye - c) > 0:
                px, py, _ = view.camera.project(c[None])
                out.append((int(py[0]), int(px[0])))
    return out


def test_render_shows_the_grids_liquid(slab):
    """A rendered hybrid frame has liquid pixels where the grid's part of the slab is (the
    visible side faces below the band), with particles and with the surface mesh; the band's
    particles alone leave those pixels empty."""
    from test_render import liquid_pixels

    from embrun.render.frame import render_frame
    from embrun.render.preview import make_view

    seq, geo = slab
    view = make_view(seq, 192, 144, 1.0)
    fr = seq[0]
    none = np.zeros((0, 3), np.float32)
    empty = render_frame(view, Frame(0, 0.0, {"position": none, "velocity": none}))
    pixels = grid_side_pixels(view, geo)
    assert len(pixels) >= 1
    band_only = liquid_pixels(render_frame(view, Frame(0, 0.0, fr.attributes)), empty)
    particles = liquid_pixels(render_frame(view, fr), empty)
    mesh = reconstruct_frame(fr, seq.particle_radius, SurfaceParams())
    surface = liquid_pixels(render_frame(view, fr, mesh), empty)
    for p in pixels:
        assert particles[p] and surface[p] and not band_only[p]
    assert particles.sum() > 1.3 * band_only.sum()


@pytest.mark.parametrize("fmt", ["ply", "vtk", "usd", "bgeo"])
def test_export_writes_the_particles_of_hybrid_frames(slab, tmp_path, fmt):
    """Every exporter takes hybrid frames: the band's particles are written as they are; VTK
    also writes each frame's grid level set as ImageData (phi to float16's precision, origin,
    cell size), listed in the .pvd as the frame's second part."""
    seq, _ = slab
    paths = export_sequence(seq, fmt, tmp_path)
    fr = seq[0]
    if fmt == "ply":
        cols, _ = read_ply(paths[0])
        assert np.array_equal(np.stack([cols["x"], cols["y"], cols["z"]], 1), fr.position)
    elif fmt == "bgeo":
        assert np.array_equal(read_bgeo(paths[0])["position"], fr.position)
    elif fmt == "usd":
        from pxr import Usd, UsdGeom

        stage = Usd.Stage.Open(str(paths[0]))
        pts = UsdGeom.Points(stage.GetPrimAtPath("/World/Particles"))
        assert np.array_equal(np.asarray(pts.GetPointsAttr().Get(stage.GetStartTimeCode())), fr.position)
    else:
        assert [p.name for p in paths] == ["frame_00000.vtu", "frame_00000_grid.vti", "frame_00001.vtu",
                                           "frame_00001_grid.vti", "hybrid_slab.pvd"]
        assert np.array_equal(read_vtu_points(paths[0])["position"], fr.position)
        grid, stored = read_vti_levelset(paths[1]), decode_levelset(fr)
        np.testing.assert_array_equal(grid.phi, stored.phi)
        np.testing.assert_array_equal(grid.origin, stored.origin)
        assert grid.dx == stored.dx
        assert [f for _, f in read_pvd(paths[-1])] == [p.name for p in paths[:-1]]


def test_info_describes_a_hybrid_sequence(slab):
    """`embrun info` on hybrid frames: exit 0, the band's particle count, the grid's cells and
    cell size, no damaged frame."""
    import json

    import embrun.cli.info  # noqa: F401  (registers the command)

    seq, _ = slab
    res = runner.invoke(app, ["info", str(seq.path), "--json"])
    assert res.exit_code == 0, res.output
    facts = json.loads(res.output)
    assert facts["particles"] == [len(seq[0])] * 2 and "damaged_frames" not in facts
    assert facts["grid_levelset"]["cells"] == [5, 4, 5] and facts["grid_levelset"]["dx"] == pytest.approx(0.08)


@pytest.mark.parametrize("offset, why", [("-1", "must be >= 0"), ("40", "deeper than a frame's grid")])
def test_cli_refuses_a_grid_offset_it_cannot_mesh(slab, offset, why):
    """--grid-offset below 0 (above the grid's own surface), or deeper than the stored level
    set keeps distances (its narrow band of 4 cells, 0.32 m here), exits 2 naming it."""
    seq, _ = slab
    res = runner.invoke(app, ["surface", str(seq.path), "--grid-offset", offset], terminal_width=200)
    assert res.exit_code == EXIT_BAD_INPUT and "--grid-offset" in res.output and why in res.output


def test_a_grid_all_within_the_offset_meshes_the_band_alone(slab):
    """Where the band holds all the liquid (the grid's level set nowhere deeper than the
    offset, as over a shallow flow) the frame is meshed from its band alone, without error."""
    seq, geo = slab
    fr = seq[0]
    shallow = {**fr.steps, "grid_phi": np.maximum(fr.steps["grid_phi"], np.float16(-0.02))}
    m = reconstruct_frame(Frame(0, 0.0, fr.attributes, shallow), seq.particle_radius, SurfaceParams())
    band = reconstruct_frame(Frame(0, 0.0, fr.attributes), seq.particle_radius, SurfaceParams())
    assert len(m.vertices) == len(band.vertices)
    np.testing.assert_array_equal(m.vertices, band.vertices)
