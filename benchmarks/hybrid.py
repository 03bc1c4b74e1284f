"""Hybrid narrow-band solver against full DFSPH on drop_in_pool, side by side (issue 16);
writes benchmarks/results/hybrid.json (not a test).

The scene is scenes/drop_in_pool.json (a 1 x 0.5 x 1 m pool, a drop of radius 0.1 m at
1 m/s from 0.8 m) at the given particle radius; both solvers run it with the same radius,
DFSPH tolerances, kernel and CPU threads, each in a fresh process
(benchmarks.common.run_embrun), in turn ``--repeats`` times, the fastest of each kept.
Reports per side: wall time per simulated second (the driver's step phase, and the whole
run), steps, time per step, particles (the hybrid's band and fictitious particles, mean and
peak over the frames), the coarse grid's cells, time per phase (the PhaseTimer totals of
summary.json), peak memory; between them: the speed-up (goal: at least 6x) and the
free-surface height RMS difference (embrun.surface_measures, columns of 2 diameters, over
the matched frames; goal: under one diameter).

Depth scaling (--depth-scaling): the same pool at double depth (1.0 m; the air above and the
drop's height above the surface unchanged) against the normal depth, both over the first
--scaling-end seconds: time per step of each solver at double depth over that at normal
depth (goal for the hybrid: at most 1.15; full DFSPH: about 2).

Memory per band particle: the child's peak resident set (getrusage, ru_maxrss) minus its
resident set after the imports and before the scene is built, over the peak band particle
count of the frames (the whole run's memory, grid and fictitious particles included, charged
to the band).

    uv run python -m benchmarks.hybrid --radius 0.02 --end-time 0.2 --repeats 1   # a smoke run
    uv run python -m benchmarks.hybrid                                            # r = 0.005, 1 s
    uv run python -m benchmarks.hybrid --no-depth-scaling --dfsph-output RUN      # the surface only, against
                                                                                  # a finished DFSPH run
"""

from __future__ import annotations

import argparse
import os
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import alternate, print_table, run_embrun, scratch, write_result

FPS = 30.0
POOL_DEPTH = 0.5
#: the air above the pool and the drop's centre above its surface (drop_in_pool.json)
AIR, DROP_ABOVE, DROP_RADIUS, DROP_SPEED = 0.5, 0.3, 0.1, 1.0


#: hybrid solver settings of this run (--maintenance-travel), on top of the defaults
HYBRID_SETTINGS: dict[str, Any] = {}


def scene(solver: str, radius: float, end_time: float, depth: float = 1.0) -> dict[str, Any]:
    """drop_in_pool at ``radius`` with the pool ``depth`` times as deep (the domain grows by
    the added depth, so the air and the drop's fall stay the same)."""
    pool = POOL_DEPTH * depth
    cfg: dict[str, Any] = {"type": solver, "particle_radius": radius}
    if solver == "hybrid":
        cfg["write_fictitious"] = True  # frames give the fictitious count (kind)
        cfg.update(HYBRID_SETTINGS)
    return {
        "name": f"drop_in_pool_{solver}_depth{depth:g}",
        "domain": {"min": [0.0, 0.0, 0.0], "max": [1.0, pool + AIR, 1.0]},
        "fluids": [{"shape": "box", "min": [0.0, 0.0, 0.0], "max": [1.0, pool, 1.0]},
                   {"shape": "sphere", "center": [0.5, pool + DROP_ABOVE, 0.5], "radius": DROP_RADIUS,
                    "velocity": [0.0, -DROP_SPEED, 0.0]}],
        "solver": cfg,
        "output": {"fps": FPS, "end_time": end_time, "attributes": ["position", "kind"], "checkpoint_every": 0},
    }


def frame_counts(out: Path) -> dict[str, Any]:
    """Particles per kind and grid cells over a run's frames (mean and peak)."""
    from embrun.io.sequence import read_sequence
    from embrun.particles import ParticleKind

    seq = read_sequence(out)
    band, fict, cells = [], [], 0
    for f in seq:
        kind = np.asarray(f["kind"]) if "kind" in f else None
        n = len(f)
        k = int(np.count_nonzero(kind == int(ParticleKind.FICTITIOUS))) if kind is not None else 0
        band.append(n - k)
        fict.append(k)
        if "grid_phi" in f.steps:
            cells = int(np.prod(np.shape(f.steps["grid_phi"])))
    return {"liquid_particles_mean": float(np.mean(band)), "liquid_particles_peak": int(max(band)),
            "fictitious_mean": float(np.mean(fict)), "fictitious_peak": int(max(fict)), "grid_cells": cells}


