"""Triangle meshes: the TriangleMesh type, OBJ/STL/PLY readers and writers, generators.

The readers are plain numpy (no mesh library). Fluid and obstacle meshes must be
closed (watertight) and consistently oriented; :func:`load_mesh` refuses others
with a :class:`GeometryError` naming the file, and turns inside-out meshes
(negative signed volume) the right way out.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from embrun.errors import GeometryError
from embrun.geometry.shapes import MeshShape


@dataclass
class TriangleMesh:
    """Vertices (V,3) float64 and faces (F,3) int32 (counter-clockwise seen from outside)."""

    vertices: np.ndarray
    faces: np.ndarray
    _warp_cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32).reshape(-1, 3)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo, hi) of the vertices used by faces."""
        used = self.vertices[np.unique(self.faces)] if len(self.faces) else self.vertices
        return used.min(axis=0), used.max(axis=0)

    def triangles(self) -> np.ndarray:
        """Corner positions (F,3,3)."""
        return self.vertices[self.faces]

    def face_areas(self) -> np.ndarray:
        t = self.triangles()
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)

    def area(self) -> float:
        return float(self.face_areas().sum())

    def volume(self) -> float:
        """Signed volume by the divergence theorem: sum of v0 . (v1 x v2) / 6."""
        t = self.triangles()
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    def open_edge_count(self) -> int:
        """Undirected edges not shared by exactly two faces with opposite directions."""
        f = self.faces.astype(np.int64)
        a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
        b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
        n = int(max(self.vertices.shape[0], 1))
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        key = lo * n + hi
        forward = (a < b).astype(np.int64)
        uniq, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
        n_forward = np.bincount(inv, weights=forward, minlength=len(uniq))
        good = (counts == 2) & (n_forward == 1)
        return int((~good).sum())

    def is_closed(self) -> bool:
        """Every edge is shared by exactly two faces, traversed in opposite directions."""
        return len(self.faces) > 0 and self.open_edge_count() == 0

    def transformed(self, scale: float = 1.0, translate=(0.0, 0.0, 0.0)) -> TriangleMesh:
        return TriangleMesh(self.vertices * scale + np.asarray(translate, dtype=np.float64), self.faces)


# --------------------------------------------------------------------------- generators


