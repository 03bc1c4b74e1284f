"""DFSPH: embrun against SPlisHSPlasH on SPlisHSPlasH's own dam break, side by side.

The scene is SPlisHSPlasH's DamBreakModel.json (a 1 m^3 block in a 4 x 3 x 1.5 m box)
at particle radius 0.0125 (59,319 fluid particles), 1 s simulated, DFSPH with the same
tolerances (density error 0.05 %, divergence 0.1 %), CFL (lambda 0.4, max dt 5 ms),
kernel support (4 r) and viscosity (standard Laplacian term, nu = 0.01). Both use all
cores: SPlisHSPlasH's OpenMP threads = embrun's CPU split = the machine's cores.

Reports wall time per simulated second (time in simulation steps), their ratio,
steps, mean pressure iterations, density error, particle-steps per second, the surge
front of both against Martin & Moyce, a scaling run (three particle counts 10x
apart) and peak memory per particle. Writes benchmarks/results/dfsph_vs_splishsplash.json.

    uv sync --extra peers
    uv run python -m benchmarks.dfsph_vs_splishsplash            # the full comparison
    uv run python -m benchmarks.dfsph_vs_splishsplash --quick    # a small smoke run
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np

from benchmarks.common import (
    alternate,
    density_error,
    print_table,
    run_embrun,
    scratch,
    surge_front,
    write_result,
)
from benchmarks.peers import PeerMissing

# SPlisHSPlasH's DamBreakModel: box x in [-2, 2], y in [0, 3], z in [-0.75, 0.75];
# fluid block [-1.95, -0.95] x [0.05, 1.05] x [-0.5, 0.5].
BOX_MIN, BOX_MAX = (-2.0, 0.0, -0.75), (2.0, 3.0, 0.75)
BLOCK_MIN, BLOCK_MAX = np.array([-1.95, 0.05, -0.5]), np.array([-0.95, 1.05, 0.5])
REST_DENSITY = 1000.0


def embrun_scene(radius: float, duration: float, fps: float = 30.0) -> dict:
    """DamBreakModel in embrun terms. SPlisHSPlasH fills a block of width w with
    round(w / 2r) - 1 particles per axis; the embrun block is sized to hold as many."""
    d = 2 * radius
    counts = np.rint((BLOCK_MAX - BLOCK_MIN) / d) - 1
    centre = 0.5 * (BLOCK_MIN + BLOCK_MAX)
    lo, hi = centre - 0.5 * counts * d, centre + 0.5 * counts * d
    return {
        "name": "splishsplash_dam_break",
        "domain": {"min": list(BOX_MIN), "max": list(BOX_MAX), "walls": True},
        "fluids": [{"shape": "box", "min": lo.tolist(), "max": hi.tolist()}],
        "material": {"rest_density": REST_DENSITY, "viscosity": 0.01},
        "solver": {"type": "dfsph", "particle_radius": radius, "kernel": "cubic", "support_factor": 4.0,
                   "cfl": 0.4, "max_dt": 0.005, "max_density_error": 0.0005,
                   "max_divergence_error": 0.001, "min_iterations": 2, "max_iterations": 100},
        "output": {"fps": fps, "end_time": duration, "attributes": ["position", "velocity", "density"],
                   "checkpoint_every": 0},
    }


def front_curve(times: list[float], positions: list[np.ndarray], radius: float) -> dict:
    a = float(BLOCK_MAX[0] - BLOCK_MIN[0])
    fronts = np.array([surge_front(p, BLOCK_MIN[0], BOX_MIN[1], band=4 * radius) for p in positions])
    return {"time": list(times), "front_over_a": (fronts / a).tolist()}


def front_difference(emb: dict, peer: dict) -> dict:
    """Relative difference of embrun's surge front from SPlisHSPlasH's on their common frames.
    (This block is a square column, n^2 = 1, so Martin & Moyce's n^2 = 2 data do not apply;
    the Martin & Moyce validation is the dam_break scene in the tests.)"""
    t = np.asarray(peer["time"])
    z_peer = np.asarray(peer["front_over_a"])
    z_emb = np.interp(t, np.asarray(emb["time"]), np.asarray(emb["front_over_a"]))
    moving = z_peer > 1.05  # once the front has left the block's face
    rel = np.abs(z_emb[moving] - z_peer[moving]) / z_peer[moving]
    return {"max_relative_difference": float(rel.max()) if rel.size else float("nan"),
            "mean_relative_difference": float(rel.mean()) if rel.size else float("nan"),
            "frames_compared": int(rel.size)}


def embrun_side(radius: float, duration: float, threads: int, device: str) -> dict:
    from embrun.io.sequence import read_sequence

    out = scratch("embrun")
    res = run_embrun(embrun_scene(radius, duration), out, threads, device)
    s = res["summary"]
    seq = read_sequence(out)
    frames = [seq[i] for i in range(len(seq))]
    step_time = s["phase_times"]["step"]
    n = res["fluid_particles"]
    return {
        "particles": n,
        "steps": s["steps"],
        "mean_dt": s["mean_dt"],
        "step_time_s": step_time,
        "wall_per_simulated_second": step_time / s["simulated_time"],
        "particle_steps_per_second": n * s["steps"] / step_time,
        "mean_pressure_iterations": s["step_means"].get("pressure_iterations"),
        "mean_divergence_iterations": s["step_means"].get("divergence_iterations"),
        "solver_density_error": s["step_means"].get("density_error"),
        "frame_density_error": float(np.mean([density_error(f.density, REST_DENSITY) for f in frames[1:]])),
        "phase_times": s["phase_times"],
        "peak_rss_bytes": res["peak_rss"],
        "surge_front": front_curve([f.time for f in frames], [f.position for f in frames], radius),
    }


def peer_side(radius: float, duration: float, threads: int) -> dict:
    from benchmarks.peers import splishsplash as peer

    work = scratch("splishsplash")
    res = peer.run_dam_break(radius, duration, work, threads)
    tm = res["timing"]
    files = [Path(p) for p in res["frame_files"]]
    frames = [peer.read_legacy_vtk_points(p) for p in files]
    n = len(frames[0]["position"])
    steps = round(tm["Total number: Time step size"] / tm["Average number: Time step size"])
    step_time = tm["Time sum: SimStep"] / 1000.0
    times = [i / 30.0 for i in range(len(frames))]
    return {
        "particles": n,
        "steps": steps,
        "mean_dt": tm["Average number: Time step size"],
        "step_time_s": step_time,
        "wall_per_simulated_second": step_time / duration,
        "particle_steps_per_second": n * steps / step_time,
        "mean_pressure_iterations": tm["Average number: DFSPH - iterations"],
        "mean_divergence_iterations": tm["Average number: DFSPH - iterationsV"],
        "frame_density_error": float(np.mean([density_error(f["density"], REST_DENSITY) for f in frames[1:]])),
        "phase_times_ms": {k.split(": ", 1)[1]: v for k, v in tm.items() if k.startswith("Time sum")},
        "surge_front": front_curve(times, [f["position"] for f in frames], radius),
    }


def scaling(radii: list[float], duration: float, threads: int, device: str) -> dict:
    rows = []
    for r in radii:
        res = run_embrun(embrun_scene(r, duration, fps=1.0 / duration), scratch("scale"), threads, device)
        s = res["summary"]
        rows.append({"radius": r, "particles": res["fluid_particles"], "steps": s["steps"],
                     "time_per_step_s": s["phase_times"]["step"] / s["steps"],
                     "mean_pressure_iterations": s["step_means"].get("pressure_iterations"),
                     "peak_rss_bytes": res["peak_rss"]})
    n = np.log([r["particles"] for r in rows])
    t = np.log([r["time_per_step_s"] / max(r["mean_pressure_iterations"] or 1, 1) for r in rows])
    tt = np.log([r["time_per_step_s"] for r in rows])
    counts = np.array([r["particles"] for r in rows], dtype=np.float64)
    peaks = np.array([r["peak_rss_bytes"] for r in rows], dtype=np.float64)
    return {"runs": rows,
            "exponent_time_per_step": float(np.polyfit(n, tt, 1)[0]),
            "exponent_time_per_iteration": float(np.polyfit(n, t, 1)[0]),
            # peak RSS growth per added fluid particle (boundary included), between the two
            # largest runs: what a particle costs, without the fixed Python/Warp runtime
            "bytes_per_particle": float((peaks[-1] - peaks[-2]) / (counts[-1] - counts[-2]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--radius", type=float, default=0.0125)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--scaling-radii", type=float, nargs="*", default=[0.027, 0.0125, 0.0058])
    ap.add_argument("--scaling-duration", type=float, default=0.05)
    ap.add_argument("--skip-peer", action="store_true")
    ap.add_argument("--repeats", type=int, default=2,
                    help="alternate the two sides this many times and keep each side's fastest run "
                         "(these machines are noisy: single runs varied by 15 %%)")
    ap.add_argument("--quick", action="store_true", help="radius 0.025, 0.2 s, small scaling run")
    args = ap.parse_args()
    if args.quick:
        args.radius, args.duration = 0.025, 0.2
        args.scaling_radii, args.scaling_duration = [0.05, 0.025], 0.02

    result: dict = {"setup": {"radius": args.radius, "duration": args.duration, "threads": args.threads,
                              "device": args.device}}
    sides = {"embrun": lambda: embrun_side(args.radius, args.duration, args.threads, args.device)}
    labels = {"embrun": f"embrun DFSPH, r = {args.radius}, {args.duration} s, {args.threads} threads on {args.device}"}
    if not args.skip_peer:
        from benchmarks.peers import splishsplash

        try:
            splishsplash.require()
        except PeerMissing as e:
            print(f"DFSPH benchmark: {e}", file=sys.stderr)
            raise SystemExit(2) from None
        sides["splishsplash"] = lambda: peer_side(args.radius, args.duration, args.threads)
        labels["splishsplash"] = (f"SPlisHSPlasH DFSPH, r = {args.radius}, {args.duration} s, "
                                  f"{args.threads} OpenMP threads")
    result.update(alternate(max(1, args.repeats), sides, labels, "wall_per_simulated_second"))
    emb = result["embrun"]
    if not args.skip_peer:
        peer = result["splishsplash"]
        result["speedup_wall_per_simulated_second"] = (
            peer["wall_per_simulated_second"] / emb["wall_per_simulated_second"])
        result["speedup_particle_steps_per_second"] = (
            emb["particle_steps_per_second"] / peer["particle_steps_per_second"])
        result["surge_front_difference"] = front_difference(emb["surge_front"], peer["surge_front"])
    if args.scaling_radii:
        print(f"scaling: radii {args.scaling_radii} ...")
        result["scaling"] = scaling(args.scaling_radii, args.scaling_duration, args.threads, args.device)
    path = write_result("dfsph_vs_splishsplash", result)

    print_table({title: result[side] for side, title in (("embrun", "embrun"), ("splishsplash", "SPlisHSPlasH"))
                 if side in result},
                [("particles", "particles", "{:,}"), ("steps", "steps", "{}"),
                 ("wall s per simulated s", "wall_per_simulated_second", "{:.3f}"),
                 ("particle-steps per s", "particle_steps_per_second", "{:,.0f}"),
                 ("mean pressure iterations", "mean_pressure_iterations", "{:.2f}"),
                 ("density error (frames)", "frame_density_error", "{:.5f}")])
    if "surge_front_difference" in result:
        e = result["surge_front_difference"]
        print(f"  surge front, embrun vs SPlisHSPlasH: max {100 * e['max_relative_difference']:.1f} %, "
              f"mean {100 * e['mean_relative_difference']:.1f} % over {e['frames_compared']} frames")
    if "speedup_wall_per_simulated_second" in result:
        print(f"  speed-up (SPlisHSPlasH time / embrun time): {result['speedup_wall_per_simulated_second']:.2f}x "
              f"(fastest of {args.repeats} alternating runs each; all runs: embrun "
              f"{', '.join(f'{v:.1f}' for v in emb['all_runs_wall_per_simulated_second'])} s, SPlisHSPlasH "
              f"{', '.join(f'{v:.1f}' for v in peer['all_runs_wall_per_simulated_second'])} s)")
    if "scaling" in result:
        sc = result["scaling"]
        for r in sc["runs"]:
            print(f"  scaling: {r['particles']:>9,} particles  {1e3 * r['time_per_step_s']:8.1f} ms/step  "
                  f"peak RSS {r['peak_rss_bytes'] / 2**20:6.0f} MiB")
        print(f"  time per step ~ N^{sc['exponent_time_per_step']:.2f} (per iteration ~ "
              f"N^{sc['exponent_time_per_iteration']:.2f})")
        bpp = sc["bytes_per_particle"]
        print(f"  memory: {bpp:.0f} bytes of peak RSS per added fluid particle"
              f"{'  (within 1 KiB)' if bpp <= 1024 else '  (OVER 1 KiB)'}; peak RSS of the comparison run "
              f"{emb['peak_rss_bytes'] / 2**20:.0f} MiB")
    print(f"wrote {path}")
    if math.isnan(emb["wall_per_simulated_second"]):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
