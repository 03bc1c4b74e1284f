"""`embrun info`: what a Sequence folder holds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from embrun.cli.common import app, console, handles_bad_input
from embrun.errors import SequenceError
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
    """Describe a Sequence: solver, frames, particles, time span, checkpoints, last run's timing."""
    seq = read_sequence(sequence)
    n = len(seq)
    first = seq[0] if n else None
    last = seq[n - 1] if n else None
    summary_path = seq.path / "summary.json"
    summary = read_summary(summary_path)
    facts = {
        "path": str(seq.path),
        "solver": seq.solver,
        "frames": n,
        "fps": seq.fps,
        "time": [first.time, last.time] if n else None,
        "particles": [len(first), len(last)] if n else None,
        "particle_radius": seq.particle_radius,
        "attributes": sorted(first.attributes) if first else seq.meta.get("attributes"),
        "domain": seq.meta.get("domain"),
        "checkpoints": seq.checkpoint_indices(),
        "device": seq.meta.get("device"),
        "embrun_version": seq.meta.get("embrun_version"),
    }
    if seq.derived_from:
        facts["derived_from"] = seq.derived_from
    if summary:
        facts["last_run"] = {k: summary[k] for k in ("steps", "wall_time", "mean_dt", "step_means") if k in summary}
    if as_json:
        typer.echo(json.dumps(facts, indent=2))
        return
    table = Table(show_header=False, title=f"Sequence {seq.path}")
    for k, v in facts.items():
        table.add_row(k, str(v))
    console.print(table)
