"""Geometry: mesh loaders, signed distances, particle sampling, scene geometry checks."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from embrun.geometry.mesh import (
    GeometryError,
    TriangleMesh,
    box_mesh,
    load_mesh,
    load_shape_mesh,
    save_mesh,
    sphere_mesh,
    warp_mesh,
)
from embrun.geometry.sampling import (
    sample_domain_walls,
    sample_fluids,
    sample_obstacles,
    sample_surface,
    sample_volume,
)
from embrun.geometry.sdf import combined_solid_sdf, sdf_grid, signed_distance
from embrun.scene import (
    BoxShape,
    Domain,
    FluidBox,
    FluidMesh,
    FluidSphere,
    MeshShape,
    Scene,
    SceneError,
    SphereShape,
    load_scene,
    scene_from_dict,
)

REPO = Path(__file__).resolve().parents[1]
RNG = np.random.default_rng(1234)


def nearest(a: np.ndarray, b: np.ndarray, skip_self: bool = False) -> np.ndarray:
    """Distance from each point of a to its nearest point of b (brute force, chunked)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    out = np.empty(len(a))
    for i in range(0, len(a), 256):
        d2 = ((a[i : i + 256, None, :] - b[None, :, :]) ** 2).sum(-1)
        if skip_self:
            d2[np.arange(len(d2)), np.arange(i, i + len(d2))] = np.inf
        out[i : i + 256] = np.sqrt(d2.min(axis=1))
    return out


def random_mesh_surface_points(mesh: TriangleMesh, n: int) -> np.ndarray:
    area = mesh.face_areas()
    f = RNG.choice(len(area), size=n, p=area / area.sum())
    u, v = RNG.random(n), RNG.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = mesh.triangles()[f]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def inscribed_radius(mesh: TriangleMesh, center) -> float:
    """Smallest distance from the centre to a face plane (sphere tessellation error bound)."""
    t = mesh.triangles() - np.asarray(center)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return float(np.abs(np.einsum("ij,ij->i", n, t[:, 0])).min())


# --------------------------------------------------------------------------- meshes


def test_generators_are_closed_with_expected_volume():
    box = box_mesh((0, 0, 0), (1, 2, 3))
    assert box.is_closed() and box.volume() == pytest.approx(6.0, rel=1e-12)
    lo, hi = box.bounds()
    np.testing.assert_allclose(lo, 0) and np.testing.assert_allclose(hi, (1, 2, 3))
    for sub in (1, 2, 3):
        s = sphere_mesh((1, 2, 3), 0.5, sub)
        assert s.is_closed() and len(s.faces) == 20 * 4**sub
        exact = 4 / 3 * math.pi * 0.5**3
        r_in = inscribed_radius(s, (1, 2, 3))
        assert 4 / 3 * math.pi * r_in**3 < s.volume() < exact


@pytest.mark.parametrize(
    "name,binary", [("m.obj", False), ("m.stl", False), ("m.stl", True), ("m.ply", False), ("m.ply", True)]
)
@pytest.mark.parametrize("which", ["box", "sphere"])
def test_loader_round_trip(tmp_path, name, binary, which):
    mesh = box_mesh((-1, 0, 2), (0.5, 1, 3)) if which == "box" else sphere_mesh((0.1, 0.2, 0.3), 0.7, 2)
    path = tmp_path / name
    save_mesh(mesh, path, binary=binary)
    back = load_mesh(path)
    assert back.is_closed()
    assert len(back.vertices) == len(mesh.vertices)  # STL corners welded back
    assert len(back.faces) == len(mesh.faces)
    assert back.volume() == pytest.approx(mesh.volume(), rel=1e-6)  # STL binary is float32
    moved = load_mesh(path, scale=2.0, translate=(1, 1, 1))
    assert moved.volume() == pytest.approx(8 * mesh.volume(), rel=1e-6)
    np.testing.assert_allclose(moved.bounds()[0], 2 * back.bounds()[0] + 1, atol=1e-6)


def test_obj_polygons_texture_normal_and_negative_indices(tmp_path):
    text = """# unit cube as quads with v/vt/vn and v//vn indices
o cube
v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1
vt 0 0\nvn 0 0 1
f 1/1/1 4/1/1 3/1/1 2/1/1
f 5//1 6//1 7//1 8//1
f 1 2 6 5
f -5 -1 -2 -6
f 2 3 7 6
f 1 5 8 4
"""
    p = tmp_path / "cube.obj"
    p.write_text(text)
    m = load_mesh(p)
    assert len(m.faces) == 12 and m.is_closed()
    assert m.volume() == pytest.approx(1.0)


