"""Benchmark: the correspondence between a paired LR/HR dam break (embrun.upres).

Runs the shipped dam break for ``--end-time`` seconds at particle radius 2r (LR) and r (HR),
then ``embrun.upres.correspond`` on them, and reports per frame, before and after the LR
particles are moved by their target displacement:

- the symmetric Chamfer distance between the LR particles and the HR ones, and the mean
  distance from each LR particle to the nearest HR one (both bounded below by the sampling:
  HR particles lie between the sparse LR ones even where the two liquids agree);
- the mean distance of the LR particles outside the HR liquid (its SDF on a grid of
  ``--measure-cells``; 0 inside: no sampling floor), and the fraction of them outside it;
- the level mismatch |phi_HR(x + d) - phi_LR(x)| (what the flow matches: a particle at a
  depth under the LR surface should land at that depth under the HR one);
- the Chamfer distance between the two liquids' surfaces (the displaced LR liquid rebuilt
  from its particles at the LR radius): the issue's "Chamfer at least 40 % lower", without
  the particles' sampling floor (benchmarks/correspondence_floor.py measures that floor);

the forward-backward consistency, and the time the correspondence takes per frame against
the time of simulating one HR frame; and the same measures and time of the flow's
displacement alone (``flow_alone``: the projection onto the levels off) on the same runs.
Results: benchmarks/results/correspondence[_TAG].json.

    uv run python benchmarks/correspondence.py [--radius 0.01] [--end-time 1.0] [--cells 64] [--tag long]
        [--project-steps 0]   # the flow's displacement alone (no projection onto the levels)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

from benchmarks.common import scratch, write_result  # noqa: E402
from embrun.io.sequence import read_sequence  # noqa: E402
from embrun.scene import load_scene  # noqa: E402
from embrun.simulation import simulate  # noqa: E402
from embrun.upres import correspond  # noqa: E402
from embrun.upres.correspondence import PairParams  # noqa: E402
from embrun.upres.grid import common_grid  # noqa: E402
from embrun.upres.level_projection import ProjectionParams  # noqa: E402
from embrun.upres.measures import MEASURES, mean_measures, pair_measures  # noqa: E402


def run(radius: float, end_time: float, out: Path) -> tuple[Path, float]:
    scene = load_scene(ROOT / "scenes" / "dam_break.json",
                       overrides=[f"solver.particle_radius={radius}", f"output.end_time={end_time}"])
    simulate(scene, out, progress=False)
    summary = json.loads((out / "summary.json").read_text())
    return out, float(summary["wall_time"]) / max(1, int(summary["frames_written"]))


def measured(lr, hr, out_path: Path, params: PairParams, measure_cells: int):
    """The correspondence of lr towards hr, its time per LR frame and the measures per frame."""
    t = time.perf_counter()
    out = correspond(lr, hr, out_path, params)
    per_frame = (time.perf_counter() - t) / len(lr)
    pairs = out.derived_from["params"]["paired_frames"]
    grid = common_grid(lr, hr, measure_cells)
    rows = []
    for i in range(len(out)):
        f = out[i]
        rows.append({"frame": i, "hr_frame": pairs[i],
                     **pair_measures(lr, hr, grid, f.position, f["target_displacement"], hr[pairs[i]].position),
                     "consistency_mean": float(np.mean(f["target_consistency"]))})
    return out, per_frame, rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--radius", type=float, default=0.01, help="HR particle radius (LR: twice it)")
    ap.add_argument("--end-time", type=float, default=1.0)
    ap.add_argument("--cells", type=int, default=64)
    ap.add_argument("--measure-cells", type=int, default=128, help="cells of the SDF grid of the measures")
    ap.add_argument("--no-align", action="store_true", help="pair frame i with frame i")
    ap.add_argument("--project-steps", type=int, default=ProjectionParams.steps,
                    help="Newton steps of the projection onto the levels (0: none)")
    ap.add_argument("--tag", default="", help="results/correspondence_TAG.json")
    ap.add_argument("--lr", type=Path, help="an LR run to use instead of simulating one")
    ap.add_argument("--hr", type=Path, help="an HR run to use instead of simulating one")
    args = ap.parse_args()
    tmp = scratch("correspondence" + (f"_{args.tag}" if args.tag else ""))
    if args.lr is None or args.hr is None:
        lr_path, _ = run(2 * args.radius, args.end_time, tmp / "lr")
        hr_path, hr_frame_s = run(args.radius, args.end_time, tmp / "hr")
    else:
        lr_path, hr_path = args.lr, args.hr
        summary = json.loads((hr_path / "summary.json").read_text())
        hr_frame_s = float(summary["wall_time"]) / max(1, int(summary["frames_written"]))
    lr, hr = read_sequence(lr_path), read_sequence(hr_path)
    params = PairParams(cells=args.cells, align=not args.no_align, project=ProjectionParams(steps=args.project_steps))
    out, per_frame, rows = measured(lr, hr, tmp / "corr", params, args.measure_cells)
    # the flow's displacement alone on the same runs, at the same load: what the projection adds
    flow_params = replace(params, project=ProjectionParams(steps=0))
    _, flow_per_frame, flow_rows = measured(lr, hr, tmp / "flow", flow_params, args.measure_cells)
    result = {"lr_particles": len(lr[0]), "hr_particles": len(hr[0]), "end_time": args.end_time,
              "cells": args.cells, "measure_cells": args.measure_cells, "align": not args.no_align,
              "params": asdict(params), "lr_run": str(lr_path), "hr_run": str(hr_path)}
    whole, late = mean_measures(rows), mean_measures(rows[len(rows) // 2:])
    lines = []

    def pct(x):
        return "-" if x is None else f"{100 * x:.0f} %"

    for m in MEASURES:
        result[m] = {**whole[m], "second_half": late[m]}
        unit = "" if m == "outside_fraction" else " m"
        lines.append(f"{m}: {whole[m]['before']:.4f} -> {whole[m]['after']:.4f}{unit} ({pct(whole[m]['reduction'])} "
                     f"lower; second half of the run {pct(late[m]['reduction'])})")
    # the first frame holds the same box of liquid at both resolutions: its Chamfer is the
    # sampling floor there (only roughly elsewhere: it changes with the liquid's shape)
    result["chamfer_frame0"] = rows[0]["chamfer_before"]
    flow_whole = mean_measures(flow_rows)
    result["flow_alone"] = {"s_per_frame": flow_per_frame, **{m: flow_whole[m] for m in MEASURES},
                            "frames": flow_rows}
    lines.append(f"the flow alone: surface_chamfer {pct(flow_whole['surface_chamfer']['reduction'])} lower, "
                 f"chamfer {pct(flow_whole['chamfer']['reduction'])}, {flow_per_frame:.2f} s/frame")
    result.update({"correspondence_s_per_frame": per_frame, "hr_simulation_s_per_frame": hr_frame_s,
                   "ratio_to_hr_frame": per_frame / hr_frame_s if hr_frame_s else None, "frames": rows})
    path = write_result("correspondence" + (f"_{args.tag}" if args.tag else ""), result)
    print("\n".join(lines))
    print(f"correspondence {per_frame:.2f} s/frame, HR simulation {hr_frame_s:.2f} s/frame; {path}")


if __name__ == "__main__":
    main()
