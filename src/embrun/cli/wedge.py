"""`embrun wedge`: a scene run for every combination of a few varied values, on Ray."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from embrun.cli.common import app, console, err_console, handles_bad_input

#: exit code of a wedge where one or more samples failed (the others finished; see wedge.json)
EXIT_SAMPLES_FAILED = 1

_MARK = {"ok": "[green]ok[/]", "failed": "[red]failed[/]", "interrupted": "[yellow]interrupted[/]"}


class _Bar:
    """One bar for the whole job; a line for each sample as it ends."""

    def __init__(self, bar: Progress) -> None:
        self.bar, self.task, self.shown = bar, None, set()

    def __call__(self, records: list[dict[str, Any]]) -> None:
        counts = {s: sum(r["status"] == s for r in records) for s in ("ok", "failed", "running", "pending")}
        if self.task is None:
            self.task = self.bar.add_task("wedge", total=len(records))
            self.shown = {r["sample"] for r in records if r["status"] == "ok"}  # kept from an earlier run
        for r in records:
            if r["status"] in ("ok", "failed") and r["sample"] not in self.shown:
                self.shown.add(r["sample"])
                why = f": {r['error']}" if r["error"] else ""
                wall = f" ({r['wall_time']:.1f} s)" if r["wall_time"] is not None else ""
                self.bar.console.print(f"{_MARK[r['status']]} {r['sample']}{wall}{why}",
                                       highlight=False, soft_wrap=True)
        self.bar.update(self.task, completed=counts["ok"] + counts["failed"],
                        description=f"wedge: {counts['ok']} ok, {counts['failed']} failed, "
                                    f"{counts['running']} running, {counts['pending']} waiting")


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

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=err_console, transient=False, disable=not progress) as bar:
        result = run_wedge(scene, vary, output, zip_values=zip_values, address=address, workers=workers,
                           cpus_per_run=cpus_per_run, resume=resume, device=device, progress=_Bar(bar))
    n, failed = len(result.records), len(result.failed)
    kept = f", {len(result.skipped)} kept from before" if result.skipped else ""
    console.print(f"{n - failed} of {n} samples ok{kept}; index: {output / 'wedge.json'}, "
                  f"contact sheet: {result.contact_sheet}", highlight=False, soft_wrap=True)
    if failed:
        err_console.print(f"[bold red]{failed} of {n} samples failed:[/] "
                          + ", ".join(r["sample"] for r in result.failed), soft_wrap=True)
        raise typer.Exit(EXIT_SAMPLES_FAILED)
