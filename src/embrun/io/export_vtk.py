"""VTK XML UnstructuredGrid (.vtu) particle frames and a ParaView .pvd collection.

Each frame is one ``.vtu`` file: the particles are points with one VTK_VERTEX cell each,
and every attribute is a PointData array (``velocity`` 3 components, ``density`` and the
other scalars 1). Arrays are inline ``binary`` (base64 of a UInt64 byte count followed by
little-endian data), which ParaView, VTK, meshio and splashsurf all read. The ``.pvd``
file lists the frames with their simulation times so that ParaView plays them in real
time. (A .pvd can only reference XML VTK files, which is why frames are .vtu and not
legacy .vtk.)
"""

from __future__ import annotations

import base64
import re
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from embrun.errors import SequenceError
from embrun.io.atomic import atomic_path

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
    text = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
        'header_type="UInt64">\n<UnstructuredGrid>\n'
        f'<Piece NumberOfPoints="{n}" NumberOfCells="{n}">\n'
        f"<PointData>{point_data}</PointData>\n"
        f"<Points>{_data_array('Points', pos)}</Points>\n"
        "<Cells>"
        f"{_data_array('connectivity', np.arange(n, dtype=np.int64))}"
        f"{_data_array('offsets', np.arange(1, n + 1, dtype=np.int64))}"
        f"{_data_array('types', np.full(n, VTK_VERTEX, dtype=np.uint8))}"
        "</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n"
    )
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="ascii")
    return path


def write_pvd(path: str | Path, entries: list[tuple[float, Path]]) -> Path:
    """A ParaView collection: (time, file) pairs, files relative to the .pvd's folder."""
    path = Path(path)
    rows = "".join(
        f'  <DataSet timestep="{t!r}" group="" part="0" '
        f"file={quoteattr(Path(f).relative_to(path.parent).as_posix())}/>\n"
        for t, f in entries
    )
    text = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" '
            f'byte_order="LittleEndian">\n<Collection>\n{rows}</Collection>\n</VTKFile>\n')
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="ascii")
    return path


_ARRAY = re.compile(r'<DataArray type="(\w+)" Name="([^"]*)" NumberOfComponents="(\d+)" '
                    r'format="binary">([^<]*)</DataArray>')


def read_vtu_points(path: str | Path) -> dict[str, np.ndarray]:
    """Read back a .vtu written by :func:`write_vtu_points` (``Points`` → ``position``)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii")
    except OSError as e:
        raise SequenceError(f"VTU file '{path}' cannot be read: {e}") from None
    out: dict[str, np.ndarray] = {}
    for vtk_t, name, comps, payload in _ARRAY.findall(text):
        raw = base64.b64decode(payload)
        nbytes = int(np.frombuffer(raw[:8], dtype="<u8")[0])
        a = np.frombuffer(raw[8 : 8 + nbytes], dtype=np.dtype(_NUMPY_TYPES[vtk_t]).newbyteorder("<"))
        if int(comps) > 1:
            a = a.reshape(-1, int(comps))
        if name not in ("connectivity", "offsets", "types"):
            out["position" if name == "Points" else name] = a.copy()
    if "position" not in out:
        raise SequenceError(f"'{path}' has no Points")
    return out


def read_pvd(path: str | Path) -> list[tuple[float, str]]:
    """(time, relative file) pairs of a .pvd collection."""
    text = Path(path).read_text(encoding="ascii")
    return [(float(t), f) for t, f in re.findall(r'timestep="([^"]+)"[^>]*file="([^"]+)"', text)]
