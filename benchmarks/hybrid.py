"""The hybrid narrow-band solver against full DFSPH on drop_in_pool, side by side; writes
benchmarks/results/hybrid.json (not a test).

Both run the drop_in_pool geometry (benchmarks/hybrid_scenes/drop_in_pool_hybrid.json) at the
same particle radius, tolerances and cores, one after the other in this process. Reported:
wall time per simulated second and the ratio, particles (band, fictitious; full DFSPH's),
grid cells, time per phase, the free-surface height RMS difference (per column of one
particle diameter, the highest particle, at every frame time), the highest surface point
after the impact (the crown) of each, the hybrid's peak memory per band particle (peak RSS
of the process after the hybrid run / band particles: an upper bound) and, with
--depth-scaling, the hybrid's time per step at the pool's depth and at double depth.

    uv run python -m benchmarks.hybrid --radius 0.02 --end 0.5           # small
    uv run python -m benchmarks.hybrid --radius 0.005 --end 1.0 --depth-scaling   # the issue's size
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from benchmarks.common import peak_rss_bytes, write_result
from embrun.scene import scene_from_dict
from embrun.solver import PhaseTimer, make_solver

SCENE = Path(__file__).resolve().parent / "hybrid_scenes" / "drop_in_pool_hybrid.json"
FPS = 30.0


def scene(solver: str, radius: float, depth: float = 0.5):
    data = json.loads(SCENE.read_text())
    data["solver"] = {"type": solver, "particle_radius": radius}
    top = data["domain"]["max"][1]
    data["domain"]["max"][1] = top + (depth - 0.5)
    data["fluids"][0]["max"][1] = depth
    data["fluids"][1]["center"][1] += depth - 0.5
    return scene_from_dict(data, check_geometry=False)


def heights(position: np.ndarray, cell: float) -> dict[tuple[int, int], float]:
    """The highest particle per (x, z) column of width ``cell``."""
    keys = np.floor(position[:, [0, 2]] / cell).astype(np.int64)
    order = np.lexsort((position[:, 1], keys[:, 1], keys[:, 0]))
    k, y = keys[order], position[order, 1]
    last = np.r_[np.any(k[1:] != k[:-1], axis=1), True]
    return {(int(a), int(b)): float(h) for (a, b), h in zip(k[last], y[last], strict=True)}


def run(solver: str, radius: float, end: float, depth: float = 0.5) -> dict:
    timer = PhaseTimer("cpu")
    s = make_solver(scene(solver, radius, depth), "cpu", timer)
    surfaces, steps, t0 = [], 0, time.perf_counter()
    next_frame = 0.0
    counts = []
    while s.time < end - 1e-9:
        s.step(min(s.max_stable_dt(), end - s.time))
        steps += 1
        if s.time >= next_frame - 1e-9:
            surfaces.append(heights(s.state()["position"], 2.0 * radius))
            counts.append((s.num_particles(), int(s.step_stats.get("fictitious_particles", 0))))
            next_frame += 1.0 / FPS
    wall = time.perf_counter() - t0
    out = {"solver": solver, "radius": radius, "depth": depth, "end_time": end, "wall_s": wall,
           "wall_per_simulated_s": wall / end, "steps": steps, "time_per_step_s": wall / steps,
           "phases_s": dict(timer.totals), "particles_end": s.num_particles(), "_surfaces": surfaces}
    if solver == "hybrid":
        out["band_particles_mean"] = float(np.mean([c[0] for c in counts]))
        out["fictitious_particles_mean"] = float(np.mean([c[1] for c in counts]))
        out["grid_cells"] = s.grid.num_cells
        out["volume_error_end"] = s.liquid_volume() / s.target_volume - 1.0
        out["peak_rss_per_band_particle_bytes"] = peak_rss_bytes() / max(1, s.num_particles())
    return out


def surface_rms(a: list[dict], b: list[dict]) -> float:
    diffs = []
    for ha, hb in zip(a, b, strict=False):
        common = ha.keys() & hb.keys()
        diffs.extend(ha[k] - hb[k] for k in common)
    return float(np.sqrt(np.mean(np.square(diffs)))) if diffs else float("nan")


def crown(surfaces: list[dict], end: float) -> float:
    """The highest surface point after the drop meets the pool (t > 0.25 s)."""
    late = [max(h.values()) for i, h in enumerate(surfaces) if i / FPS > 0.25 and h]
    return float(max(late)) if late else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=0.005)
    ap.add_argument("--end", type=float, default=1.0)
    ap.add_argument("--depth-scaling", action="store_true")
    args = ap.parse_args(argv)
    hybrid = run("hybrid", args.radius, args.end)
    full = run("dfsph", args.radius, args.end)
    result = {
        "radius": args.radius, "end_time": args.end,
        "speedup": full["wall_per_simulated_s"] / hybrid["wall_per_simulated_s"],
        "surface_rms_m": surface_rms(hybrid["_surfaces"], full["_surfaces"]),
        "particle_diameter_m": 2.0 * args.radius,
        "crown_height_m": {"hybrid": crown(hybrid["_surfaces"], args.end), "dfsph": crown(full["_surfaces"], args.end)},
    }
    if args.depth_scaling:
        deep = run("hybrid", args.radius, args.end, depth=1.0)
        result["depth_scaling"] = {"time_per_step_depth_0.5": hybrid["time_per_step_s"],
                                   "time_per_step_depth_1.0": deep["time_per_step_s"],
                                   "ratio": deep["time_per_step_s"] / hybrid["time_per_step_s"]}
    for side in (hybrid, full):
        side.pop("_surfaces")
    result["hybrid"], result["dfsph"] = hybrid, full
    path = write_result("hybrid", result)
    print(json.dumps({k: v for k, v in result.items() if k not in ("hybrid", "dfsph")}, indent=2, default=float))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
