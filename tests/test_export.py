"""Exports (PLY, VTK, USD, BGEO): read back equal to the Sequence, independent readers,
frame selection, and output folders that never lose other people's files."""

from __future__ import annotations

import gzip
import subprocess
import sys

import numpy as np
import pytest
from synthetic_sequences import falling_sphere
from typer.testing import CliRunner

import embrun.cli.export  # noqa: F401  (registers the command)
from embrun.cli.common import EXIT_BAD_INPUT, app
from embrun.io.bgeo import read_bgeo
from embrun.io.export_ply import read_ply
from embrun.io.export_vtk import read_pvd, read_vtu_points
from embrun.io.exporters import export_sequence
from embrun.io.surface_mesh import read_surface_mesh, surface_mesh_path
from embrun.post.surface import mesh_sequence

runner = CliRunner()


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    return falling_sphere(tmp_path_factory.mktemp("seq") / "out", frames=3)


def test_ply_reads_back_equal(seq, tmp_path):
    paths = export_sequence(seq, "ply", tmp_path)
    assert [p.name for p in paths] == [f"frame_{i:05d}.ply" for i in range(3)]
    for i, p in enumerate(paths):
        fr = seq[i]
        cols, faces = read_ply(p)
        assert faces is None
        assert np.array_equal(np.stack([cols["x"], cols["y"], cols["z"]], 1), fr.position)
        assert np.array_equal(np.stack([cols["vx"], cols["vy"], cols["vz"]], 1), fr.velocity)
        for name in ("density", "id", "mass"):
            assert np.array_equal(cols[name], fr[name])


def test_vtk_reads_back_equal_with_times(seq, tmp_path):
    paths = export_sequence(seq, "vtk", tmp_path)
    pvd = paths[-1]
    assert pvd.suffix == ".pvd"
    entries = read_pvd(pvd)
    assert [t for t, _ in entries] == [seq[i].time for i in range(3)]
    for i, (_, name) in enumerate(entries):
        back = read_vtu_points(tmp_path / name)
        for key, arr in seq[i].attributes.items():
            assert np.array_equal(back[key], arr), key


def test_bgeo_positions_identical(seq, tmp_path):
    paths = export_sequence(seq, "bgeo", tmp_path)
    for i, p in enumerate(paths):
        back = read_bgeo(p)
        fr = seq[i]
        assert back["position"].dtype == np.float32
        assert np.array_equal(back["position"], fr.position)
        assert np.array_equal(back["velocity"], fr.velocity)
        assert np.array_equal(back["id"], fr["id"])
        assert np.array_equal(back["pscale"], np.full(len(fr), seq.particle_radius, np.float32))
    gz = tmp_path / "f.bgeo.gz"
    gz.write_bytes(gzip.compress(paths[0].read_bytes()))
    assert np.array_equal(read_bgeo(gz)["position"], seq[0].position)


def _splashsurf_vertices(path, out_obj, radius):
    """Mesh a particle file with the splashsurf CLI (its own PLY/VTU/BGEO readers)."""
    code = ("import sys, pysplashsurf; pysplashsurf.run_splashsurf(['splashsurf', 'reconstruct',"
            f" sys.argv[1], '-r={radius}', '-l=2.0', '-c=0.5', '-q', '-o', sys.argv[2]])")
    subprocess.run([sys.executable, "-c", code, str(path), str(out_obj)], check=True,
                   capture_output=True, timeout=120)
    return sum(1 for ln in out_obj.read_text().splitlines() if ln.startswith("v "))


@pytest.mark.parametrize("fmt", ["ply", "vtk", "bgeo"])
def test_splashsurf_reads_our_files_as_the_same_particles(seq, tmp_path, fmt):
    import pysplashsurf

    path = export_sequence(seq, fmt, tmp_path / fmt, frames=[1])[0]
    mesh, _ = pysplashsurf.reconstruction_pipeline(
        seq[1].position, particle_radius=seq.particle_radius, smoothing_length=2.0,
        cube_size=0.5)
    assert _splashsurf_vertices(path, tmp_path / "m.obj", seq.particle_radius) == mesh.nvertices


