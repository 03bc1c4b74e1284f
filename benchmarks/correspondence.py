"""Benchmark: the correspondence between a paired LR/HR dam break (embrun.upres).

Runs the shipped dam break for ``--end-time`` seconds at particle radius 2r (LR) and r (HR),
then ``embrun.upres.correspond`` on them, and reports per frame the symmetric Chamfer distance
between the LR particles and the HR ones and the mean distance from each LR particle to the
nearest HR one, before and after the target displacement, the
forward-backward consistency, and the time the correspondence takes per frame against the
time of simulating one HR frame. Results: benchmarks/results/correspondence.json.

    uv run python benchmarks/correspondence.py [--radius 0.01] [--end-time 1.0] [--cells 64]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

from benchmarks.common import scratch, write_result  # noqa: E402
from embrun.io.sequence import read_sequence  # noqa: E402
from embrun.metrics import chamfer, nearest_distances  # noqa: E402
from embrun.scene import load_scene  # noqa: E402
from embrun.simulation import simulate  # noqa: E402
from embrun.upres import correspond  # noqa: E402
from embrun.upres.correspondence import PairParams  # noqa: E402


def run(radius: float, end_time: float, out: Path) -> tuple[Path, float]:
    scene = load_scene(ROOT / "scenes" / "dam_break.json",
                       overrides=[f"solver.particle_radius={radius}", f"output.end_time={end_time}"])
    simulate(scene, out, progress=False)
    summary = json.loads((out / "summary.json").read_text())
    return out, float(summary["wall_time"]) / max(1, int(summary["frames_written"]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--radius", type=float, default=0.01, help="HR particle radius (LR: twice it)")
    ap.add_argument("--end-time", type=float, default=1.0)
    ap.add_argument("--cells", type=int, default=64)
    ap.add_argument("--lr", type=Path, help="an LR run to use instead of simulating one")
    ap.add_argument("--hr", type=Path, help="an HR run to use instead of simulating one")
    args = ap.parse_args()
    tmp = scratch("correspondence")
    hr_frame_s = None
    if args.lr is None or args.hr is None:
        lr_path, _ = run(2 * args.radius, args.end_time, tmp / "lr")
        hr_path, hr_frame_s = run(args.radius, args.end_time, tmp / "hr")
    else:
        lr_path, hr_path = args.lr, args.hr
        summary = json.loads((hr_path / "summary.json").read_text())
        hr_frame_s = float(summary["wall_time"]) / max(1, int(summary["frames_written"]))
    lr, hr = read_sequence(lr_path), read_sequence(hr_path)
    t = time.perf_counter()
    out = correspond(lr, hr, tmp / "corr", PairParams(cells=args.cells))
    per_frame = (time.perf_counter() - t) / len(lr)
    pairs = out.derived_from["params"]["paired_frames"]
    rows = []
    for i in range(len(out)):
        f, h = out[i], hr[pairs[i]].position
        moved = f.position + f["target_displacement"]
        before, after = chamfer(f.position, h), chamfer(moved, h)
        rows.append({"frame": i, "hr_frame": pairs[i], "chamfer_before": before, "chamfer_after": after,
                     "to_hr_before": float(nearest_distances(f.position, h).mean()),
                     "to_hr_after": float(nearest_distances(moved, h).mean()),
                     "consistency_mean": float(np.mean(f["target_consistency"]))})
    before = float(np.mean([r["chamfer_before"] for r in rows]))
    after = float(np.mean([r["chamfer_after"] for r in rows]))
    to_before = float(np.mean([r["to_hr_before"] for r in rows]))
    to_after = float(np.mean([r["to_hr_after"] for r in rows]))
    result = {"lr_particles": len(lr[0]), "hr_particles": len(hr[0]), "cells": args.cells,
              "chamfer_before_mean": before, "chamfer_after_mean": after, "reduction": 1 - after / before,
              "to_hr_before_mean": to_before, "to_hr_after_mean": to_after, "to_hr_reduction": 1 - to_after / to_before,
              "correspondence_s_per_frame": per_frame, "hr_simulation_s_per_frame": hr_frame_s,
              "ratio_to_hr_frame": per_frame / hr_frame_s if hr_frame_s else None, "frames": rows}
    path = write_result("correspondence", result)
    print(f"Chamfer LR/HR {before:.4f} m, displaced {after:.4f} m ({100 * (1 - after / before):.0f} % lower); "
          f"LR to HR {to_before:.4f} m, displaced {to_after:.4f} m ({100 * (1 - to_after / to_before):.0f} % lower); "
          f"correspondence {per_frame:.2f} s/frame, HR simulation {hr_frame_s:.2f} s/frame; {path}")


if __name__ == "__main__":
    main()
