"""`embrun run`, `embrun demo` and `embrun schema`."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from embrun import launch
from embrun.cli.common import UsageError, app, console, err_console, handles_bad_input
from embrun.cli.locking import writes_run
from embrun.errors import BlowUpError
from embrun.scene import json_schema, load_scene
from embrun.simulation import RunSummary, Simulation

#: exit code of a run stopped by the NaN / blow-up guard (its complete frames stay on disk)
EXIT_BLOWUP = 3


def print_kept(kept: list[str], shown: int = 20) -> None:
    """Name the files ``--force`` left in place (not embrun's, or changed since it wrote them)."""
    if kept:
        more = f" and {len(kept) - shown} more" if len(kept) > shown else ""
        console.print(f"--force kept {len(kept)} files that embrun did not write or that changed since: "
                      + ", ".join(kept[:shown]) + more, highlight=False, soft_wrap=True)


def print_summary(summary: RunSummary) -> None:
    print_kept(summary.kept)
    if summary.steps == 0:
        if summary.resumed_from_frame is not None:
            console.print(f"{summary.output}: already complete (resumed at frame {summary.resumed_from_frame}); "
                          "nothing to simulate — give a later --end-time to extend it")
        else:
            console.print(f"{summary.output}: only the initial frame written — the end time comes before the "
                          "next frame; give a later --end-time")
        return
    table = Table(title=f"{summary.solver} on {summary.device}: {summary.output}", show_header=True)
    table.add_column("phase")
    table.add_column("time (s)", justify="right")
    table.add_column("share", justify="right")
    step_total = summary.phase_times.get("step", 0.0)
    for name, secs in sorted(summary.phase_times.items(), key=lambda kv: -kv[1]):
        if name in ("step", "output"):
            continue
        share = f"{100 * secs / step_total:.0f} %" if step_total else ""
        table.add_row(name, f"{secs:.2f}", share)
    table.add_row("[bold]all steps", f"{step_total:.2f}", "100 %")
    table.add_row("output", f"{summary.phase_times.get('output', 0.0):.2f}", "")
    console.print(table)
    stats = Table(show_header=False, box=None)
    if summary.resumed_from_frame is not None:
        stats.add_row("resumed from", f"frame {summary.resumed_from_frame} (checkpoint)")
    stats.add_row("particles", f"{summary.particles:,}")
    stats.add_row("frames written", str(summary.frames_written))
    stats.add_row("steps", str(summary.steps))
    stats.add_row("simulated time", f"{summary.simulated_time:.3f} s")
    stats.add_row("wall time", f"{summary.wall_time:.2f} s ({summary.wall_per_simulated_second:.1f} s per simulated s)")
    stats.add_row("mean dt", f"{summary.mean_dt * 1e3:.3f} ms")
    for k, v in summary.step_means.items():
        label = f"mean {k.replace('_', ' ')}"
        stats.add_row(label, f"{100 * v:.4f} %" if "error" in k else f"{v:.2f}")
    console.print(stats)


def execute_run(
    scene_path: Path | None,
    output: Path,
    device: str,
    end_time: float | None,
    resume: bool,
    force: bool,
    overrides: list[str],
    threads: int | None,
    progress: bool,
) -> RunSummary:
    if threads is not None:
        if threads < 1:
            raise UsageError(f"--threads {threads}: give 1 or more CPU threads")
        launch.set_cpu_threads(threads)
    # a malformed EMBRUN_THREADS, EMBRUN_SPIN_US or CPU switch is refused here, before anything is written
    launch.cpu_threads()
    launch.cpu_spin_us()
    launch.check_cpu_switches()
    scene = load_scene(scene_path, overrides) if scene_path is not None else None
    sim = Simulation(scene, output, device=device, end_time=end_time, resume=resume, force=force)
    try:
        summary = sim.run(progress=progress)
    except BlowUpError as e:
        err_console.print(f"[bold red]run stopped:[/] {e}\ncomplete frames are kept in '{output}'")
        raise typer.Exit(EXIT_BLOWUP) from None
    print_summary(summary)
    return summary


@app.command()
@handles_bad_input
@writes_run("output")
def run(
    scene: Annotated[Path, typer.Argument(help="scene file (.json or .toml)")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Sequence folder to write")],
    device: Annotated[str, typer.Option(help="auto | cpu | cuda | cuda:N")] = "auto",
    end_time: Annotated[float | None, typer.Option(help="simulated seconds (overrides output.end_time)")] = None,
    resume: Annotated[bool, typer.Option(help="continue from the last checkpoint in OUTPUT")] = False,
    force: Annotated[bool, typer.Option(help="replace an existing run in OUTPUT")] = False,
    set_: Annotated[list[str] | None, typer.Option("--set", help="override a scene field: key.sub=value")] = None,
    threads: Annotated[int | None, typer.Option(help="CPU threads (default: all cores)")] = None,
    progress: Annotated[bool, typer.Option(help="show a progress bar")] = True,
) -> None:
    """Simulate SCENE into the Sequence folder OUTPUT."""
    execute_run(scene, output, device, end_time, resume, force, set_ or [], threads, progress)


def bundled_scene(name: str) -> Path:
    """Path of an example scene shipped in scenes/ (repository checkout)."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / "scenes" / name
        if candidate.is_file():
            return candidate
    with resources.as_file(resources.files("embrun") / "scenes" / name) as p:
        return Path(p)


@app.command()
@handles_bad_input
@writes_run("output")
def demo(
    output: Annotated[Path, typer.Option("-o", "--output")] = Path("out/demo"),
    device: Annotated[str, typer.Option(help="auto | cpu | cuda")] = "auto",
    end_time: Annotated[float, typer.Option(help="simulated seconds")] = 1.0,
    force: Annotated[bool, typer.Option(help="replace an earlier demo run")] = True,
) -> None:
    """Run the dam-break demo to finished frames, a preview video and a diagnostics plot."""
    from embrun.io.owned_outputs import claim_outputs
    from embrun.io.sequence import read_sequence
    from embrun.render.diagnostics import plot_diagnostics
    from embrun.render.preview import render_sequence

    scene = bundled_scene("dam_break.json")
    console.print(f"[bold]embrun demo[/]: {scene.name} -> {output}")
    execute_run(scene, output, device, end_time, False, force, [], None, True)
    seq = read_sequence(output)
    pngs, mp4 = render_sequence(seq, output / "render", 960, 540)
    (png,) = claim_outputs(output, [output / "diagnostics.png"])  # --force replaces it next time
    plot = plot_diagnostics(seq, png)
    console.print(f"frames: {output / 'frames'}\npreview: {mp4} ({len(pngs)} PNG frames)\ndiagnostics: {plot}")


@app.command()
@handles_bad_input
def schema(
    output: Annotated[Path | None, typer.Option("-o", "--output", help="write to a file")] = None,
) -> None:
    """Print the scene file's JSON Schema (for editor completion)."""
    text = json.dumps(json_schema(), indent=2)
    if output is None:
        typer.echo(text)
    else:
        output.write_text(text + "\n", encoding="utf-8")
