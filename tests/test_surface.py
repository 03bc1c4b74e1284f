"""Surface meshing (splashsurf) of Sequences: geometry, attributes, files, resume, bad frames."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_sequences import falling_sphere
from typer.testing import CliRunner

import embrun.cli.surface  # noqa: F401  (registers the command)
from embrun.cli.common import EXIT_BAD_INPUT, app
from embrun.io.surface_mesh import read_surface_mesh, surface_mesh_path
from embrun.post.surface import SurfaceParams, mesh_sequence, reconstruct_frame

runner = CliRunner()


def mesh_volume(v: np.ndarray, t: np.ndarray) -> float:
    """Signed volume by the divergence theorem (positive for outward-facing triangles)."""
    a, b, c = (v[t[:, k]].astype(np.float64) for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def edge_use_counts(t: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return counts


@pytest.fixture(scope="module")
def ball(tmp_path_factory):
    # R / r = 20: ~4,200 particles on a 2r lattice
    return falling_sphere(tmp_path_factory.mktemp("ball"), frames=1, particle_radius=0.005,
                          radius=0.1)


def test_sphere_mesh_is_closed_with_the_ball_volume(ball):
    fr = ball[0]
    m = reconstruct_frame(fr, ball.particle_radius, SurfaceParams())
    assert len(m.triangles) > 1000
    assert np.all(edge_use_counts(m.triangles) == 2), "mesh has holes or non-manifold edges"
    # each particle stands for one lattice cell (2r)^3 of liquid
    liquid = len(fr) * (2 * ball.particle_radius) ** 3
    assert mesh_volume(m.vertices, m.triangles) == pytest.approx(liquid, rel=0.03)


def test_vertex_attributes_one_per_vertex_and_meaningful(ball):
    fr = ball[0]
    m = reconstruct_frame(fr, ball.particle_radius, SurfaceParams())
    nv = len(m.vertices)
    assert m.normals.shape == (nv, 3) and m.velocity.shape == (nv, 3)
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-3)
    center = fr.position.mean(axis=0)
    outward = np.einsum("ij,ij->i", m.normals, m.vertices - center) > 0
    assert outward.mean() > 0.99
    # the ball moves rigidly (plus 1 cm/s noise): interpolated velocity is the bulk velocity
    bulk = fr.velocity.mean(axis=0)
    assert np.abs(m.velocity - bulk).max() < 0.03


def test_files_written_and_read_back(tmp_path):
    seq = falling_sphere(tmp_path / "s", frames=2)
    assert mesh_sequence(seq) == [0, 1]
    for i in range(2):
        m = read_surface_mesh(surface_mesh_path(seq.path, i))
        obj = surface_mesh_path(seq.path, i, ".obj").read_text().splitlines()
        verts = np.array([[float(w) for w in ln.split()[1:]] for ln in obj if ln.startswith("v ")])
        faces = [ln for ln in obj if ln.startswith("f ")]
        assert verts.shape == m.vertices.shape
        assert np.allclose(verts, m.vertices, atol=1e-6)
        assert len(faces) == len(m.triangles)
        assert sum(ln.startswith("vn ") for ln in obj) == len(m.vertices)


def test_resume_skips_meshed_frames_and_checks_parameters(tmp_path):
    seq = falling_sphere(tmp_path / "s", frames=3)
    assert mesh_sequence(seq) == [0, 1, 2]
    before = surface_mesh_path(seq.path, 0).stat().st_mtime_ns
    surface_mesh_path(seq.path, 1, ".obj").unlink()
    assert mesh_sequence(seq, resume=True) == [1]
    assert surface_mesh_path(seq.path, 0).stat().st_mtime_ns == before
    r = runner.invoke(app, ["surface", str(seq.path), "--resume", "--iso", "0.5"])
    assert r.exit_code == EXIT_BAD_INPUT and "iso=0.6, not iso=0.5" in r.output


@pytest.mark.parametrize("damage", ["corrupt", "missing"])
def test_bad_frame_exits_2_naming_it_and_keeps_earlier_meshes(tmp_path, damage):
    seq = falling_sphere(tmp_path / "s", frames=4)
    if damage == "corrupt":
        seq.frame_path(2).write_bytes(b"not a zip file")
    else:
        seq.frame_path(2).unlink()
    r = runner.invoke(app, ["surface", str(seq.path)])
    assert r.exit_code == EXIT_BAD_INPUT
    assert "frame 2" in r.output and "Traceback" not in r.output
    for i in (0, 1):
        assert read_surface_mesh(surface_mesh_path(seq.path, i)).triangles.shape[0] > 0
    assert not surface_mesh_path(seq.path, 2).exists()


def test_bad_parameter_exits_2(tmp_path):
    seq = falling_sphere(tmp_path / "s", frames=1)
    r = runner.invoke(app, ["surface", str(seq.path), "--cube-size", "0"])
    assert r.exit_code == EXIT_BAD_INPUT and "cube_size" in r.output