def test_ply_extra_properties_and_mixed_polygons(tmp_path):
    box = box_mesh((0, 0, 0), (2, 1, 1))
    v = box.vertices
    quads = [(0, 4, 6, 2), (1, 3, 7, 5), (0, 1, 5, 4), (2, 6, 7, 3)]
    tris = [(0, 2, 3), (0, 3, 1), (4, 5, 7), (4, 7, 6)]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment mixed\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\n"
        f"element face {len(quads) + len(tris)}\nproperty list uchar uint vertex_indices\n"
        "property int flags\nend_header\n"
    )
    body = b""
    for x, y, z in v:
        body += np.array([x, y, z], "<f4").tobytes() + np.uint8(7).tobytes()
    for poly in quads + tris:
        body += np.uint8(len(poly)).tobytes() + np.array(poly, "<u4").tobytes() + np.int32(0).tobytes()
    p = tmp_path / "mixed.ply"
    p.write_bytes(header.encode() + body)
    m = load_mesh(p)
    assert len(m.faces) == 12 and m.is_closed() and m.volume() == pytest.approx(2.0, rel=1e-6)
    # the same as ascii
    lines = [header.replace("binary_little_endian", "ascii")]
    lines += [f"{x} {y} {z} 7" for x, y, z in v]
    lines += [f"{len(q)} {' '.join(map(str, q))} 0" for q in quads + tris]
    p2 = tmp_path / "mixed_ascii.ply"
    p2.write_text(lines[0] + "\n".join(lines[1:]) + "\n")
    assert load_mesh(p2).volume() == pytest.approx(2.0, rel=1e-9)


def test_inside_out_mesh_is_flipped(tmp_path):
    box = box_mesh((0, 0, 0), (1, 1, 1))
    save_mesh(TriangleMesh(box.vertices, box.faces[:, ::-1]), tmp_path / "inv.obj")
    assert load_mesh(tmp_path / "inv.obj").volume() == pytest.approx(1.0)


def test_open_and_inconsistent_meshes_refused(tmp_path):
    box = box_mesh((0, 0, 0), (1, 1, 1))
    save_mesh(TriangleMesh(box.vertices, box.faces[1:]), tmp_path / "open.obj")
    with pytest.raises(GeometryError, match=r"mesh 'open.obj' is not closed: 3 boundary edges; .*watertight"):
        load_mesh(tmp_path / "open.obj")
    faces = box.faces.copy()
    faces[0] = faces[0, ::-1]
    bad = TriangleMesh(box.vertices, faces)
    assert not bad.is_closed() and bad.open_edge_count() == 3
    save_mesh(bad, tmp_path / "flip.stl")
    with pytest.raises(GeometryError, match="'flip.stl' is not closed"):
        load_mesh(tmp_path / "flip.stl")
    assert load_mesh(tmp_path / "open.obj", require_closed=False).open_edge_count() == 3


