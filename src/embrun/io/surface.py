"""Surface meshes of a Sequence with splashsurf (pysplashsurf, in-process).

For every frame: SPH colour-field iso-surface by marching cubes (splashsurf), weighted
Laplacian mesh smoothing (Löschner et al. 2023), area-weighted vertex normals and the
particle velocity SPH-interpolated to the vertices. Written atomically as

    OUT/surface/mesh_00000.obj    positions, normals, triangles (any DCC tool)
    OUT/surface/mesh_00000.ply    the same plus per-vertex velocity (vx, vy, vz)
    OUT/surface/surface.json      the parameters used (checked on resume)

Lengths (smoothing length, cube size) are in multiples of the particle radius, as in
splashsurf.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from embrun.errors import SceneError, SequenceError
from embrun.io.atomic import atomic_path, write_json_atomic
from embrun.io.export_ply import read_ply, write_ply
from embrun.io.owned_outputs import claim_outputs
from embrun.io.sequence import Frame, Sequence

SURFACE_DIR = "surface"
PARAMS_FILE = "surface.json"


@dataclass
class SurfaceParams:
    smoothing_length: float = 2.0   # x particle radius (kernel support = 2 x this)
    iso: float = 0.6                # iso value of the normalised colour field
    cube_size: float = 0.5          # marching-cubes cell, x particle radius
    mesh_smoothing: int = 20        # weighted Laplacian smoothing iterations
    normal_smoothing: int = 10      # smoothing iterations of the normal field

    def check(self) -> None:
        for name in ("smoothing_length", "iso", "cube_size"):
            if not getattr(self, name) > 0:
                raise SceneError(f"must be > 0, got {getattr(self, name)}", param=name)
        for name in ("mesh_smoothing", "normal_smoothing"):
            if getattr(self, name) < 0:
                raise SceneError(f"must be >= 0, got {getattr(self, name)}", param=name)


@dataclass
class SurfaceMesh:
    vertices: np.ndarray          # (V, 3) float32
    triangles: np.ndarray         # (T, 3) int64
    normals: np.ndarray | None    # (V, 3) float32
    velocity: np.ndarray | None   # (V, 3) float32

    @staticmethod
    def empty() -> SurfaceMesh:
        z = np.zeros((0, 3), dtype=np.float32)
        return SurfaceMesh(z, np.zeros((0, 3), dtype=np.int64), z, z)


def surface_dir(root: str | Path) -> Path:
    return Path(root) / SURFACE_DIR


def surface_mesh_path(root: str | Path, index: int, suffix: str = ".ply") -> Path:
    return surface_dir(root) / f"mesh_{index:05d}{suffix}"


def reconstruct_frame(frame: Frame, particle_radius: float, params: SurfaceParams) -> SurfaceMesh:
    """The surface of one frame's particles."""
    import pysplashsurf

    pos = np.ascontiguousarray(frame.position, dtype=np.float32)
    if len(pos) == 0:
        return SurfaceMesh.empty()
    interp = {}
    if "velocity" in frame:
        interp["velocity"] = np.ascontiguousarray(frame.velocity, dtype=np.float32)
    mesh, _ = pysplashsurf.reconstruction_pipeline(
        pos, attributes_to_interpolate=interp, particle_radius=particle_radius,
        smoothing_length=params.smoothing_length, cube_size=params.cube_size,
        iso_surface_threshold=params.iso, compute_normals=True,
        mesh_smoothing_iters=params.mesh_smoothing or None,
        normals_smoothing_iters=params.normal_smoothing or None,
        mesh_smoothing_weights=True,
    )
    attrs = mesh.point_attributes
    vel = attrs.get("velocity")
    return SurfaceMesh(
        vertices=np.asarray(mesh.mesh.vertices, dtype=np.float32),
        triangles=np.asarray(mesh.mesh.triangles, dtype=np.int64),
        normals=np.asarray(attrs["normals"], dtype=np.float32),
        velocity=None if vel is None else np.asarray(vel, dtype=np.float32),
    )