def box_mesh(lo, hi) -> TriangleMesh:
    """Closed, outward-oriented box with 8 vertices and 12 triangles."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    corners = np.array([[(i >> 0) & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=np.float64)
    v = lo + corners * (hi - lo)
    quads = [  # each quad counter-clockwise seen from outside
        (0, 4, 6, 2),  # -x
        (1, 3, 7, 5),  # +x
        (0, 1, 5, 4),  # -y
        (2, 6, 7, 3),  # +y
        (0, 2, 3, 1),  # -z
        (4, 5, 7, 6),  # +z
    ]
    faces = [tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))]
    return TriangleMesh(v, np.array(faces))


def sphere_mesh(center=(0.0, 0.0, 0.0), radius: float = 1.0, subdivisions: int = 3) -> TriangleMesh:
    """Icosphere: an icosahedron split ``subdivisions`` times, vertices on the sphere."""
    t = (1.0 + 5.0**0.5) / 2.0
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]  # fmt: skip
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]  # fmt: skip
    verts = np.array(v, dtype=np.float64)
    faces = np.array(f, dtype=np.int64)
    for _ in range(int(subdivisions)):
        edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        mids = 0.5 * (verts[uniq[:, 0]] + verts[uniq[:, 1]])
        m = len(faces)
        e01, e12, e20 = (inv[:m] + len(verts), inv[m : 2 * m] + len(verts), inv[2 * m :] + len(verts))
        a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
        faces = np.concatenate(
            [np.stack(x, axis=1) for x in ((a, e01, e20), (b, e12, e01), (c, e20, e12), (e01, e12, e20))]
        )
        verts = np.concatenate([verts, mids])
    verts /= np.linalg.norm(verts, axis=1, keepdims=True)
    return TriangleMesh(np.asarray(center, dtype=np.float64) + radius * verts, faces)


# --------------------------------------------------------------------------- readers


def _weld(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bitwise-equal vertices (STL stores each corner separately)."""
    uniq, inv = np.unique(vertices, axis=0, return_inverse=True)
    return uniq, inv.reshape(-1)[faces]


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    verts: list[list[float]] = []
    faces: list[tuple[int, int, int]] = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split()
            if not parts:
                continue
            tag = parts[0]
            try:
                if tag == "v":
                    verts.append([float(x) for x in parts[1:4]])
                    if len(verts[-1]) != 3:
                        raise ValueError("a vertex needs 3 coordinates")
                elif tag == "f":
                    idx = []
                    for tok in parts[1:]:
                        k = int(tok.split("/")[0])
                        idx.append(k - 1 if k > 0 else len(verts) + k)
                    if len(idx) < 3:
                        raise ValueError("a face needs at least 3 vertices")
                    faces.extend((idx[0], idx[j], idx[j + 1]) for j in range(1, len(idx) - 1))
            except ValueError as e:
                raise GeometryError(f"mesh '{path.name}': malformed OBJ at line {lineno}: {e}") from None
    v = np.array(verts, dtype=np.float64).reshape(-1, 3)
    f = np.array(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise GeometryError(f"mesh '{path.name}': a face refers to a vertex that does not exist")
    return v, f


_STL_DTYPE = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def _read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = path.read_bytes()
    n = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0]) if len(data) >= 84 else -1
    if n >= 0 and len(data) == 84 + 50 * n:
        tri = np.frombuffer(data, dtype=_STL_DTYPE, count=n, offset=84)["v"].astype(np.float64)
    elif data.lstrip()[:5].lower() == b"solid":
        nums = re.findall(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)", data)
        try:
            tri = np.array(nums, dtype=np.float64).reshape(-1, 3, 3) if nums else np.zeros((0, 3, 3))
        except ValueError:
            raise GeometryError(f"mesh '{path.name}': malformed ASCII STL vertex") from None
        if len(nums) % 3:
            raise GeometryError(f"mesh '{path.name}': malformed ASCII STL (vertex count not a multiple of 3)")
    else:
        raise GeometryError(f"mesh '{path.name}': not a valid STL file (binary size does not match its triangle count)")
    f = np.arange(3 * len(tri), dtype=np.int64).reshape(-1, 3)
    return _weld(tri.reshape(-1, 3), f)


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    name = path.name
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise GeometryError(f"mesh '{name}': not a PLY file (missing 'ply' or 'end_header')")
    body_start = data.index(b"\n", end) + 1
    fmt = None
    elements: list[tuple[str, int, list[tuple]]] = []  # name, count, [(prop, type | (cnt, idx))]
    try:
        for line in data[:end].decode("ascii", errors="replace").splitlines():
            p = line.split()
            if not p or p[0] in ("ply", "comment", "obj_info"):
                continue
            if p[0] == "format":
                fmt = p[1]
            elif p[0] == "element":
                elements.append((p[1], int(p[2]), []))
            elif p[0] == "property" and p[1] == "list":
                elements[-1][2].append((p[4], (_PLY_TYPES[p[2]], _PLY_TYPES[p[3]])))
            elif p[0] == "property":
                elements[-1][2].append((p[2], _PLY_TYPES[p[1]]))
    except (KeyError, IndexError, ValueError):
        raise GeometryError(f"mesh '{name}': malformed PLY header line '{line.strip()}'") from None
    if fmt not in ("ascii", "binary_little_endian"):
        raise GeometryError(f"mesh '{name}': PLY format '{fmt}' unsupported; allowed: ascii, binary_little_endian")
    verts = np.zeros((0, 3))
    faces = np.zeros((0, 3), dtype=np.int64)
    try:
        if fmt == "ascii":
            tokens = data[body_start:].split()
            pos = 0
            for el, count, props in elements:
                if all(isinstance(t, str) for _, t in props):
                    k = len(props)
                    block = np.array(tokens[pos : pos + k * count], dtype=np.float64).reshape(count, k)
                    pos += k * count
                    if el == "vertex":
                        cols = [next(i for i, (pn, _) in enumerate(props) if pn == c) for c in "xyz"]
                        verts = block[:, cols]
                    continue
                rows = []
                for _ in range(count):
                    row = None
                    for pn, t in props:
                        if isinstance(t, tuple):
                            n = int(tokens[pos])
                            vals = [int(x) for x in tokens[pos + 1 : pos + 1 + n]]
                            pos += 1 + n
                            if pn in ("vertex_indices", "vertex_index"):
                                row = vals
                        else:
                            pos += 1
                    rows.append(row)
                if el == "face":
                    faces = _fan(rows)
        else:
            pos = body_start
            for el, count, props in elements:
                if all(isinstance(t, str) for _, t in props):
                    dt = np.dtype([(pn, "<" + t) for pn, t in props])
                    block = np.frombuffer(data, dtype=dt, count=count, offset=pos)
                    pos += dt.itemsize * count
                    if el == "vertex":
                        verts = np.stack([block[c].astype(np.float64) for c in "xyz"], axis=1)
                    continue
                block, pos = _read_binary_list_element(data, pos, count, props)
                if el == "face":
                    faces = block
    except (ValueError, IndexError, StopIteration, TypeError):
        raise GeometryError(f"mesh '{name}': malformed or truncated PLY data") from None
    if len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        raise GeometryError(f"mesh '{name}': a face refers to a vertex that does not exist")
    return verts, faces


