"""Reading legacy VTK point files (``.vtk``, BINARY, big-endian), as SPlisHSPlasH writes them.

A legacy file is a text header line by line, each section followed by its raw big-endian
values: ``POINTS n type`` (the positions), ``VERTICES``/``CELLS`` and ``CELL_TYPES``
(skipped), and point data as ``SCALARS name type [components]`` (one ``LOOKUP_TABLE``
line follows), ``VECTORS name type`` or a ``FIELD`` of arrays ``name components count
type``. ASCII legacy files are refused with a message; embrun's own VTK export is XML
(:mod:`embrun.io.export_vtk`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from embrun.errors import SequenceError

_TYPES = {"float": ">f4", "double": ">f8", "int": ">i4", "unsigned_int": ">u4", "char": "i1",
          "unsigned_char": "u1", "short": ">i2", "unsigned_short": ">u2", "long": ">i8",
          "unsigned_long": ">u8", "vtkidtype": ">i8"}


class _Cursor:
    """Header lines and raw value blocks of one file, refusing to read past its end."""

    def __init__(self, path: Path, raw: bytes) -> None:
        self.path, self.raw, self.pos = path, raw, 0

    def line(self) -> str:
        end = self.raw.find(b"\n", self.pos)
        if end < 0:
            end = len(self.raw)
        s = self.raw[self.pos:end].decode("ascii", "replace").strip()
        self.pos = end + 1
        return s

    def values(self, type_name: str, count: int, what: str) -> np.ndarray:
        dt = _TYPES.get(type_name.lower())
        if dt is None:
            raise SequenceError(f"'{self.path}': {what} has the unsupported type '{type_name}'")
        dtype = np.dtype(dt)
        if self.pos + count * dtype.itemsize > len(self.raw):
            raise SequenceError(f"'{self.path}' is truncated (in {what})")
        a = np.frombuffer(self.raw, dtype, count, self.pos)
        self.pos += count * dtype.itemsize
        return a

    def skip(self, nbytes: int, what: str) -> None:
        if self.pos + nbytes > len(self.raw):
            raise SequenceError(f"'{self.path}' is truncated (in {what})")
        self.pos += nbytes


def read_legacy_vtk_points(path: str | Path) -> dict[str, np.ndarray]:
    """Points (``position``, (N, 3) float32) and point-data arrays (float32, or their integer
    type for integer arrays such as ``id``) of a binary legacy VTK file. SequenceError names
    the file when it cannot be read, is not legacy binary VTK or is truncated."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise SequenceError(f"VTK file '{path}' cannot be read: {e.strerror or e}") from None
    if not raw.startswith(b"# vtk DataFile"):
        raise SequenceError(f"'{path}' is not a legacy VTK file")
    cur = _Cursor(path, raw)
    cur.line()
    cur.line()  # title
    if cur.line().upper() != "BINARY":
        raise SequenceError(f"'{path}': only BINARY legacy VTK files are supported")
    arrays: dict[str, np.ndarray] = {}
    n = 0

    def keep(name: str, a: np.ndarray, comps: int, count: int) -> None:
        a = a.astype(np.int64 if a.dtype.kind in "iu" else np.float32)
        arrays[name] = a.reshape(count, comps) if comps > 1 else a

    while cur.pos < len(raw):
        parts = cur.line().split()
        if not parts:
            continue
        key = parts[0].upper()
        try:
            if key == "POINTS":
                n = int(parts[1])
                arrays["position"] = cur.values(parts[2], 3 * n, "POINTS").reshape(n, 3).astype(np.float32)
            elif key in ("CELLS", "VERTICES", "LINES", "POLYGONS"):
                cur.skip(int(parts[2]) * 4, key)
            elif key == "CELL_TYPES":
                cur.skip(int(parts[1]) * 4, key)
            elif key == "SCALARS":
                comps = int(parts[3]) if len(parts) > 3 else 1
                cur.line()  # LOOKUP_TABLE default
                keep(parts[1], cur.values(parts[2], comps * n, parts[1]), comps, n)
            elif key == "VECTORS":
                keep(parts[1], cur.values(parts[2], 3 * n, parts[1]), 3, n)
            elif key == "FIELD":
                for _ in range(int(parts[2])):
                    hdr = cur.line().split()
                    while not hdr and cur.pos < len(raw):
                        hdr = cur.line().split()
                    name, comps, count = hdr[0], int(hdr[1]), int(hdr[2])
                    keep(name, cur.values(hdr[3], comps * count, name), comps, count)
        except (IndexError, ValueError) as e:
            raise SequenceError(f"'{path}' has a malformed '{parts[0]}' line: {e}") from None
    if "position" not in arrays:
        raise SequenceError(f"'{path}' has no POINTS")
    return arrays