def test_missing_malformed_and_empty_files_refused(tmp_path):
    with pytest.raises(GeometryError, match="does not exist"):
        load_mesh(tmp_path / "nope.obj")
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 zero\n")
    with pytest.raises(GeometryError, match="'bad.obj': malformed OBJ at line 2"):
        load_mesh(tmp_path / "bad.obj")
    (tmp_path / "idx.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(GeometryError, match="'idx.obj': a face refers to a vertex"):
        load_mesh(tmp_path / "idx.obj")
    (tmp_path / "pts.obj").write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(GeometryError, match="'pts.obj' has no triangles"):
        load_mesh(tmp_path / "pts.obj")
    (tmp_path / "junk.stl").write_bytes(b"\x00" * 100)
    with pytest.raises(GeometryError, match="'junk.stl': not a valid STL"):
        load_mesh(tmp_path / "junk.stl")
    (tmp_path / "short.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 8\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n" + b"\x00" * 10
    )
    with pytest.raises(GeometryError, match="'short.ply': malformed or truncated"):
        load_mesh(tmp_path / "short.ply")
    (tmp_path / "m.dae").write_text("x")
    with pytest.raises(GeometryError, match="unknown format '.dae'"):
        load_mesh(tmp_path / "m.dae")


def test_shape_mesh_cache_follows_file(tmp_path):
    p = tmp_path / "b.obj"
    save_mesh(box_mesh((0, 0, 0), (1, 1, 1)), p)
    shape = MeshShape(path=str(p), scale=2.0)
    a = load_shape_mesh(shape)
    assert load_shape_mesh(MeshShape(path=str(p), scale=2.0)) is a
    assert a.volume() == pytest.approx(8.0)
    save_mesh(box_mesh((0, 0, 0), (1, 1, 3)), p)
    assert load_shape_mesh(shape).volume() == pytest.approx(24.0)


def test_example_ramp_mesh():
    ramp = load_mesh(REPO / "scenes" / "meshes" / "ramp.obj")
    assert ramp.is_closed() and ramp.volume() == pytest.approx(0.1)
    assert warp_mesh(ramp, "cpu") is warp_mesh(ramp, "cpu")


# --------------------------------------------------------------------------- signed distance


def box_sdf_numpy(p, lo, hi):
    c, h = (np.add(lo, hi)) / 2, (np.subtract(hi, lo)) / 2
    q = np.abs(p - c) - h
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def test_signed_distance_box_and_sphere_analytic():
    p = RNG.uniform(-1, 2, (3000, 3))
    box = FluidBox(min=(0, 0.2, 0.1), max=(1, 0.7, 0.4))
    np.testing.assert_allclose(signed_distance(box, p), box_sdf_numpy(p, box.min, box.max), atol=1e-5)
    # a few hand-checked values: centre, face, edge region
    d = signed_distance(box, np.array([[0.5, 0.45, 0.25], [1.5, 0.45, 0.25], [1.3, 1.1, 0.25]]))
    np.testing.assert_allclose(d, [-0.15, 0.5, 0.5], atol=1e-6)
    sph = SphereShape(center=(0.3, 0.4, 0.5), radius=0.25)
    np.testing.assert_allclose(signed_distance(sph, p), np.linalg.norm(p - sph.center, axis=1) - 0.25, atol=1e-5)
    walls = Domain(min=(0, 0, 0), max=(1, 1, 1))
    np.testing.assert_allclose(signed_distance(walls, [[0.1, 0.5, 0.5], [1.2, 0.5, 0.5]]), [0.1, -0.2], atol=1e-6)


def test_signed_distance_mesh_sphere_matches_analytic(tmp_path):
    c, r = np.array([0.5, 0.5, 0.5]), 0.3
    mesh = sphere_mesh(c, r, 3)
    save_mesh(mesh, tmp_path / "s.ply")
    err = r - inscribed_radius(mesh, c)  # tessellation error
    p = RNG.uniform(0, 1, (4000, 3))
    exact = np.linalg.norm(p - c, axis=1) - r
    d = signed_distance(FluidMesh(path=str(tmp_path / "s.ply")), p)
    assert np.abs(d - exact).max() <= err + 1e-5
    away = np.abs(exact) > err
    assert np.array_equal(np.sign(d[away]), np.sign(exact[away]))


def test_sdf_grid_and_combined_solid(tmp_path):
    sph = SphereShape(center=(0.5, 0.5, 0.5), radius=0.2)
    origin, h, dims = (0.0, 0.0, 0.0), 0.1, (10, 8, 6)
    g = sdf_grid(sph, origin, h, dims).numpy()
    assert g.shape == dims
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in dims], indexing="ij"), -1).reshape(-1, 3)
    centres = np.asarray(origin) + (idx + 0.5) * h
    np.testing.assert_allclose(g.reshape(-1), signed_distance(sph, centres), atol=1e-6)
    scene = Scene(
        domain=Domain(min=(0, 0, 0), max=(1, 0.8, 0.6)),
        fluids=[FluidBox(min=(0, 0, 0), max=(0.2, 0.2, 0.2))],
        obstacles=[sph],
    )
    s = combined_solid_sdf(scene, origin, h, dims).numpy().reshape(-1)
    walls = -box_sdf_numpy(centres, (0, 0, 0), (1, 0.8, 0.6))
    np.testing.assert_allclose(s, np.minimum(walls, signed_distance(sph, centres)), atol=1e-6)
    open_scene = scene.model_copy(update={"domain": Domain(max=(1, 0.8, 0.6), walls=False), "obstacles": []})
    assert combined_solid_sdf(open_scene, origin, h, dims).numpy().min() >= 1e5