def side(solver: str, radius: float, end_time: float, threads: int, device: str, depth: float = 1.0,
         timeout: float | None = None) -> dict[str, Any]:
    """One run of ``solver`` in a fresh process, with its counts from the frames; a run that
    fails or runs past ``timeout`` seconds gives its error (``failed``) and an infinite time."""
    out = scratch(f"hybrid-{solver}")
    try:
        res = run_embrun(scene(solver, radius, end_time, depth), out, threads, device, timeout=timeout)
    except RuntimeError as e:
        print(f"  {solver} failed: {str(e)[-400:]}", flush=True)
        return {"solver": solver, "output": str(out), "depth_factor": depth, "failed": str(e)[-2000:],
                "wall_per_simulated_second": float("inf"), "s_per_step": float("inf")}
    s = res["summary"]
    step = s["phase_times"]["step"]
    counts = frame_counts(out)
    mem = res["peak_rss"] - res["baseline_rss"]
    return {
        "solver": solver, "output": str(out), "depth_factor": depth,
        "steps": s["steps"], "simulated_s": s["simulated_time"], "mean_dt": s["mean_dt"],
        "step_time_s": step, "wall_s": s["wall_time"],
        "wall_per_simulated_second": step / s["simulated_time"],
        "whole_run_wall_per_simulated_second": s["wall_time"] / s["simulated_time"],
        "s_per_step": step / s["steps"],
        "phase_times": s["phase_times"], "step_means": s["step_means"],
        "peak_rss_bytes": res["peak_rss"], "run_rss_bytes": mem,
        "bytes_per_liquid_particle": mem / max(counts["liquid_particles_peak"], 1),
        **counts,
    }


def surface_difference(hybrid: Path, full: Path, radius: float) -> dict[str, Any]:
    from embrun.io.sequence import read_sequence
    from embrun.surface_measures import Columns, surface_rms

    a, b = read_sequence(hybrid), read_sequence(full)
    lo, hi = a.bounds
    diff = surface_rms(a, b, Columns.over(lo, hi, 4 * radius))
    return {"rms_diameters": diff.rms, "per_frame_max_diameters": float(diff.per_frame.max()),
            "frames": len(diff.times), "columns_diameters": 2.0,
            "per_frame_diameters": [round(float(v), 3) for v in diff.per_frame]}


def depth_scaling(radius: float, end_time: float, threads: int, device: str,
                  timeout: float | None) -> dict[str, Any]:
    rows: dict[str, Any] = {}
    keys = ("steps", "s_per_step", "wall_per_simulated_second", "liquid_particles_mean", "fictitious_mean",
            "grid_cells", "phase_times", "failed")
    for solver in ("hybrid", "dfsph"):
        for depth in (1.0, 2.0):
            print(f"depth scaling: {solver} at depth x{depth:g}, {end_time} s ...", flush=True)
            r = side(solver, radius, end_time, threads, device, depth, timeout)
            rows[f"{solver}_depth{depth:g}"] = {k: r[k] for k in keys if k in r}
        deep, normal = rows[f"{solver}_depth2"], rows[f"{solver}_depth1"]
        rows[f"{solver}_per_step_ratio"] = deep["s_per_step"] / normal["s_per_step"]
    rows["goal_hybrid_per_step_ratio_max"] = 1.15
    return rows


