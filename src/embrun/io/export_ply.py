"""PLY files (binary little-endian): particle points and triangle meshes, and a reader.

Particles: one ``vertex`` element with ``x y z``, ``vx vy vz`` and one property per
scalar attribute (density, pressure, id, ...). Vector attributes other than position
and velocity become ``name_x name_y name_z``. Meshes add a ``face`` element
(``list uchar int vertex_indices``). Houdini, Blender, ParaView and MeshLab read both.
The reader understands what this module writes (binary little-endian, scalar
properties, one list property for faces) and ascii PLY of the same shape; it reads our
own surface meshes back and the point files ``embrun import`` takes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from embrun.errors import SequenceError
from embrun.io.atomic import atomic_path

# PLY type names <-> little-endian numpy dtypes
_PLY_TYPES = {
    "char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4",
    "uint": "<u4", "float": "<f4", "double": "<f8",
    "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2", "int32": "<i4",
    "uint32": "<u4", "float32": "<f4", "float64": "<f8",
}
_NUMPY_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int",
                 "u4": "uint", "f4": "float", "f8": "double"}


def _ply_type(a: np.ndarray) -> tuple[str, np.dtype]:
    """PLY type for an array; 64-bit integers become int, float64 stays double."""
    kind, size = a.dtype.kind, a.dtype.itemsize
    if kind == "b":
        return "uchar", np.dtype("u1")
    if kind in "iu" and size == 8:
        return "int", np.dtype("<i4")
    key = f"{kind}{size}"
    if key not in _NUMPY_TO_PLY:
        raise ValueError(f"cannot write a {a.dtype} attribute to PLY")
    return _NUMPY_TO_PLY[key], np.dtype(key).newbyteorder("<")


def point_properties(attributes: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Flatten particle attributes into named 1-D columns (x, y, z, vx, vy, vz, density, ...)."""
    cols: dict[str, np.ndarray] = {}
    pos = np.asarray(attributes["position"])
    for j, c in enumerate("xyz"):
        cols[c] = pos[:, j]
    if "velocity" in attributes:
        vel = np.asarray(attributes["velocity"])
        for j, c in enumerate("xyz"):
            cols["v" + c] = vel[:, j]
    for name, arr in attributes.items():
        if name in ("position", "velocity"):
            continue
        arr = np.asarray(arr)
        if arr.ndim == 1:
            cols[name] = arr
        elif arr.ndim == 2 and arr.shape[1] == 3:
            for j, c in enumerate("xyz"):
                cols[f"{name}_{c}"] = arr[:, j]
    return cols


def write_ply(path: str | Path, vertex: dict[str, np.ndarray],
              faces: np.ndarray | None = None, ascii: bool = False) -> Path:
    """Write a binary little-endian PLY (``ascii``: an ascii one, values written exactly as
    ``repr`` of each) with the given vertex columns (and triangles)."""
    path = Path(path)
    names = list(vertex)
    n = len(vertex[names[0]]) if names else 0
    fields = []
    header = ["ply", f"format {'ascii' if ascii else 'binary_little_endian'} 1.0", "comment written by embrun",
              f"element vertex {n}"]
    for name in names:
        col = np.asarray(vertex[name])
        if col.shape != (n,):
            raise ValueError(f"PLY column '{name}' has shape {col.shape}, expected ({n},)")
        ply_t, dt = _ply_type(col)
        header.append(f"property {ply_t} {name}")
        fields.append((name, dt))
    rec = np.empty(n, dtype=fields)
    for name in names:
        rec[name] = vertex[name]
    face_rec = None
    if faces is not None:
        faces = np.asarray(faces)
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
        face_rec = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
        face_rec["n"] = 3
        face_rec["v"] = faces
    header.append("end_header")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(("\n".join(header) + "\n").encode("ascii"))
            if ascii:
                rows = [" ".join(repr(v) for v in r.tolist()) for r in rec]
                rows += [" ".join(map(str, [3, *r])) for r in (face_rec["v"].tolist() if face_rec is not None else [])]
                f.write(("\n".join(rows) + "\n").encode("ascii"))
                face_rec = None
            else:
                f.write(rec.tobytes())
            if face_rec is not None:
                f.write(face_rec.tobytes())
    return path


