"""`embrun render`: preview PNGs + MP4 of a Sequence (CPU only), and its diagnostics plot."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from embrun.cli.common import UsageError, app, console, handles_bad_input
from embrun.cli.locking import writes_into_run
from embrun.cli.progress import frame_progress
from embrun.io.exporters import parse_frames
from embrun.io.owned_outputs import claim_outputs
from embrun.io.sequence import read_sequence
from embrun.render.diagnostics import plot_diagnostics
from embrun.render.preview import render_sequence, render_side_by_side


@app.command()
@handles_bad_input
@writes_into_run("out", "output")
def render(
    out: Annotated[Path, typer.Argument(help="Sequence folder (written by `embrun run`).")],
    output: Annotated[Path | None, typer.Option(
        "--output", "-o", help="Output folder (default OUT/render).")] = None,
    width: Annotated[int, typer.Option(help="Image width in pixels (even).")] = 960,
    height: Annotated[int, typer.Option(help="Image height in pixels (even).")] = 540,
    surface: Annotated[bool, typer.Option(
        help="Draw the surface meshes of `embrun surface` instead of particles.")] = False,
    side_by_side: Annotated[list[Path] | None, typer.Option(
        help="Another Sequence to show to the right of OUT (repeat for a third panel).")] = None,
    labels: Annotated[str | None, typer.Option(
        help='Panel labels for --side-by-side, "A,B" (or "A,B,C").')] = None,
    diagnostics: Annotated[bool, typer.Option(
        help="Also plot dt, iterations, density error, energy to diagnostics.png.")] = True,
    frames: Annotated[str | None, typer.Option(help="Frames a:b (b excluded).")] = None,
) -> None:
    """Render particles (coloured by speed) or surfaces to PNG frames and an MP4."""
    seq = read_sequence(out)
    selected = parse_frames(frames, len(seq))
    out_dir = output if output is not None else seq.path / "render"
    with frame_progress("render") as update:
        if side_by_side:
            seqs = [seq, *(read_sequence(p) for p in side_by_side)]
            names = [n.strip() for n in (labels or ",".join(s.path.name for s in seqs)).split(",")]
            if len(names) != len(seqs):
                raise UsageError(f'--labels "{labels}": expected {len(seqs)} comma-separated labels')
            pngs, mp4 = render_side_by_side(seqs, out_dir, tuple(names), width, height, surface,
                                            update, selected)
        else:
            if labels is not None:
                raise UsageError("--labels needs --side-by-side")
            pngs, mp4 = render_sequence(seq, out_dir, width, height, surface, update, selected)
    console.print(f"wrote {len(pngs)} frames and {mp4}")
    if diagnostics:
        (png,) = claim_outputs(out_dir, [Path(out_dir) / "diagnostics.png"])
        console.print(f"wrote {plot_diagnostics(seq, png)}")
