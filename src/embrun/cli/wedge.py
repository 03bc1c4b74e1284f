"""`embrun wedge`: a scene run for every combination of a few varied values, on Ray."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from embrun.cli.common import app, handles_bad_input
from embrun.cli.job_bar import job_bar, report


@app.command()
@handles_bad_input
def wedge(
    scene: Annotated[Path, typer.Argument(help="scene file (.json or .toml)")],
    vary: Annotated[list[str], typer.Option(help="a scene key and its values: key.sub=v1,v2,... (repeat it)")],
    output: Annotated[Path, typer.Option("-o", "--output", help="folder of the samples and the index")],
    zip_values: Annotated[bool, typer.Option("--zip", help="the i-th values together, not every combination")] = False,
    address: Annotated[str | None, typer.Option(help="a running Ray cluster: auto | ray://host:10001")] = None,
    workers: Annotated[int | None, typer.Option(help="samples at once (default: cores / --cpus-per-run)")] = None,
    cpus_per_run: Annotated[int, typer.Option(help="CPU threads of each run")] = 1,
    resume: Annotated[bool, typer.Option(help="keep finished samples, continue killed ones, run the rest")] = False,
    device: Annotated[str, typer.Option(help="auto | cpu | cuda | cuda:N")] = "cpu",
    progress: Annotated[bool, typer.Option(help="show a progress bar")] = True,
) -> None:
    """Run SCENE once for each combination of the --vary values into OUTPUT/<name>_<key>=<value>...,
    with OUTPUT/wedge.json, wedge.csv and contact_sheet.png. Exit 0: every sample ok; 1: some
    failed (named in the index); 2: bad input, nothing started."""
    from embrun.batch import wedge as run_wedge

    with job_bar("wedge", "sample", "ok", progress) as bar:
        result = run_wedge(scene, vary, output, zip_values=zip_values, address=address, workers=workers,
                           cpus_per_run=cpus_per_run, resume=resume, device=device, progress=bar)
    report(result, "ok", "sample", f"index: {output / 'wedge.json'}, contact sheet: {result.contact_sheet}")
