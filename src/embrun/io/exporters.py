"""Export a Sequence to files other tools open: PLY, VTK (.vtu + .pvd), USD, BGEO.

Default output folder: ``OUT/export/<format>/``. Per-frame formats write
``frame_00000.<ext>``; USD writes one stage ``<scene name>.usdc``; VTK adds
``<scene name>.pvd``, and for frames holding a grid level set (the hybrid solver's) its
``frame_00000_grid.vti`` beside each frame (the .pvd's second part). Outputs are claimed
with :mod:`embrun.io.owned_outputs` first: existing files that embrun did not write are never
overwritten.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from embrun.errors import SceneError
from embrun.io.bgeo import write_bgeo
from embrun.io.export_ply import write_points_ply
from embrun.io.export_vtk import write_pvd, write_vti_levelset, write_vtu_points
from embrun.io.grid_levelset import decode_levelset
from embrun.io.owned_outputs import claim_outputs, stamp_outputs
from embrun.io.sequence import Sequence

#: format -> per-frame file extension (None: one file for the whole Sequence)
FORMATS: dict[str, str | None] = {"ply": ".ply", "vtk": ".vtu", "usd": None, "bgeo": ".bgeo"}


def parse_frames(spec: str | None, n: int) -> list[int]:
    """``"a:b"`` -> frames a..b-1 (Python slice; either end may be left out, negatives count
    from the end); ``"a"`` -> frame a; None -> all ``n`` frames."""
    if spec is None or spec.strip() in ("", ":"):
        return list(range(n))
    try:
        if ":" in spec:
            a, b = spec.split(":", 1)
            sl = slice(int(a) if a.strip() else None, int(b) if b.strip() else None)
        else:
            i = int(spec)
            sl = slice(i, i + 1 if i != -1 else None)
    except ValueError:
        raise SceneError(f"'{spec}': expected a:b (e.g. 0:10) or one frame number", param="frames") \
            from None
    frames = list(range(n))[sl]
    if not frames:
        raise SceneError(f"'{spec}' selects no frame (the sequence has {n} frames)", param="frames")
    return frames


def _stem(seq: Sequence) -> str:
    name = str(seq.scene.get("name", "scene")) if isinstance(seq.scene, dict) else "scene"
    # at most 100 characters: a file name holds 255 bytes, with its suffix and temporary prefix
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)[:100] or "scene"


def export_sequence(seq: Sequence, fmt: str, out_dir: str | Path | None = None,
                    frames: list[int] | None = None,
                    progress: Callable[[int, int], None] | None = None,
                    attributes: list[str] | None = None) -> list[Path]:
    """Write ``frames`` (default all) of ``seq`` as ``fmt``; return the files written.
    ``attributes``: only these per-particle attributes besides the positions (default all;
    per-frame formats only)."""
    if fmt not in FORMATS:
        raise SceneError(f"'{fmt}' is not one of {', '.join(FORMATS)}", param="fmt")
    out = Path(out_dir) if out_dir is not None else seq.path / "export" / fmt
    frames = list(range(len(seq))) if frames is None else frames
    if not frames:
        raise SceneError(f"'{seq.path}' has no frames to export")
    if fmt == "usd":
        from embrun.io.usd import write_usd  # usd-core is slow to import: only when asked

        (path,) = claim_outputs(out, [out / f"{_stem(seq)}.usdc"])
        written = [write_usd(seq, path, frames, progress)]
        stamp_outputs(out, written)
        return written
    if attributes is not None and fmt == "usd":
        raise SceneError("only the per-frame formats leave attributes out, not usd", param="attributes")
    ext = FORMATS[fmt]
    paths = [out / f"frame_{i:05d}{ext}" for i in frames]
    pvd = out / f"{_stem(seq)}.pvd"
    # a Sequence whose first frame holds a grid level set: every frame's grid as ImageData
    grids = ([out / f"frame_{i:05d}_grid.vti" for i in frames]
             if fmt == "vtk" and decode_levelset(seq[frames[0]]) is not None else [])
    claim_outputs(out, paths + grids + ([pvd] if fmt == "vtk" else []))
    entries: list[tuple[float, Path]] = []
    parts: list[int] = []
    for k, (i, path) in enumerate(zip(frames, paths, strict=True)):
        fr = seq[i]
        entries.append((fr.time, path))
        parts.append(0)
        attrs = fr.attributes if attributes is None else \
            {k: v for k, v in fr.attributes.items() if k == "position" or k in attributes}
        if fmt == "ply":
            write_points_ply(path, attrs)
        elif fmt == "vtk":
            write_vtu_points(path, attrs)
            if grids and (grid := decode_levelset(fr)) is not None:
                entries.append((fr.time, write_vti_levelset(grids[k], grid)))
                parts.append(1)
        else:
            write_bgeo(path, attrs, pscale=seq.particle_radius if attributes is None else None)
        if progress is not None:
            progress(k + 1, len(frames))
    if fmt == "vtk":
        write_pvd(pvd, entries, parts)
        paths = [p for _, p in entries] + [pvd]
    stamp_outputs(out, paths)  # --force then keeps a file someone changed since
    return paths
