"""`embrun upres`: a new Sequence, IN up-resed by a trained model (needs the extra `neural`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from embrun.cli.common import app, console, handles_bad_input
from embrun.cli.locking import writes_into_run
from embrun.cli.progress import frame_progress
from embrun.io.sequence import read_sequence
from embrun.neural.extra import require_torch


@app.command()
@handles_bad_input
@writes_into_run("input", "output")
def upres(
    input: Annotated[Path, typer.Argument(help="LR Sequence folder with particle ids and velocities.")],
    output: Annotated[Path | None, typer.Option(
        "--output", "-o", help="Output Sequence folder (default IN/upres).")] = None,
    model: Annotated[Path | None, typer.Option(help="Model file of `embrun train` (default: the shipped one).")] = None,
    blend: Annotated[float | None, typer.Option(
        help="Per frame, the fraction of the way from the advected result to the new prediction "
             "(default: UpresParams's, 0.6).")] = None,
    threads: Annotated[int | None, typer.Option(help="CPU threads (default: all cores)")] = None,
) -> None:
    """Carry IN's particles onto the shape of a high-resolution run and split each into children
    (the network), temporally coherent, into a new Sequence."""
    require_torch("embrun upres")
    from embrun.neural.train import use_cpu_threads
    from embrun.neural.upres import UpresParams
    from embrun.neural.upres import upres as run_upres

    use_cpu_threads(threads)
    seq = read_sequence(input)
    params = UpresParams() if blend is None else UpresParams(blend=blend)
    with frame_progress("upres") as update:
        done = run_upres(seq, output, model, params, progress=update)
    console.print(f"up-resed {len(done)} frame(s) into {output or seq.path / 'upres'}", highlight=False)