@pytest.mark.cuda
def test_signed_distance_cuda_matches_cpu(tmp_path):
    save_mesh(sphere_mesh((0, 0, 0), 1.0, 2), tmp_path / "s.stl")
    p = RNG.uniform(-2, 2, (2000, 3))
    for shape in (BoxShape(min=(-1, -1, -1), max=(1, 0, 1)), MeshShape(path=str(tmp_path / "s.stl"))):
        np.testing.assert_allclose(signed_distance(shape, p, "cuda:0"), signed_distance(shape, p), atol=1e-5)


# --------------------------------------------------------------------------- sampling


def test_sample_volume_box_exact():
    d = 0.02
    pts = sample_volume(FluidBox(min=(0.1, 0, 0), max=(0.5, 0.2, 0.1)), d)
    assert pts.dtype == np.float32 and pts.shape == (20 * 10 * 5, 3)
    assert len(pts) * d**3 == pytest.approx(0.4 * 0.2 * 0.1)
    np.testing.assert_allclose(pts.min(axis=0), (0.11, 0.01, 0.01), atol=1e-6)
    np.testing.assert_allclose(pts.max(axis=0), (0.49, 0.19, 0.09), atol=1e-6)
    # not a multiple of the spacing: round(a / d) points per axis
    assert len(sample_volume(BoxShape(min=(0, 0, 0), max=(0.108, 0.1, 0.1)), d)) == 5 * 5 * 5


def test_sample_volume_sphere_and_mesh_volume(tmp_path):
    d = 0.02
    sph = FluidSphere(center=(0.5, 0.5, 0.5), radius=0.15)
    exact = 4 / 3 * math.pi * 0.15**3
    pts = sample_volume(sph, d)
    assert len(pts) * d**3 == pytest.approx(exact, rel=0.03)
    assert np.all(np.linalg.norm(pts - 0.5, axis=1) < 0.15)
    mesh = sphere_mesh((0.5, 0.5, 0.5), 0.15, 3)
    save_mesh(mesh, tmp_path / "s.obj")
    mpts = sample_volume(MeshShape(path=str(tmp_path / "s.obj")), d)
    assert len(mpts) * d**3 == pytest.approx(mesh.volume(), rel=0.03)


def test_sample_volume_jitter_deterministic_and_bounded():
    box = BoxShape(min=(0, 0, 0), max=(0.2, 0.2, 0.2))
    base = sample_volume(box, 0.02)
    a = sample_volume(box, 0.02, jitter=0.2, seed=3)
    assert np.array_equal(a, sample_volume(box, 0.02, jitter=0.2, seed=3))
    assert not np.array_equal(a, sample_volume(box, 0.02, jitter=0.2, seed=4))
    off = np.abs(a - base)
    assert off.max() <= 0.1 * 0.02 + 1e-7 and off.max() > 0.05 * 0.02


def _check_surface(pts, truth_points, d, on_surface):
    nn = nearest(pts, pts, skip_self=True)
    assert np.mean((nn > 0.5 * d) & (nn < 1.5 * d)) >= 0.95, (nn.min() / d, nn.max() / d)
    assert nn.min() > 0.3 * d  # no duplicates or clumps
    assert nearest(truth_points, pts).max() < d  # no hole wider than the spacing
    assert np.abs(on_surface).max() < 1e-5


def test_sample_surface_box():
    d = 0.03
    box = BoxShape(min=(0, 0, 0), max=(0.3, 0.2, 0.1))
    pts = sample_surface(box, d)
    assert pts.dtype == np.float32
    assert len(np.unique(pts, axis=0)) == len(pts)
    truth = RNG.uniform(box.min, box.max, (4000, 3))
    axis, side = RNG.integers(0, 3, 4000), RNG.integers(0, 2, 4000)
    truth[np.arange(4000), axis] = np.where(side, np.take(box.max, axis), np.take(box.min, axis))
    _check_surface(pts, truth, d, signed_distance(box, pts))
    # all 8 corners are sampled
    corners = box_mesh(box.min, box.max).vertices
    assert nearest(corners, pts).max() < 1e-6


def test_sample_surface_sphere():
    d = 0.02
    sph = SphereShape(center=(0.2, 0.3, 0.4), radius=0.15)
    pts = sample_surface(sph, d)
    u = RNG.normal(size=(4000, 3))
    truth = np.asarray(sph.center) + 0.15 * u / np.linalg.norm(u, axis=1, keepdims=True)
    _check_surface(pts, truth, d, signed_distance(sph, pts))
    assert len(pts) * 0.5 * math.sqrt(3) * d**2 == pytest.approx(4 * math.pi * 0.15**2, rel=0.05)