def write_points_ply(path: str | Path, attributes: dict[str, np.ndarray]) -> Path:
    """One frame of particles as PLY points."""
    return write_ply(path, point_properties(attributes))


def _parse_header(path: Path, data: bytes) -> tuple[str, list[tuple[str, int, list[tuple[str, ...]]]], int]:
    """(format, [(element, count, properties)], offset of the body) of a PLY file."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise SequenceError(f"'{path}' is not a PLY file")
    body = data.find(b"\n", end) + 1
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, ...]]]] = []
    try:
        for line in data[:end].decode("ascii").splitlines()[1:]:
            words = line.split()
            if not words or words[0] in ("comment", "obj_info"):
                continue
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                elements.append((words[1], int(words[2]), []))
            elif words[0] == "property":
                elements[-1][2].append(tuple(words[1:]))
    except (UnicodeDecodeError, IndexError, ValueError) as e:
        raise SequenceError(f"'{path}' has a malformed PLY header: {e}") from None
    if fmt not in ("binary_little_endian", "ascii"):
        raise SequenceError(f"'{path}': only binary_little_endian and ascii PLY are supported, not '{fmt}'")
    return fmt, elements, body


def _read_ascii_body(path: Path, data: bytes, elements, body: int):
    """The elements of an ascii PLY body: vertex columns and triangles (or None)."""
    lines = data[body:].decode("ascii", "replace").splitlines()
    vertex: dict[str, np.ndarray] = {}
    faces = None
    row = 0
    for name, count, props in elements:
        rows = lines[row:row + count]
        row += count
        if len(rows) < count:
            raise SequenceError(f"'{path}' is truncated (element '{name}' has {len(rows)} of {count} rows)")
        if props and props[0][0] == "list":
            try:
                table = np.array([r.split() for r in rows], dtype=np.int64).reshape(count, -1)
            except ValueError:
                raise SequenceError(f"'{path}': only triangle faces are supported") from None
            if count and np.any(table[:, 0] != 3):
                raise SequenceError(f"'{path}': only triangle faces are supported")
            faces = table[:, 1:4]
        elif name == "vertex":
            try:
                table = np.array([r.split() for r in rows], dtype=np.float64).reshape(count, len(props))
            except ValueError as e:
                raise SequenceError(f"'{path}': malformed vertex rows ({e})") from None
            vertex = {p[1]: table[:, k].astype(_PLY_TYPES[p[0]]) for k, p in enumerate(props)}
    return vertex, faces


def read_ply(path: str | Path) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """Read a binary little-endian or ascii PLY: (vertex columns, (M, 3) triangles or None).
    SequenceError names the file when it is not PLY, is truncated or uses what this reader
    does not (other list properties, big-endian)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise SequenceError(f"PLY file '{path}' cannot be read: {e}") from None
    fmt, elements, offset = _parse_header(path, data)
    if fmt == "ascii":
        return _read_ascii_body(path, data, elements, offset)
    vertex: dict[str, np.ndarray] = {}
    faces = None
    for name, count, props in elements:
        try:
            if props and props[0][0] == "list":
                _, count_t, index_t, _ = props[0]
                dt = np.dtype([("n", _PLY_TYPES[count_t]), ("v", _PLY_TYPES[index_t], (3,))])
            else:
                dt = np.dtype([(p[1], _PLY_TYPES[p[0]]) for p in props])
        except (KeyError, ValueError) as e:
            raise SequenceError(f"'{path}': element '{name}' has an unsupported property ({e})") from None
        if offset + dt.itemsize * count > len(data):
            raise SequenceError(f"'{path}' is truncated (in element '{name}')")
        rec = np.frombuffer(data, dtype=dt, count=count, offset=offset)
        if props and props[0][0] == "list":
            if count and np.any(rec["n"] != 3):
                raise SequenceError(f"'{path}': only triangle faces are supported")
            faces = rec["v"].astype(np.int64)
        elif name == "vertex":
            vertex = {p[1]: rec[p[1]].copy() for p in props}
        offset += dt.itemsize * count
    return vertex, faces
