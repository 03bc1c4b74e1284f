"""`embrun surface`: a triangle mesh of the liquid surface for every frame (splashsurf)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from embrun.cli.common import app, console, handles_bad_input
from embrun.cli.locking import writes_into_run
from embrun.cli.progress import frame_progress
from embrun.io.exporters import parse_frames
from embrun.io.sequence import read_sequence
from embrun.io.surface_mesh import surface_dir
from embrun.post.surface import SurfaceParams, mesh_sequence
from embrun.splash.surface_waves import up_index, wave_displacement


@app.command()
@handles_bad_input
@writes_into_run("out")
def surface(
    out: Annotated[Path, typer.Argument(help="Sequence folder (written by `embrun run`).")],
    smoothing_length: Annotated[float, typer.Option(
        help="SPH smoothing length, in particle radii.")] = 2.0,
    iso: Annotated[float, typer.Option(help="Iso value of the colour field.")] = 0.6,
    cube_size: Annotated[float, typer.Option(
        help="Marching-cubes cell size, in particle radii.")] = 0.5,
    mesh_smoothing: Annotated[int, typer.Option(
        help="Weighted Laplacian smoothing iterations of the mesh.")] = 20,
    normal_smoothing: Annotated[int, typer.Option(
        help="Smoothing iterations of the vertex normals.")] = 10,
    grid_offset: Annotated[float, typer.Option(
        help="Frames with a grid level set (hybrid): its liquid is meshed from this depth below "
             "its surface, in particle radii (the particles make the surface above).")] = 4.0,
    frames: Annotated[str | None, typer.Option(help="Frames a:b (b excluded).")] = None,
    resume: Annotated[bool, typer.Option(
        help="Skip frames that already have meshes.")] = False,
    waves: Annotated[bool, typer.Option(
        help="Displace the meshes by the wave heights of an `embrun splash` output.")] = True,
) -> None:
    """Mesh every frame into OUT/surface/mesh_NNNNN.obj and .ply (normals, velocity).

    The fine splash particles of an `embrun splash` output are not meshed (the renderer
    draws them as spheres); its bulk's meshes move along their normals by its wave heights.
    Frames holding a grid level set (the hybrid solver's) are meshed as one surface of the
    particles' liquid and the grid's."""
    seq = read_sequence(out)
    params = SurfaceParams(smoothing_length, iso, cube_size, mesh_smoothing, normal_smoothing, grid_offset)
    selected = parse_frames(frames, len(seq))
    displace = wave_displacement(up_index(seq.meta)) if waves else None
    with frame_progress("surface") as update:
        done = mesh_sequence(seq, params, selected, resume=resume, progress=update, displace=displace)
    skipped = len(selected) - len(done)
    console.print(f"meshed {len(done)} frame(s) into {surface_dir(seq.path)}"
                  + (f" ({skipped} already done)" if skipped else ""))