def test_usd_stage_time_samples_counts_and_fps(tmp_path):
    from pxr import Usd, UsdGeom

    seq = falling_sphere(tmp_path / "s", frames=3, fps=24.0, up_axis="z")
    mesh_sequence(seq)
    (path,) = export_sequence(seq, "usd", tmp_path / "usd")
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == 24.0 and stage.GetFramesPerSecond() == 24.0
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    pts = UsdGeom.Points(stage.GetPrimAtPath("/World/Particles"))
    codes = [seq[i].time * 24.0 for i in range(3)]
    assert pts.GetPointsAttr().GetTimeSamples() == pytest.approx(codes)
    assert stage.GetStartTimeCode() == codes[0] and stage.GetEndTimeCode() == pytest.approx(codes[-1])
    for i, tc in enumerate(codes):
        fr = seq[i]
        assert np.array_equal(np.asarray(pts.GetPointsAttr().Get(tc)), fr.position)
        assert np.array_equal(np.asarray(pts.GetVelocitiesAttr().Get(tc)), fr.velocity)
        assert np.allclose(np.asarray(pts.GetWidthsAttr().Get(tc)), 2 * seq.particle_radius)
        dens = UsdGeom.PrimvarsAPI(pts).GetPrimvar("density")
        assert dens.GetInterpolation() == UsdGeom.Tokens.vertex
        assert np.array_equal(np.asarray(dens.Get(tc)), fr.density)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Surface"))
    assert mesh.GetPointsAttr().GetTimeSamples() == pytest.approx(codes)
    for i, tc in enumerate(codes):
        m = read_surface_mesh(surface_mesh_path(seq.path, i))
        assert len(mesh.GetPointsAttr().Get(tc)) == len(m.vertices)
        assert np.array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get(tc)),
                              m.triangles.reshape(-1))
        assert len(mesh.GetNormalsAttr().Get(tc)) == len(m.vertices)


@pytest.mark.parametrize("fmt", ["ply", "vtk", "usd", "bgeo"])
def test_cli_export_each_format_and_frame_range(seq, tmp_path, fmt):
    out = tmp_path / fmt
    r = runner.invoke(app, ["export", str(seq.path), "--format", fmt, "--output", str(out),
                            "--frames", "1:3"])
    assert r.exit_code == 0, r.output
    files = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    if fmt in ("ply", "bgeo"):
        assert files == [f"frame_00001.{fmt}", f"frame_00002.{fmt}"]
    elif fmt == "vtk":
        assert files == ["falling_sphere.pvd", "frame_00001.vtu", "frame_00002.vtu"]
    else:
        assert files == ["falling_sphere.usdc"]


def test_cli_never_overwrites_files_it_did_not_write(seq, tmp_path):
    out = tmp_path / "mixed"
    out.mkdir()
    (out / "frame_00001.ply").write_text("someone's scan")
    r = runner.invoke(app, ["export", str(seq.path), "--output", str(out)])
    assert r.exit_code == EXIT_BAD_INPUT and "frame_00001.ply" in r.output
    assert (out / "frame_00001.ply").read_text() == "someone's scan"
    assert not (out / "frame_00000.ply").exists()
    # our own files from an earlier export are replaced without complaint
    own = tmp_path / "own"
    for _ in range(2):
        assert runner.invoke(app, ["export", str(seq.path), "--output", str(own)]).exit_code == 0


@pytest.mark.parametrize("args, needle", [(["--format", "obj"], "--format"),
                                          (["--frames", "x:y"], "--frames"),
                                          (["--frames", "7:9"], "--frames")])
def test_cli_bad_options_exit_2(seq, tmp_path, args, needle):
    r = runner.invoke(app, ["export", str(seq.path), "--output", str(tmp_path), *args])
    assert r.exit_code == EXIT_BAD_INPUT and needle in r.output


def test_cli_corrupt_frame_exits_2_and_keeps_earlier_exports(tmp_path):
    s = falling_sphere(tmp_path / "s", frames=3)
    s.frame_path(1).write_bytes(b"garbage")
    r = runner.invoke(app, ["export", str(s.path), "--format", "bgeo"])
    assert r.exit_code == EXIT_BAD_INPUT and "frame 1" in r.output
    assert np.array_equal(read_bgeo(s.path / "export/bgeo/frame_00000.bgeo")["position"],
                          s[0].position)
