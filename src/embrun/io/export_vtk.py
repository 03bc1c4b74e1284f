"""VTK XML UnstructuredGrid (.vtu) particle frames and a ParaView .pvd collection.

Each frame is one ``.vtu`` file: the particles are points with one VTK_VERTEX cell each,
and every attribute is a PointData array (``velocity`` 3 components, ``density`` and the
other scalars 1). Arrays are inline ``binary`` (base64 of a UInt64 byte count followed by
little-endian data), which ParaView, VTK, meshio and splashsurf all read. The ``.pvd``
file lists the frames with their simulation times so that ParaView plays them in real
time. (A .pvd can only reference XML VTK files, which is why frames are .vtu and not
legacy .vtk.) A frame's grid level set (the hybrid solver's, :mod:`embrun.io.grid_levelset`)
is an ImageData file (``.vti``: ``phi`` at the cell centres), the .pvd's second part.
"""

from __future__ import annotations

import base64
import re
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from embrun.errors import SequenceError
from embrun.io.atomic import atomic_path
from embrun.io.grid_levelset import GridLevelSet

_VTK_TYPES = {"f4": "Float32", "f8": "Float64", "i1": "Int8", "u1": "UInt8", "i2": "Int16",
              "u2": "UInt16", "i4": "Int32", "u4": "UInt32", "i8": "Int64", "u8": "UInt64"}
_NUMPY_TYPES = {v: k for k, v in _VTK_TYPES.items()}
VTK_VERTEX = 1


def _encode(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    a = a.astype(a.dtype.newbyteorder("<"), copy=False)
    raw = a.tobytes()
    return base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode("ascii")


def _data_array(name: str, a: np.ndarray) -> str:
    a = np.asarray(a)
    if a.dtype.kind == "b":
        a = a.astype(np.uint8)
    vtk_t = _VTK_TYPES[f"{a.dtype.kind}{a.dtype.itemsize}"]
    comps = 1 if a.ndim == 1 else a.shape[1]
    return (f'<DataArray type="{vtk_t}" Name={quoteattr(name)} NumberOfComponents="{comps}" '
            f'format="binary">{_encode(a)}</DataArray>')


def write_vtu_points(path: str | Path, attributes: dict[str, np.ndarray]) -> Path:
    """One frame of particles as a .vtu file (atomic)."""
    path = Path(path)
    pos = np.asarray(attributes["position"])
    n = len(pos)
    point_data = "".join(
        _data_array(k, v) for k, v in attributes.items()
        if k != "position" and np.asarray(v).ndim in (1, 2) and len(v) == n
    )
    return _write_vtk_file(path, "UnstructuredGrid", "", (
        f'<Piece NumberOfPoints="{n}" NumberOfCells="{n}">\n'
        f"<PointData>{point_data}</PointData>\n"
        f"<Points>{_data_array('Points', pos)}</Points>\n"
        "<Cells>"
        f"{_data_array('connectivity', np.arange(n, dtype=np.int64))}"
        f"{_data_array('offsets', np.arange(1, n + 1, dtype=np.int64))}"
        f"{_data_array('types', np.full(n, VTK_VERTEX, dtype=np.uint8))}"
        "</Cells>\n</Piece>\n"))


def _write_vtk_file(path: Path, kind: str, attrs: str, body: str) -> Path:
    """A VTK XML file of dataset ``kind`` (its element's attributes ``attrs``) around ``body``
    (atomic)."""
    text = ('<?xml version="1.0"?>\n'
            f'<VTKFile type="{kind}" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
            f"<{kind}{attrs}>\n{body}</{kind}>\n</VTKFile>\n")
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="ascii")
    return path


