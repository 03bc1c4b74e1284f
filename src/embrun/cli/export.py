"""`embrun export`: a Sequence as PLY, VTK (.vtu + .pvd), USD or BGEO files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from embrun.cli.common import app, console, handles_bad_input
from embrun.cli.locking import writes_into_run
from embrun.cli.progress import frame_progress
from embrun.errors import SceneError
from embrun.io.exporters import FORMATS, export_sequence, parse_frames
from embrun.io.sequence import read_sequence


@app.command()
@handles_bad_input
@writes_into_run("out", "output")
def export(
    out: Annotated[Path, typer.Argument(help="Sequence folder (written by `embrun run`).")],
    format: Annotated[str, typer.Option("--format", "-f",
                                        help="ply | vtk | usd | bgeo")] = "ply",
    output: Annotated[Path | None, typer.Option(
        "--output", "-o", help="Output folder (default OUT/export/FORMAT).")] = None,
    frames: Annotated[str | None, typer.Option(
        help="Frames a:b (b excluded, like Python; either end may be left out).")] = None,
    attributes: Annotated[str | None, typer.Option(
        help="Only these attributes besides the positions, comma-separated (e.g. velocity,density; "
             "'' for positions only).")] = None,
) -> None:
    """Export particles for Houdini (bgeo), Blender/MeshLab (ply), ParaView (vtk), Omniverse (usd)."""
    fmt = format.lower()
    if fmt not in FORMATS:
        raise SceneError(f"--format '{format}' is not one of {', '.join(FORMATS)}")
    seq = read_sequence(out)
    selected = parse_frames(frames, len(seq))
    with frame_progress(f"export {fmt}") as update:
        only = None if attributes is None else [a.strip() for a in attributes.split(",") if a.strip()]
        paths = export_sequence(seq, fmt, output, selected, progress=update, attributes=only)
    console.print(f"wrote {len(paths)} file(s) to {paths[0].parent}")