def _fan(polys) -> np.ndarray:
    tris = [(p[0], p[j], p[j + 1]) for p in polys if p for j in range(1, len(p) - 1)]
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


def _read_binary_list_element(data: bytes, pos: int, count: int, props) -> tuple[np.ndarray, int]:
    """Binary PLY element with list properties; fast path when every list has one length."""
    # guess a fixed layout from the first row, then verify it
    dt_fields, off = [], pos
    for pn, t in props:
        if isinstance(t, tuple):
            cnt_t, idx_t = t
            n = int(np.frombuffer(data, dtype="<" + cnt_t, count=1, offset=off)[0])
            dt_fields += [(pn + "_n", "<" + cnt_t), (pn, "<" + idx_t, (n,))]
            off += np.dtype(cnt_t).itemsize + n * np.dtype(idx_t).itemsize
        else:
            dt_fields.append((pn, "<" + t))
            off += np.dtype(t).itemsize
    dt = np.dtype(dt_fields)
    fixed_ok = pos + dt.itemsize * count <= len(data)
    if fixed_ok:
        block = np.frombuffer(data, dtype=dt, count=count, offset=pos)
        for pn, t in props:
            if isinstance(t, tuple) and np.any(block[pn + "_n"] != block[pn + "_n"][0]):
                fixed_ok = False
    idx_name = next((pn for pn, t in props if isinstance(t, tuple) and pn.startswith("vertex_ind")), None)
    if fixed_ok:
        if idx_name is None:
            return np.zeros((0, 3), dtype=np.int64), pos + dt.itemsize * count
        polys = block[idx_name].astype(np.int64).reshape(count, -1)
        n = polys.shape[1]
        tris = np.concatenate([polys[:, [0, j, j + 1]] for j in range(1, n - 1)]) if n >= 3 else polys[:0, :3]
        return tris.reshape(-1, 3), pos + dt.itemsize * count
    rows = []
    for _ in range(count):
        row = None
        for pn, t in props:
            if isinstance(t, tuple):
                cnt_t, idx_t = t
                n = int(np.frombuffer(data, dtype="<" + cnt_t, count=1, offset=pos)[0])
                pos += np.dtype(cnt_t).itemsize
                vals = np.frombuffer(data, dtype="<" + idx_t, count=n, offset=pos)
                pos += n * np.dtype(idx_t).itemsize
                if pn == idx_name:
                    row = vals.tolist()
            else:
                pos += np.dtype(t).itemsize
        rows.append(row)
    return _fan(rows), pos


_READERS = {".obj": _read_obj, ".stl": _read_stl, ".ply": _read_ply}