@pytest.mark.parametrize("which", ["sphere", "ramp"])
def test_sample_surface_mesh(tmp_path, which):
    d = 0.04
    if which == "sphere":
        mesh = sphere_mesh((0, 0, 0), 0.2, 4)  # triangles much smaller than the spacing
        save_mesh(mesh, tmp_path / "m.stl")
        shape = MeshShape(path=str(tmp_path / "m.stl"))
    else:
        shape = MeshShape(path=str(REPO / "scenes/meshes/ramp.obj"), scale=0.5)
        mesh = load_shape_mesh(shape)  # a few large triangles with sharp edges
    pts = sample_surface(shape, d)
    _check_surface(pts, random_mesh_surface_points(mesh, 4000), d, signed_distance(shape, pts))


def test_sample_domain_walls_and_obstacles():
    d = 0.05
    dom = Domain(min=(0, 0, 0), max=(1, 0.5, 0.5))
    walls = sample_domain_walls(dom, d)
    assert len(walls) == 21 * 11 * 11 - 19 * 9 * 9
    assert np.abs(signed_distance(dom, walls)).max() < 1e-6
    two = sample_domain_walls(dom, d, layers=2)
    outer = BoxShape(min=(-d, -d, -d), max=(1 + d, 0.5 + d, 0.5 + d))
    assert len(two) == len(walls) + 23 * 13 * 13 - 21 * 11 * 11
    assert np.abs(np.minimum(np.abs(signed_distance(dom, two)), np.abs(signed_distance(outer, two)))).max() < 1e-6
    scene = Scene(
        domain=dom,
        fluids=[FluidBox(min=(0, 0, 0), max=(0.2, 0.2, 0.2))],
        obstacles=[
            BoxShape(min=(0.8, -0.2, 0.1), max=(1.3, 0.3, 0.3)),
            SphereShape(center=(0.5, 0.1, 0.25), radius=0.1),
        ],
    )
    pts = sample_obstacles(scene, d)
    assert signed_distance(dom, pts).min() > -1e-5  # obstacle parts outside the walls dropped
    for obs in scene.obstacles:  # both obstacles are represented
        assert (np.abs(signed_distance(obs, pts)) < 1e-5).sum() > 10
    no_walls = scene.model_copy(update={"domain": Domain(min=dom.min, max=dom.max, walls=False)})
    free = sample_obstacles(no_walls, d)  # no walls: nothing is clipped, no wall points
    assert free[:, 1].min() == pytest.approx(-0.2) and nearest(walls[:50], free).min() > 1e-3


def test_sample_fluids_respects_obstacles_walls_and_overlaps():
    d = 0.02
    scene = Scene(
        domain=Domain(min=(0, 0, 0), max=(0.6, 0.4, 0.3)),
        fluids=[
            FluidBox(min=(0, 0, 0), max=(0.3, 0.2, 0.3), velocity=(1, 0, 0)),
            FluidSphere(center=(0.3, 0.2, 0.15), radius=0.1, velocity=(0, -1, 0)),
        ],
        obstacles=[BoxShape(min=(0.45, 0, 0), max=(0.6, 0.1, 0.3))],
    )
    pos, vel = sample_fluids(scene, d)
    assert pos.dtype == np.float32 and vel.dtype == np.float32 and pos.shape == vel.shape
    n_box = 15 * 10 * 15
    np.testing.assert_array_equal(vel[:n_box], np.tile([1, 0, 0], (n_box, 1)))
    assert np.all(vel[n_box:] == (0, -1, 0)) and len(pos) > n_box
    assert nearest(pos, pos, skip_self=True).min() >= d * (1 - 1e-4)  # overlaps de-duplicated
    assert signed_distance(scene.domain, pos).min() >= 0.5 * d * (1 - 1e-3)
    assert signed_distance(scene.obstacles[0], pos).min() >= 0.5 * d * (1 - 1e-3)
    # a fluid cut by the obstacle keeps its free part only
    cut = scene.model_copy(update={"fluids": [FluidBox(min=(0.3, 0, 0), max=(0.6, 0.2, 0.3))], "obstacles": []})
    assert len(sample_fluids(cut, d)[0]) == 15 * 10 * 15