def write_vti_levelset(path: str | Path, grid: GridLevelSet) -> Path:
    """A grid level set as a VTK ImageData file (atomic): point data ``phi`` (float32, m,
    negative inside) on the cell centres, the first at the image's origin."""
    path = Path(path)
    extent = " ".join(f"0 {n - 1}" for n in grid.shape)
    origin = " ".join(repr(float(c)) for c in grid.origin)
    spacing = " ".join([repr(float(grid.dx))] * 3)
    phi = np.asarray(grid.phi, dtype=np.float32).ravel(order="F")  # VTK: x varies fastest
    return _write_vtk_file(path, "ImageData", f' WholeExtent="{extent}" Origin="{origin}" Spacing="{spacing}"',
                           f'<Piece Extent="{extent}">\n<PointData Scalars="phi">{_data_array("phi", phi)}'
                           "</PointData>\n</Piece>\n")


def write_pvd(path: str | Path, entries: list[tuple[float, Path]], part: int | list[int] = 0) -> Path:
    """A ParaView collection: (time, file) pairs, files relative to the .pvd's folder; ``part``
    numbers the datasets of one time (one for all, or one per entry)."""
    path = Path(path)
    parts = part if isinstance(part, list) else [part] * len(entries)
    rows = "".join(
        f'  <DataSet timestep="{t!r}" group="" part="{k}" '
        f"file={quoteattr(Path(f).relative_to(path.parent).as_posix())}/>\n"
        for (t, f), k in zip(entries, parts, strict=True)
    )
    text = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" '
            f'byte_order="LittleEndian">\n<Collection>\n{rows}</Collection>\n</VTKFile>\n')
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="ascii")
    return path


_ARRAY = re.compile(r'<DataArray type="(\w+)" Name="([^"]*)" NumberOfComponents="(\d+)" '
                    r'format="binary">([^<]*)</DataArray>')


def _read_arrays(path: Path, what: str) -> tuple[str, dict[str, np.ndarray]]:
    """The text of a VTK XML file written here and its DataArrays by name."""
    try:
        text = path.read_text(encoding="ascii")
    except OSError as e:
        raise SequenceError(f"{what} file '{path}' cannot be read: {e}") from None
    out: dict[str, np.ndarray] = {}
    for vtk_t, name, comps, payload in _ARRAY.findall(text):
        raw = base64.b64decode(payload)
        nbytes = int(np.frombuffer(raw[:8], dtype="<u8")[0])
        a = np.frombuffer(raw[8 : 8 + nbytes], dtype=np.dtype(_NUMPY_TYPES[vtk_t]).newbyteorder("<"))
        out[name] = a.reshape(-1, int(comps)).copy() if int(comps) > 1 else a.copy()
    return text, out


def read_vtu_points(path: str | Path) -> dict[str, np.ndarray]:
    """Read back a .vtu written by :func:`write_vtu_points` (``Points`` → ``position``)."""
    path = Path(path)
    _, arrays = _read_arrays(path, "VTU")
    out = {"position" if k == "Points" else k: a for k, a in arrays.items()
           if k not in ("connectivity", "offsets", "types")}
    if "position" not in out:
        raise SequenceError(f"'{path}' has no Points")
    return out


def read_pvd(path: str | Path) -> list[tuple[float, str]]:
    """(time, relative file) pairs of a .pvd collection."""
    text = Path(path).read_text(encoding="ascii")
    return [(float(t), f) for t, f in re.findall(r'timestep="([^"]+)"[^>]*file="([^"]+)"', text)]


def read_vti_levelset(path: str | Path) -> GridLevelSet:
    """Read back a .vti written by :func:`write_vti_levelset`."""
    path = Path(path)
    text, arrays = _read_arrays(path, "VTI")
    head = re.search(r'WholeExtent="([^"]+)" Origin="([^"]+)" Spacing="([^"]+)"', text)
    if head is None or "phi" not in arrays:
        raise SequenceError(f"'{path}' is no level set written by embrun (no extent or phi)")
    shape = tuple(int(b) + 1 for b in head.group(1).split()[1::2])
    return GridLevelSet(arrays["phi"].reshape(shape, order="F"), np.array(head.group(2).split(), float),
                        float(head.group(3).split()[0]))
