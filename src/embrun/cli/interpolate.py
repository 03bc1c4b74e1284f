"""`embrun interpolate`: a run between two runs of different parameters (optical flow)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from embrun.cli.common import app, console, handles_bad_input
from embrun.cli.locking import writes_run
from embrun.cli.progress import frame_progress
from embrun.io.sequence import read_sequence
from embrun.upres import interpolate as blend
from embrun.upres.correspondence import PairParams
from embrun.upres.flow import FlowParams
from embrun.upres.level_projection import ProjectionParams


@app.command()
@handles_bad_input
@writes_run("output")
def interpolate(
    a: Annotated[Path, typer.Argument(help="Sequence folder of run A.")],
    b: Annotated[Path, typer.Argument(help="Sequence folder of run B (same domain).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Sequence folder to write.")],
    alpha: Annotated[float, typer.Option(help="Fraction of the way from A (0) to B (1).")] = 0.5,
    cells: Annotated[int, typer.Option(help="Cells of the common grid along the domain's longest side.")] = 64,
    align: Annotated[bool, typer.Option(help="Pair frames through key events (else frame i with frame i).")] = True,
    levels: Annotated[int, typer.Option(help="Pyramid levels of the optical flow.")] = FlowParams.levels,
    project_steps: Annotated[int, typer.Option(
        help="Newton steps of the projection onto B's liquid levels after the flow (0: the flow alone).")
    ] = ProjectionParams.steps,
    resume: Annotated[bool, typer.Option(help="Continue an interpolation stopped midway.")] = False,
) -> None:
    """Carry A's particles ALPHA of the way along the optical flow from A's liquid to B's
    (frames paired by key events) into a new Sequence OUTPUT; alpha 0 is A."""
    seq_a, seq_b = read_sequence(a), read_sequence(b)
    params = PairParams(cells=cells, align=align, flow=FlowParams(levels=levels),
                        project=ProjectionParams(steps=project_steps))
    with frame_progress("interpolate") as update:
        out = blend(seq_a, seq_b, alpha, output, params, resume=resume, progress=update)
    console.print(f"wrote {len(out)} frames to {out.path} (alpha {alpha:g})", highlight=False)
