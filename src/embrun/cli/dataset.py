"""`embrun dataset`: paired low/high-resolution runs of sampled scenes and their correspondence, on Ray."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from embrun.cli.common import app, handles_bad_input
from embrun.cli.job_bar import job_bar, report


@app.command()
@handles_bad_input
def dataset(
    spec: Annotated[Path, typer.Argument(help="dataset spec (.toml): base scenes, ranges, seed, resolutions")],
    output: Annotated[Path, typer.Option("-o", "--output", help="folder of the dataset")],
    address: Annotated[str | None, typer.Option(help="a running Ray cluster: auto | ray://host:10001")] = None,
    workers: Annotated[int | None, typer.Option(help="runs at once (default: cores / --cpus-per-run)")] = None,
    cpus_per_run: Annotated[int, typer.Option(help="CPU threads of each run")] = 1,
    resume: Annotated[bool, typer.Option(help="keep done samples, continue the others")] = False,
    device: Annotated[str, typer.Option(help="auto | cpu | cuda | cuda:N")] = "cpu",
    progress: Annotated[bool, typer.Option(help="show a progress bar")] = True,
) -> None:
    """Make the paired dataset of SPEC in OUTPUT: for each sample an LR and an HR run
    (OUTPUT/samples/<name>/lr, hr) and the correspondence (lr/correspondence), indexed in
    OUTPUT/dataset.json with the train/test split. Exit 0: every sample done; 1: some
    failed (named in the index); 2: bad input, nothing started."""
    from embrun.batch.dataset import make_dataset

    with job_bar("dataset", "name", "done", progress) as bar:
        result = make_dataset(spec, output, address=address, workers=workers, cpus_per_run=cpus_per_run,
                              resume=resume, device=device, progress=bar)
    report(result, "done", "name", f"index: {output / 'dataset.json'}")
