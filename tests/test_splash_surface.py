"""Surface meshes of an `embrun splash` output: the bulk (kind FLUID) meshed alone, at its radius,
and moved along the normals by the stored wave heights where the surface faces up."""

from __future__ import annotations

import numpy as np
from typer.testing import CliRunner

import embrun.cli.surface  # noqa: F401  (registers the command)
from embrun.cli.common import app
from embrun.io.sequence import Frame
from embrun.io.sequence_writer import SequenceMeta, SequenceWriter
from embrun.io.surface_mesh import read_surface_mesh, surface_mesh_path
from embrun.particles import ParticleKind
from embrun.splash.surface_waves import stored_waves

runner = CliRunner()
R = 0.01                 # the pool's particle radius
CELL = 0.02              # the wave grid's cell
TOP = 0.1                # the pool's particles fill y in [0, TOP]
SLOPE = 0.01             # h = SLOPE (x - 0.2): linear, so bilinear sampling is exact


def pool_with_waves(path):
    """A pool at rest (a lattice of spacing 2R) with a few small splash particles above it,
    and a linear wave height field over its whole extent stored in the frame's steps."""
    k = np.arange(R, 0.4, 2 * R)
    g = np.stack(np.meshgrid(k, np.arange(R, TOP, 2 * R), k, indexing="ij"), -1).reshape(-1, 3)
    fine = np.array([[0.2, 0.3, 0.2], [0.25, 0.32, 0.2]])
    pos = np.concatenate([g, fine]).astype(np.float32)
    n = len(pos)
    kind = np.full(n, int(ParticleKind.FLUID), np.int32)
    kind[-2:] = int(ParticleKind.SPLASH)
    radius = np.full(n, R, np.float32)
    radius[-2:] = R / 16 ** (1 / 3)
    xs = (np.arange(20) + 0.5) * CELL
    height = np.repeat((SLOPE * (xs - 0.2))[:, None], 20, axis=1).astype(np.float32)
    meta = SequenceMeta(scene={}, solver="synthetic", fps=30.0, particle_radius=R,
                        domain={"min": [0.0, 0.0, 0.0], "max": [0.4, 0.4, 0.4]}, up_axis="y",
                        attributes=["position", "velocity", "id", "kind", "radius"])
    writer = SequenceWriter.create(path, meta)
    writer.write_frame(Frame(index=0, time=0.0, step=0, attributes={
        "position": pos, "velocity": np.zeros((n, 3), np.float32), "id": np.arange(n, dtype=np.int64),
        "kind": kind, "radius": radius},
        steps={"splash_wave_height": height, "splash_wave_grid": np.array([0.0, 0.0, CELL]),
               "splash_wave_active": np.ones((20, 20), np.uint8)}))
    return writer.sequence()


def test_stored_waves_sample_the_stored_heights(tmp_path):
    """The height field rebuilt from a frame's steps has the stored grid and gives the stored
    (linear) heights back between cell centres."""
    seq = pool_with_waves(tmp_path / "pool")
    w = stored_waves(seq[0].steps)
    assert w.shape == (20, 20)
    xz = np.array([[0.1, 0.2], [0.31, 0.05]])
    np.testing.assert_allclose(w.sample(xz), SLOPE * (xz[:, 0] - 0.2), atol=1e-9)


def test_surface_of_splash_output_is_displaced_by_the_waves_where_it_faces_up(tmp_path):
    """`embrun surface` on a splash output: the splash particles (above the pool) are not in
    the mesh; where the normal points up (away from the walls) the vertices move along it by
    the wave height h(x) (to float32 rounding); where it points sideways they stay put."""
    seq = pool_with_waves(tmp_path / "pool")
    assert runner.invoke(app, ["surface", str(seq.path), "--no-waves"]).exit_code == 0
    flat = read_surface_mesh(surface_mesh_path(seq.path, 0))
    r = runner.invoke(app, ["surface", str(seq.path)])
    assert r.exit_code == 0, r.output
    waved = read_surface_mesh(surface_mesh_path(seq.path, 0))
    assert flat.vertices.max(axis=0)[1] < TOP + 2 * R        # nothing of the splash particles
    assert flat.vertices.shape == waved.vertices.shape
    n = flat.normals / np.linalg.norm(flat.normals, axis=1, keepdims=True)
    x = flat.vertices[:, 0]
    inside = (x > 0.05) & (x < 0.35) & (flat.vertices[:, 2] > 0.05) & (flat.vertices[:, 2] < 0.35)
    up = inside & (n[:, 1] > 0.8)
    assert up.sum() > 100
    expected = flat.vertices[up] + n[up] * (SLOPE * (x[up] - 0.2))[:, None]
    np.testing.assert_allclose(waved.vertices[up], expected, atol=2e-6)
    assert np.abs(SLOPE * (x[up] - 0.2)).max() > 1e-3                        # it did move
    side = np.abs(n[:, 1]) < 0.5
    assert side.sum() > 50
    np.testing.assert_array_equal(waved.vertices[side], flat.vertices[side])