def write_obj(path: str | Path, m: SurfaceMesh) -> Path:
    """Wavefront OBJ with ``v``, ``vn`` and ``f a//a b//b c//c`` (1-based)."""
    parts = ["# embrun surface mesh\n"]
    parts.append("".join(f"v {x:.7g} {y:.7g} {z:.7g}\n" for x, y, z in m.vertices.tolist()))
    if m.normals is not None:
        parts.append("".join(f"vn {x:.6g} {y:.6g} {z:.6g}\n" for x, y, z in m.normals.tolist()))
        fmt = "f {0}//{0} {1}//{1} {2}//{2}\n"
    else:
        fmt = "f {0} {1} {2}\n"
    parts.append("".join(fmt.format(a, b, c) for a, b, c in (m.triangles + 1).tolist()))
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text("".join(parts), encoding="ascii")
    return path


def write_mesh_ply(path: str | Path, m: SurfaceMesh) -> Path:
    cols = {c: m.vertices[:, j] for j, c in enumerate("xyz")}
    for prefix, arr in (("n", m.normals), ("v", m.velocity)):
        if arr is not None:
            cols.update({prefix + c: arr[:, j] for j, c in enumerate("xyz")})
    return write_ply(path, cols, faces=m.triangles)


def read_surface_mesh(path: str | Path) -> SurfaceMesh:
    """Read a mesh_*.ply written by :func:`write_mesh_ply`."""
    cols, faces = read_ply(path)

    def vec(prefix: str) -> np.ndarray | None:
        keys = [prefix + c for c in "xyz"]
        return np.stack([cols[k] for k in keys], axis=1) if all(k in cols for k in keys) else None

    verts = vec("")
    if verts is None or faces is None:
        raise SequenceError(f"surface mesh '{path}' is corrupt: no vertices or faces")
    return SurfaceMesh(verts, faces, vec("n"), vec("v"))


def _mesh_files(root: Path, i: int) -> list[Path]:
    return [surface_mesh_path(root, i, ".obj"), surface_mesh_path(root, i, ".ply")]


def _meshed(root: Path, i: int) -> bool:
    obj, ply = _mesh_files(root, i)
    if not (obj.is_file() and ply.is_file()):
        return False
    try:
        read_ply(ply)
    except (SequenceError, ValueError):
        return False
    return True


def mesh_sequence(seq: Sequence, params: SurfaceParams | None = None,
                  frames: list[int] | None = None, resume: bool = False,
                  progress: Callable[[int, int, int], None] | None = None) -> list[int]:
    """Mesh ``frames`` (default all) of ``seq`` into ``seq.path/surface``; return the frames
    meshed now. ``resume`` skips frames whose meshes are already on disk (and requires the
    same parameters). ``progress(done, total, frame_index)`` is called after each frame.
    A missing or corrupt frame raises :class:`SequenceError`; meshes already written stay."""
    params = params or SurfaceParams()
    params.check()
    root = seq.path
    out = surface_dir(root)
    frames = list(range(len(seq))) if frames is None else frames
    if len(seq) == 0:
        raise SequenceError(f"'{root}' has no frames to mesh")
    params_path = out / PARAMS_FILE
    if resume and params_path.is_file():
        before = json.loads(params_path.read_text(encoding="utf-8"))
        if before != asdict(params):
            raise SceneError(f"meshes in '{out}' were made with {before}, not {asdict(params)}; "
                             "use the same parameters or start without resume", param="resume")
    todo = [i for i in frames if not (resume and _meshed(root, i))]
    claim_outputs(out, [params_path] + [p for i in todo for p in _mesh_files(root, i)])
    write_json_atomic(params_path, asdict(params))
    done = []
    for k, i in enumerate(todo):
        m = reconstruct_frame(seq[i], seq.particle_radius, params)
        write_mesh_ply(surface_mesh_path(root, i, ".ply"), m)
        write_obj(surface_mesh_path(root, i, ".obj"), m)
        done.append(i)
        if progress is not None:
            progress(k + 1, len(todo), i)
    return done
