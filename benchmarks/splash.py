"""Benchmark: splash upsampling of a coarse run against a run at half its particle radius.

The double dam break (scenes/double_dam_break.json) is simulated at particle radius 2r (the
input) and at r (the fine run, 8x the particles); the input is upsampled x16 by
`embrun splash`. Reported: the post-process's wall time against both simulations' times,
splash particles per second, and over the splash frames (frames where the input and the fine
run both have splash) the Chamfer distance of the upsampled splash particles to the fine run's
(classified by the same classifier) against that of the input's splash particles, and the
splash volume of each against the fine run's. Also renders input | upsampled | fine run side
by side (benchmarks/results/splash_side_by_side.mp4). Results: benchmarks/results/splash.json.

The default r = 0.0075 makes both runs sample the same water: 2r and r lattices both fit the
0.3 m columns a whole number of times (10 and 20 particles across). At r = 0.01 the 2r run's
lattice puts 8 particles across the left column and 7 across the right (1,200 against 1,050
particles), so its columns meet off the middle and its splash is not the fine run's scene.

    uv run python benchmarks/splash.py [--radius 0.0075] [--end-time 1.2] [--keep DIR] [--no-follow]
        [--result NAME] [--no-video] [--repeats N]

With ``--keep DIR`` the two simulations are kept in DIR and reused by the next run with the
same DIR (only the post-process and the measures run again: how to try a change of the
method on the same runs). benchmarks/splash_floor.py reads such a DIR: where the Chamfer
distance comes from and what placements about the input could reach.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

from benchmarks.common import RESULTS, run_embrun, scratch, write_result  # noqa: E402
from embrun.io.sequence import read_sequence  # noqa: E402
from embrun.splash import SplashParams, upsample  # noqa: E402
from embrun.splash.metrics import compare_splash, splash_sets  # noqa: E402

SCENE = ROOT / "scenes" / "double_dam_break.json"


def simulate(radius: float, end_time: float, out: Path, threads: int) -> float:
    """Run the scene at ``radius`` into ``out`` (unless a finished run is there); its wall time."""
    summary = out / "summary.json"
    if not summary.is_file():
        scene = json.loads(SCENE.read_text())
        scene["solver"]["particle_radius"] = radius
        scene["output"]["end_time"] = end_time
        run_embrun(scene, out, threads)
    return float(json.loads(summary.read_text())["wall_time"])


def side_by_side(coarse, up, fine, width: int, height: int, name: str) -> Path:
    from embrun.render.preview import render_side_by_side

    out = scratch("splash-render")
    _, mp4 = render_side_by_side([coarse, up, fine], out, ("input 2r", "upsampled x16", "fine run r"),
                                 width, height)
    target = RESULTS / f"{name}_side_by_side.mp4"
    target.write_bytes(mp4.read_bytes())
    return target


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=0.0075, help="the fine run's particle radius r")
    ap.add_argument("--end-time", type=float, default=1.2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2, help="post-process runs (fastest kept)")
    ap.add_argument("--keep", type=Path, default=None, help="folder for the runs (reused when there)")
    ap.add_argument("--follow", action=argparse.BooleanOptionalAction, default=True,
                    help="fine particles follow their parent's deviation from free flight (SplashParams.follow)")
    ap.add_argument("--result", default="splash", help="name of the result (RESULTS/NAME.json, NAME_side_by_side.mp4)")
    ap.add_argument("--video", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=180)
    args = ap.parse_args()
    from embrun import launch

    launch.set_cpu_threads(args.threads)
    work = args.keep or scratch("splash")
    work.mkdir(parents=True, exist_ok=True)
    t_coarse = simulate(2.0 * args.radius, args.end_time, work / "coarse", args.threads)
    t_fine = simulate(args.radius, args.end_time, work / "fine", args.threads)
    coarse = read_sequence(work / "coarse")
    params = SplashParams(follow=args.follow)
    walls = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        upsample(coarse, work / "upsampled", params)
        walls.append(time.perf_counter() - t)
    t_post = min(walls)
    up = read_sequence(work / "upsampled")
    fine = read_sequence(work / "fine")
    up_sets, coarse_sets = splash_sets(up), splash_sets(coarse, params.classify)
    fine_sets = splash_sets(fine, params.classify)
    fine_particles = sum(len(s.position) for s in up_sets)
    result = {
        "scene": SCENE.name, "end_time": args.end_time, "threads": args.threads,
        "input_radius": 2.0 * args.radius, "fine_radius": args.radius, "factor": params.factor,
        "input_particles": len(coarse[0]), "fine_run_particles": len(fine[0]), "frames": len(coarse),
        "input_sim_wall_s": t_coarse, "fine_sim_wall_s": t_fine, "post_wall_s": t_post,
        "all_post_wall_s": walls, "post_vs_fine_sim": t_post / t_fine, "post_vs_input_sim": t_post / t_coarse,
        "splash_fine_particle_frames": fine_particles,
        "splash_particles_per_s": fine_particles / t_post,
        "params": {"classify": vars(params.classify), "jitter": params.jitter, "substeps": params.substeps,
                   "follow": params.follow, "neighbourhood": params.neighbourhood},
        **compare_splash(up_sets, coarse_sets, fine_sets),
    }
    if args.video:
        result["video"] = str(side_by_side(coarse, up, fine, args.width, args.height, args.result).relative_to(ROOT))
    path = write_result(args.result, result)
    summary = {k: v for k, v in result.items() if k != "frames"}
    print(json.dumps(summary, indent=2, default=float))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