# --------------------------------------------------------------------------- scene checks


def _scene(**kw):
    data = {
        "domain": {"min": [0, 0, 0], "max": [1, 1, 1]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.4, 0.4, 0.4]}],
    }
    data.update(kw)
    return data


def test_check_accepts_touching_and_separate_solids(tmp_path):
    save_mesh(sphere_mesh((0.7, 0.3, 0.5), 0.15, 2), tmp_path / "rock.obj")
    scene = scene_from_dict(
        _scene(
            obstacles=[
                {"shape": "box", "min": [0.4, 0, 0], "max": [0.6, 0.3, 1]},  # touches the fluid
                {"shape": "sphere", "center": [0.2, 0.6, 0.2], "radius": 0.2},  # touches from above
                {"shape": "mesh", "path": str(tmp_path / "rock.obj")},
            ]
        )
    )
    assert len(scene.obstacles) == 3


@pytest.mark.parametrize(
    "obstacle,pattern",
    [
        (
            {"shape": "sphere", "center": [0.5, 0.5, 0.5], "radius": 0.2},
            r"fluids.0 \(box\) overlaps obstacles.1 \(sphere\)",
        ),
        ({"shape": "box", "min": [0.3, 0.3, 0.3], "max": [0.5, 0.5, 0.5]}, r"overlaps obstacles.1 \(box\)"),
        (
            {"shape": "box", "min": [1.0, 0, 0], "max": [1.5, 0.5, 0.5]},
            r"obstacles.1 \(box\).*entirely outside the domain",
        ),
    ],
)
def test_check_refuses_overlap_and_outside(obstacle, pattern):
    far = {"shape": "sphere", "center": [0.8, 0.8, 0.8], "radius": 0.1}
    with pytest.raises(SceneError, match=pattern) as e:
        scene_from_dict(_scene(obstacles=[far, obstacle]), source="s.json")
    assert str(e.value).startswith("s.json: ")
    if "overlaps" in pattern:
        assert "liquid must not start inside a solid" in str(e.value)


def test_check_mesh_overlap_sampled(tmp_path):
    save_mesh(box_mesh((0.35, 0.35, 0.35), (0.6, 0.6, 0.6)), tmp_path / "cube.ply")
    with pytest.raises(SceneError, match=r"fluids.0 \(box\) overlaps obstacles.0 \(mesh\)"):
        scene_from_dict(_scene(obstacles=[{"shape": "mesh", "path": str(tmp_path / "cube.ply")}]))
    # bounds overlap but the sphere mesh does not reach into the fluid box corner
    save_mesh(sphere_mesh((0.62, 0.62, 0.62), 0.3, 3), tmp_path / "ball.ply")
    scene_from_dict(_scene(obstacles=[{"shape": "mesh", "path": str(tmp_path / "ball.ply")}]))


def test_check_mesh_files_and_mesh_fluid_outside(tmp_path):
    with pytest.raises(GeometryError, match=r"s.toml: obstacles.0 \(mesh\): mesh file .*missing.obj' does not exist"):
        scene_from_dict(_scene(obstacles=[{"shape": "mesh", "path": str(tmp_path / "missing.obj")}]), "s.toml")
    box = box_mesh((0, 0, 0), (0.3, 0.3, 0.3))
    save_mesh(TriangleMesh(box.vertices, box.faces[:-1]), tmp_path / "open.stl")
    save_mesh(box, tmp_path / "cube.obj")
    # relative mesh paths are resolved against the scene file
    (tmp_path / "s.json").write_text(json.dumps(_scene(obstacles=[{"shape": "mesh", "path": "open.stl"}])))
    with pytest.raises(GeometryError, match="mesh 'open.stl' is not closed: 3 boundary edges"):
        load_scene(tmp_path / "s.json")
    data = _scene(fluids=[{"shape": "mesh", "path": "cube.obj", "translate": [0.8, 0, 0]}])
    (tmp_path / "f.json").write_text(json.dumps(data))
    with pytest.raises(SceneError, match=r"fluids.0 \(mesh\).*lies outside the domain"):
        load_scene(tmp_path / "f.json")
    data["fluids"][0]["translate"] = [0.5, 0, 0]
    (tmp_path / "f.json").write_text(json.dumps(data))
    scene = load_scene(tmp_path / "f.json")
    assert len(sample_fluids(scene, 0.05)[0]) == 6 * 6 * 6
