"""Houdini classic binary geometry (``.bgeo``, "BgeoV" version 5), points only, and a reader.

This is the classic (pre-H12 JSON) binary format that Houdini still loads and that
partio, splashsurf and the Blender sequence loader read. Layout, all big-endian:

    "BgeoV" int32 5
    int32 nPoints, nPrims, nPointGroups, nPrimGroups, nPointAttrib, nVertexAttrib,
          nPrimAttrib, nAttrib
    per point attribute: int16 name length, name, int16 size, int32 type
                         (0 float, 1 int, 5 vector), size x 4-byte default value
    per point: float32 x, y, z, w (w = 1), then the attributes' values (4 bytes each)
    (no primitives) bytes 0x00 0xff

Attribute names follow Houdini's conventions: ``v`` (velocity, vector), ``pscale``
(particle radius), ``id`` (int), ``density`` and the other scalars as floats. Positions
are float32, so writing then reading gives back identical positions. The reader also
accepts gzip-compressed files (``.bgeo.gz``).
"""

from __future__ import annotations

import gzip
import struct
from pathlib import Path

import numpy as np

from embrun.errors import SequenceError
from embrun.io.atomic import atomic_path

MAGIC = b"BgeoV"
VERSION = 5
FLOAT, INT, VECTOR = 0, 1, 5
END = b"\x00\xff"
#: our attribute names -> Houdini's
HOUDINI_NAMES = {"velocity": "v"}


def _columns(attributes: dict[str, np.ndarray], pscale: float | None):
    """(houdini name, type, size, (N, size) array) for each attribute but position."""
    n = len(attributes["position"])
    cols = []
    for name, arr in attributes.items():
        arr = np.asarray(arr)
        if name == "position" or len(arr) != n:
            continue
        hname = HOUDINI_NAMES.get(name, name)
        if arr.ndim == 2 and arr.shape[1] == 3:
            cols.append((hname, VECTOR, 3, arr.astype(">f4")))
        elif arr.ndim == 1 and arr.dtype.kind in "iub":
            cols.append((hname, INT, 1, arr.astype(">i4")[:, None]))
        elif arr.ndim == 1:
            cols.append((hname, FLOAT, 1, arr.astype(">f4")[:, None]))
    if pscale is not None and "pscale" not in attributes:
        cols.append(("pscale", FLOAT, 1, np.full((n, 1), pscale, dtype=">f4")))
    return cols


def write_bgeo(path: str | Path, attributes: dict[str, np.ndarray],
               pscale: float | None = None) -> Path:
    """Write one frame of particles as classic binary .bgeo (atomic)."""
    path = Path(path)
    pos = np.asarray(attributes["position"], dtype=np.float32)
    n = len(pos)
    cols = _columns(attributes, pscale)
    head = [MAGIC, struct.pack(">i", VERSION),
            struct.pack(">8i", n, 0, 0, 0, len(cols), 0, 0, 0)]
    for name, typ, size, _ in cols:
        raw = name.encode("ascii")
        head.append(struct.pack(">h", len(raw)) + raw + struct.pack(">hi", size, typ))
        head.append(b"\x00" * (4 * size))  # default value 0
    fields = [("P", ">f4", (4,))] + [(c[0], c[3].dtype, (c[2],)) for c in cols]
    rec = np.empty(n, dtype=fields)
    rec["P"][:, :3] = pos
    rec["P"][:, 3] = 1.0
    for name, _, _, arr in cols:
        rec[name] = arr
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(b"".join(head))
            f.write(rec.tobytes())
            f.write(END)
    return path


def read_bgeo(path: str | Path) -> dict[str, np.ndarray]:
    """Read points of a classic .bgeo / .bgeo.gz: ``position`` (N, 3) float32 plus attributes
    (``v`` is returned as ``velocity``)."""
    path = Path(path)
    try:
        data = path.read_bytes()
        if data[:2] == b"\x1f\x8b":
            data = gzip.decompress(data)
    except (OSError, EOFError) as e:
        raise SequenceError(f"BGEO file '{path}' cannot be read: {e}") from None
    if data[:5] != MAGIC or struct.unpack(">i", data[5:9])[0] != VERSION:
        raise SequenceError(f"'{path}' is not a classic BGEO version 5 file")
    n, nprims, _, _, nattr, _, _, _ = struct.unpack(">8i", data[9:41])
    if nprims:
        raise SequenceError(f"'{path}' has primitives; only point-only BGEO is supported")
    off = 41
    fields = [("P", ">f4", (4,))]
    for _ in range(nattr):
        (length,) = struct.unpack(">h", data[off : off + 2])
        name = data[off + 2 : off + 2 + length].decode("ascii")
        off += 2 + length
        size, typ = struct.unpack(">hi", data[off : off + 6])
        off += 6 + 4 * size
        if typ not in (FLOAT, INT, VECTOR):
            raise SequenceError(f"'{path}': attribute '{name}' has unsupported type {typ}")
        fields.append((name, ">i4" if typ == INT else ">f4", (size,)))
    dt = np.dtype(fields)
    if len(data) < off + dt.itemsize * n + 2:
        raise SequenceError(f"'{path}' is truncated")
    rec = np.frombuffer(data, dtype=dt, count=n, offset=off)
    out = {"position": rec["P"][:, :3].astype(np.float32)}
    inverse = {v: k for k, v in HOUDINI_NAMES.items()}
    for name, _, (size,) in fields[1:]:
        col = rec[name].astype(np.int32 if dt[name].base.kind == "i" else np.float32)
        out[inverse.get(name, name)] = col if size > 1 else col[:, 0]
    return out
