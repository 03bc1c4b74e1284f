"""`embrun import`: numbered PLY / BGEO / VTK point files from other tools as a Sequence."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from embrun.cli.common import app, console, handles_bad_input
from embrun.cli.locking import writes_run
from embrun.cli.progress import frame_progress
from embrun.io.importer import import_points


@app.command("import")
@handles_bad_input
@writes_run("output")
def import_(
    folder: Annotated[Path, typer.Argument(help="Folder of numbered point files (frame_0001.ply, fluid_12.vtk, ...)")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Sequence folder to write")],
    fps: Annotated[float | None, typer.Option(
        help="frame rate (required unless the files carry times: .vtu frames with a .pvd)")] = None,
    pattern: Annotated[str | None, typer.Option(
        help="only the files matching this glob (e.g. 'ParticleData_Fluid_*.vtk')")] = None,
    particle_radius: Annotated[float | None, typer.Option(
        help="particle radius (default: half the median nearest-neighbour distance in the first frame)")] = None,
    up_axis: Annotated[str, typer.Option(help="y | z")] = "y",
    reach: Annotated[float | None, typer.Option(
        help="matching ids: how far from its predicted position a particle may be found (default 2 radii)")] = None,
    resume: Annotated[bool, typer.Option(help="continue an import stopped midway")] = False,
    force: Annotated[bool, typer.Option(help="replace an existing Sequence in OUTPUT")] = False,
) -> None:
    """Import the point files in FOLDER (position; velocity and id when present, else by
    finite differences and by matching particles across frames) into the Sequence OUTPUT."""
    with frame_progress("import") as update:
        seq = import_points(folder, output, fps=fps, pattern=pattern, particle_radius=particle_radius,
                            up_axis=up_axis, reach=reach, force=force, resume=resume, progress=update)
    info = seq.scene.get("import", {})
    console.print(f"wrote {len(seq)} frames to {seq.path} (ids {info.get('ids')}; velocity "
                  f"{info.get('velocity')}; radius {seq.particle_radius:.4g}, {info.get('particle_radius_source')})",
                  highlight=False, soft_wrap=True)
