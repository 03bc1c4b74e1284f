"""`embrun splash`: a new Sequence with the splash of IN upsampled into fine ballistic particles."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from embrun.cli.common import app, console, handles_bad_input
from embrun.cli.locking import writes_into_run
from embrun.cli.progress import frame_progress
from embrun.io.sequence import read_sequence
from embrun.splash import SplashParams, upsample
from embrun.splash.ballistic import AirDrag
from embrun.splash.classify import ClassifyParams
from embrun.splash.wave_coupling import WaveParams


@app.command()
@handles_bad_input
@writes_into_run("input", "output")
def splash(
    input: Annotated[Path, typer.Argument(help="Sequence folder with particle ids and velocities.")],
    output: Annotated[Path | None, typer.Option(
        "--output", "-o", help="Output Sequence folder (default IN/splash).")] = None,
    factor: Annotated[int, typer.Option(help="Fine particles per splash particle (>= 2).")] = 16,
    seed: Annotated[int, typer.Option(help="Seed of the fine particles' placement and jitter.")] = 0,
    substeps: Annotated[int, typer.Option(help="Flight sub-steps per frame (RK4).")] = 8,
    jitter: Annotated[float, typer.Option(
        help="Random velocity, x the splash neighbours' unexplained velocity spread.")] = 2.0,
    neighbourhood: Annotated[float, typer.Option(
        help="Widest reach (particle radii) for a new splash particle's splash neighbours: from 4 r, "
             "doubled until 4 are found.")] = 32.0,
    min_neighbours: Annotated[int, typer.Option(
        help="Fewer neighbours within two particle spacings: not bulk.")] = 15,
    tolerance: Annotated[float, typer.Option(
        help="Ballistic when |acceleration - g| <= tolerance |g|.")] = 0.25,
    enter: Annotated[int, typer.Option(help="Candidate frames in a row to become splash.")] = 2,
    leave: Annotated[int, typer.Option(help="Other frames in a row to become bulk again.")] = 3,
    rho_air: Annotated[float, typer.Option(help="Air density, kg/m^3 (drag).")] = 1.2,
    drag_coefficient: Annotated[float, typer.Option(help="Drag coefficient of a droplet.")] = 0.47,
    rho_liquid: Annotated[float, typer.Option(help="Liquid density, kg/m^3.")] = 1000.0,
    wave_speed: Annotated[float | None, typer.Option(
        help="Surface wave speed, m/s (default: capillary-gravity waves at the droplets' scale).")] = None,
    damping: Annotated[float | None, typer.Option(
        help="Wave damping, 1/s (default: viscous damping of that wave in water).")] = None,
    source_strength: Annotated[float, typer.Option(
        help="Factor on each re-entry's impulse as a wave source.")] = 1.0,
    follow: Annotated[bool, typer.Option(
        help="At each frame, fine particles take on their parent's deviation from free flight.")] = True,
    resume: Annotated[bool, typer.Option(
        help="Continue an interrupted run into OUT from its last checkpoint (same parameters).")] = False,
) -> None:
    """Replace the splash particles of IN by FACTOR fine particles each, in ballistic flight."""
    seq = read_sequence(input)
    params = SplashParams(factor=factor, seed=seed, substeps=substeps, jitter=jitter, follow=follow,
                          neighbourhood=neighbourhood,
                          classify=ClassifyParams(min_neighbours, tolerance, enter, leave),
                          drag=AirDrag(rho_air, drag_coefficient, rho_liquid),
                          waves=WaveParams(wave_speed=wave_speed, damping=damping,
                                           source_strength=source_strength))
    with frame_progress("splash") as update:
        done = upsample(seq, output, params, progress=update, resume=resume)
    console.print(f"upsampled {len(done)} frame(s) into {output or seq.path / 'splash'}")