def load_mesh(path, scale: float = 1.0, translate=(0.0, 0.0, 0.0), require_closed: bool = True) -> TriangleMesh:
    """Read an OBJ, STL (ASCII/binary) or PLY (ascii/binary_little_endian) triangle mesh.

    Polygons are fan-triangulated, STL corners welded, degenerate faces dropped,
    and the result scaled then translated. A closed mesh with negative signed
    volume is flipped so that its faces point outwards.
    """
    p = Path(path)
    name = p.name
    if not p.is_file():
        raise GeometryError(f"mesh file '{p}' does not exist")
    reader = _READERS.get(p.suffix.lower())
    if reader is None:
        raise GeometryError(f"mesh '{name}': unknown format '{p.suffix}'; allowed: .obj, .stl, .ply")
    try:
        v, f = reader(p)
    except OSError as e:
        raise GeometryError(f"mesh '{name}' cannot be read: {e.strerror or e}") from None
    if len(f):
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    if len(f) == 0:
        raise GeometryError(f"mesh '{name}' has no triangles")
    if not np.all(np.isfinite(v)):
        raise GeometryError(f"mesh '{name}' has non-finite vertex coordinates")
    mesh = TriangleMesh(v, f).transformed(scale, translate)
    if require_closed:
        n_open = mesh.open_edge_count()
        if n_open:
            raise GeometryError(
                f"mesh '{name}' is not closed: {n_open} boundary edges; fluid and obstacle meshes must be watertight"
            )
        if mesh.volume() < 0:
            mesh = TriangleMesh(mesh.vertices, mesh.faces[:, ::-1])
    return mesh


_shape_cache: dict[tuple, TriangleMesh] = {}


def load_shape_mesh(shape: MeshShape) -> TriangleMesh:
    """The closed mesh of a scene MeshShape/FluidMesh, cached by file, scale and translate."""
    p = Path(shape.path)
    try:
        st = os.stat(p)
        stamp = (st.st_mtime_ns, st.st_size)
    except OSError:
        stamp = None
    key = (str(p.resolve()), float(shape.scale), tuple(map(float, shape.translate)), stamp)
    mesh = _shape_cache.get(key)
    if mesh is None:
        mesh = load_mesh(p, shape.scale, shape.translate)
        if len(_shape_cache) > 64:
            _shape_cache.clear()
        _shape_cache[key] = mesh
    return mesh


# --------------------------------------------------------------------------- writers


def save_mesh(mesh: TriangleMesh, path, binary: bool = True) -> None:
    """Write OBJ, STL or PLY (``binary`` picks binary STL / binary_little_endian PLY)."""
    p = Path(path)
    ext = p.suffix.lower()
    v, f = mesh.vertices, mesh.faces
    if ext == ".obj":
        lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v]
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
        p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    elif ext == ".stl":
        tri = v[f]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
        if binary:
            rec = np.zeros(len(f), dtype=_STL_DTYPE)
            rec["normal"], rec["v"] = nrm, tri
            p.write_bytes(b"embrun".ljust(80, b" ") + np.uint32(len(f)).tobytes() + rec.tobytes())
        else:
            out = ["solid embrun"]
            for n, t in zip(nrm, tri, strict=True):
                out.append(f"  facet normal {n[0]:.6g} {n[1]:.6g} {n[2]:.6g}\n    outer loop")
                out += [f"      vertex {x:.9g} {y:.9g} {z:.9g}" for x, y, z in t]
                out.append("    endloop\n  endfacet")
            out.append("endsolid embrun")
            p.write_text("\n".join(out) + "\n", encoding="ascii")
    elif ext == ".ply":
        header = (
            f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\n"
            f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
            f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
        )
        if binary:
            rec = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
            rec["n"], rec["i"] = 3, f
            p.write_bytes(header.encode() + v.astype("<f8").tobytes() + rec.tobytes())
        else:
            body = [f"{x:.17g} {y:.17g} {z:.17g}" for x, y, z in v] + [f"3 {a} {b} {c}" for a, b, c in f]
            p.write_text(header + "\n".join(body) + "\n", encoding="ascii")
    else:
        raise GeometryError(f"mesh '{p.name}': unknown format '{p.suffix}'; allowed: .obj, .stl, .ply")


# --------------------------------------------------------------------------- warp


def warp_mesh(mesh: TriangleMesh, device: str = "cpu"):
    """A wp.Mesh of ``mesh`` on ``device`` (built once per device and kept on the mesh)."""
    import warp as wp

    from embrun.backend import init

    init()
    key = str(device)
    wm = mesh._warp_cache.get(key)
    if wm is None:
        points = wp.array(mesh.vertices.astype(np.float32), dtype=wp.vec3, device=device)
        indices = wp.array(mesh.faces.reshape(-1).astype(np.int32), dtype=wp.int32, device=device)
        wm = wp.Mesh(points=points, indices=indices)
        mesh._warp_cache[key] = wm
    return wm