def _commit() -> str:
    """The checkout's commit (what solver code ran), or '' outside a git checkout."""
    proc = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False,
                          cwd=Path(__file__).resolve().parent)
    return proc.stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--radius", type=float, default=0.005)
    ap.add_argument("--end-time", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=2, help="runs of each side in turn; the fastest is kept")
    ap.add_argument("--depth-scaling", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--scaling-end", type=float, default=None,
                    help="simulated seconds of the depth-scaling runs (default: --end-time)")
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--timeout", type=float, default=None,
                    help="stop a run after this many wall seconds (it is then reported as failed)")
    ap.add_argument("--result", default="hybrid", help="name of the result file in benchmarks/results")
    ap.add_argument("--dfsph-output", type=Path, default=None,
                    help="a finished full-DFSPH run of the same scene and radius (benchmarks.hybrid.scene): "
                         "the hybrid's surface is measured against it and DFSPH is not run again (no speed-up "
                         "is reported: a ratio needs both sides in one run)")
    ap.add_argument("--note", default="", help="a line kept in the result (why this size, what was stopped)")
    ap.add_argument("--maintenance-travel", type=float, default=None,
                    help="the hybrid's solver.maintenance_travel (diameters; default: the solver's)")
    ap.add_argument("--band-to-grid", choices=["velocity", "floor_reaction"], default=None,
                    help="the hybrid's solver.band_to_grid (default: the solver's)")
    ap.add_argument("--coarse-factor", type=float, default=5.0,
                    help="the hybrid's solver.coarse_factor (5: cells that fill the 1 m pool at r = 0.01 and 0.005)")
    args = ap.parse_args()
    if args.maintenance_travel is not None:
        HYBRID_SETTINGS["maintenance_travel"] = args.maintenance_travel
    if args.coarse_factor is not None:
        HYBRID_SETTINGS["coarse_factor"] = args.coarse_factor
    if args.band_to_grid is not None:
        HYBRID_SETTINGS["band_to_grid"] = args.band_to_grid
    if args.dfsph_output is not None and not (args.dfsph_output / "sequence.json").is_file():
        ap.error(f"--dfsph-output {args.dfsph_output}: not a finished run (no sequence.json)")
    if args.radius <= 0 or args.end_time <= 0 or args.repeats < 1:
        ap.error("--radius and --end-time must be > 0, --repeats >= 1")

    solvers = ("hybrid",) if args.dfsph_output else ("hybrid", "dfsph")
    sides = {s: (lambda s=s: side(s, args.radius, args.end_time, args.threads, args.device, timeout=args.timeout))
             for s in solvers}
    labels = {s: f"{s}, r = {args.radius}, {args.end_time} s, {args.threads} threads on {args.device}" for s in sides}
    best = alternate(args.repeats, sides, labels, "wall_per_simulated_second")
    hyb = best["hybrid"]
    full = best.get("dfsph") or {"solver": "dfsph", "output": str(args.dfsph_output), "reused": True,
                                 **frame_counts(args.dfsph_output)}
    result: dict[str, Any] = {
        "setup": {"scene": "drop_in_pool", "particle_radius": args.radius, "end_time": args.end_time,
                  "repeats": args.repeats, "threads": args.threads, "device": args.device,
                  "commit": _commit(), "note": args.note, "hybrid_settings": dict(HYBRID_SETTINGS),
                  "dfsph_particles": full["liquid_particles_mean"],
                  "memory": "child peak ru_maxrss minus its ru_maxrss after imports, over the peak liquid "
                            "(band) particles of the frames"},
        "hybrid": hyb, "dfsph": full, "speedup_goal_min": 6.0, "surface_rms_goal_max_diameters": 1.0,
    }
    both = "failed" not in hyb and "failed" not in full
    if both and not full.get("reused"):
        result["speedup_wall_per_simulated_second"] = (full["wall_per_simulated_second"]
                                                       / hyb["wall_per_simulated_second"])
    if both:
        result["surface_rms"] = surface_difference(Path(hyb["output"]), Path(full["output"]), args.radius)
    if args.depth_scaling:
        result["depth_scaling"] = depth_scaling(args.radius, args.scaling_end or args.end_time, args.threads,
                                                args.device, args.timeout)
    print_table({"hybrid": hyb, "dfsph": full}, [
        ("wall s per simulated s (fastest)", "wall_per_simulated_second", "{:.2f}"),
        ("s per step", "s_per_step", "{:.4f}"),
        ("steps", "steps", "{:d}"),
        ("liquid particles (mean)", "liquid_particles_mean", "{:.0f}"),
        ("fictitious particles (mean)", "fictitious_mean", "{:.0f}"),
        ("grid cells", "grid_cells", "{:d}"),
        ("bytes per liquid particle", "bytes_per_liquid_particle", "{:.0f}"),
    ])
    if "speedup_wall_per_simulated_second" in result:
        print(f"  speed-up: {result['speedup_wall_per_simulated_second']:.2f}x (goal >= 6x)")
    if both:
        print(f"  surface RMS {result['surface_rms']['rms_diameters']:.3f} diameters (goal < 1)")
    if args.depth_scaling:
        ds = result["depth_scaling"]
        print(f"  per-step cost at double depth: hybrid {ds['hybrid_per_step_ratio']:.2f}x (goal <= 1.15), "
              f"dfsph {ds['dfsph_per_step_ratio']:.2f}x")
    print(f"wrote {write_result(args.result, result)}")


if __name__ == "__main__":
    main()
