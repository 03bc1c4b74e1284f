"""Surface mesh files of a Sequence: where they lie, and OBJ/PLY writing and reading.

    OUT/surface/mesh_00000.obj    positions, normals, triangles (any DCC tool)
    OUT/surface/mesh_00000.ply    the same plus per-vertex velocity (vx, vy, vz)

Written atomically. :mod:`embrun.post.surface` makes them; renders and exports read them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from embrun.io.atomic import atomic_path
from embrun.io.export_ply import read_ply, write_ply
from embrun.io.sequence import SequenceError

SURFACE_DIR = "surface"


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


def mesh_file(folder: str | Path, index: int, suffix: str = ".ply") -> Path:
    """The mesh file of frame ``index`` in a folder of surface meshes."""
    return Path(folder) / f"mesh_{index:05d}{suffix}"


def surface_mesh_path(root: str | Path, index: int, suffix: str = ".ply") -> Path:
    """The mesh file of frame ``index`` of the Sequence at ``root``."""
    return mesh_file(surface_dir(root), index, suffix)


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
