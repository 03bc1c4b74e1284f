"""`embrun info`: what a Sequence folder holds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from embrun.cli.common import app, console, err_console, handles_bad_input
from embrun.errors import SequenceError
from embrun.io.frame_check import check_frames
from embrun.io.grid_levelset import decode_levelset
from embrun.io.sequence import read_sequence


def read_summary(path: Path) -> dict | None:
    """The last run's summary.json (None when there is none); SequenceError when unreadable."""
    if not path.exists():
        return None
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:  # ValueError: malformed JSON or not UTF-8
        raise SequenceError(f"'{path}' is corrupt: {e}; remove it (only the timing of the last run "
                            "is lost) or run again") from None
    if not isinstance(summary, dict):
        raise SequenceError(f"'{path}' is corrupt: it holds a {type(summary).__name__}, not an object")
    return summary


@app.command()
@handles_bad_input
def info(
    sequence: Annotated[Path, typer.Argument(help="Sequence folder")],
    as_json: Annotated[bool, typer.Option("--json", help="print machine-readable JSON")] = False,
) -> None:
    """Describe a Sequence: solver, frames, particles, time span, checkpoints, last run's timing
    (and the grid level set of a hybrid run's frames).
    Its frames are checked: missing or damaged ones are named and the exit code is 2; files
    in frames/ that are no frame are named in a warning."""
    seq = read_sequence(sequence)
    report = check_frames(seq)
    n = len(seq)
    first = seq[0] if n and 0 not in report.damaged else None
    last = seq[n - 1] if n and n - 1 not in report.damaged else None
    summary_path = seq.path / "summary.json"
    summary = read_summary(summary_path)
    facts = {
        "path": str(seq.path),
        "solver": seq.solver,
        "frames": n,
        "fps": seq.fps,
        "time": [first.time, last.time] if first is not None and last is not None else None,
        "particles": [len(first), len(last)] if first is not None and last is not None else None,
        "particle_radius": seq.particle_radius,
        "attributes": sorted(first.attributes) if first else seq.meta.get("attributes"),
        "domain": seq.meta.get("domain"),
        "checkpoints": seq.checkpoint_indices(),
        "device": seq.meta.get("device"),
        "embrun_version": seq.meta.get("embrun_version"),
    }
    grid = decode_levelset(first) if first is not None else None
    if grid is not None:
        facts["grid_levelset"] = {"cells": list(grid.shape), "dx": grid.dx, "origin": grid.origin.tolist()}
    if seq.derived_from:
        facts["derived_from"] = seq.derived_from
    if summary:
        facts["last_run"] = {k: summary[k] for k in ("steps", "wall_time", "mean_dt", "step_means") if k in summary}
    if report.damaged:
        facts["damaged_frames"] = {str(i): why for i, why in sorted(report.damaged.items())}
    if report.extra:
        facts["extra_files"] = report.extra
    if as_json:
        typer.echo(json.dumps(facts, indent=2))
    else:
        table = Table(show_header=False, title=f"Sequence {seq.path}")
        for k, v in facts.items():
            table.add_row(k, str(v))
        console.print(table)
    if report.extra:
        err_console.print(f"warning: '{seq.path / 'frames'}' holds files that are no frame: "
                          + ", ".join(report.extra), highlight=False, soft_wrap=True)
    if report.damaged:
        raise SequenceError(f"'{seq.path}': {report.message()} (a run's `embrun run --resume` "
                            "writes them again from the checkpoint before them)")
