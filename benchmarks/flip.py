"""FLIP: embrun against mantaflow on mantaflow's dam break, side by side; writes
benchmarks/results/flip.json (not a test).

Setup (mantaflow's flip example): unit-cube domain, liquid block x in [0, 0.25],
y in [0, 0.5], full depth, in mantaflow's res^3 grid with its one-cell solid walls (see
scene()), 8 particles per cell, CFL 1.5 cells per step, FLIP ratio
0.97, pressure tolerance 1e-3, 30 fps, 2 s, at 64^3 and 128^3. mantaflow runs in the
benchmark, in turn with embrun (embrun, mantaflow, embrun, mantaflow, ... for --repeat), on
as many OpenMP threads as embrun uses cores, so that both meet the machine in the same
state: every run's wall time is kept, the fastest of each side compared. Reports per
resolution both solvers' wall time per simulated second, time per step, steps per frame and
pressure iterations per step (embrun's multigrid-preconditioned CG, mantaflow's MIC(0)-CG)
and their ratios; embrun's time per phase, memory per cell and CG iterations with the Jacobi
preconditioner; and the same dam break in embrun's DFSPH at matching detail (particle radius
= cell size / 2) with the ratio of the two embrun solvers' wall times per simulated second.

mantaflow comes from a peer folder outside the repository (see benchmarks/peers/mantaflow.py):
shared/peers/mantaflow beside the checkout, $EMBRUN_MANTAFLOW or --mantaflow; without it the
benchmark says so and exits with code 2 (--skip-peer times embrun alone).

    uv run python -m benchmarks.flip --quick          # 32^3, 0.2 s, both solvers
    uv run python -m benchmarks.flip --res 64 --end 0.5
    uv run python -m benchmarks.flip --res 64 128 --ends 2 2 --dfsph-ends 2 0.1 --repeat 3 2   # the committed run
"""

from __future__ import annotations

import argparse
import sys
import time

from benchmarks.common import alternate, print_table, write_result
from benchmarks.peers import PeerMissing
from benchmarks.peers import mantaflow as peer
from embrun import backend, launch
from embrun.grid.flip import estimate_bytes
from embrun.memory import device_bytes
from embrun.scene import scene_from_dict
from embrun.simulation import frame_dt_split, time_after
from embrun.solver import make_solver

FPS = 30.0


def scene(res: int, preconditioner: str = "multigrid", solver: str = "flip"):
    """The dam break in mantaflow's res^3 grid; solver "dfsph": the same liquid at matching
    detail, particle radius = cell size / 2 (its default tolerances, CFL, kernel and max dt).

    mantaflow's flip examples wall the grid in with solid cells one cell thick
    (``flags.initDomain(boundaryWidth=1)``) and sample the block gs * (0, 0, 0) to
    gs * (0.25, 0.5, 1) into its fluid cells only. So its res^3 grid simulates the
    (res - 2)^3 cells inside the walls, and the block is (res/4 - 1) x (res/2 - 1) x
    (res - 2) cells: at 64^3 15 x 31 x 62 cells, 230,640 particles (mantaflow: "230k"),
    at 128^3 1,968,624 (mantaflow: "2.0M"). embrun's domain walls are the faces of its
    grid, so the same space is a (res - 2)^3 grid of cell size 1 / res from 1 / res to
    1 - 1 / res."""
    wall = 1.0 / res
    if solver == "dfsph":
        cfg = {"type": "dfsph", "particle_radius": 0.5 / res}
    else:
        cfg = {"type": "flip", "resolution": res - 2, "transfer": "blend", "flip_ratio": 0.97,
               "particles_per_cell": 8, "cfl": 1.5, "pressure_tolerance": 1e-3,
               "preconditioner": preconditioner, "max_dt": 1.0 / FPS}
    return scene_from_dict({
        "domain": {"min": [wall] * 3, "max": [1.0 - wall] * 3},
        "fluids": [{"shape": "box", "min": [wall] * 3, "max": [0.25, 0.5, 1.0 - wall]}],
        "solver": cfg,
        "output": {"fps": FPS},
    }, check_geometry=False)


def timed_run(s, end: float) -> tuple[float, int, list[float], float]:
    """Step solver s to ``end`` with frame-aligned CFL steps as the driver takes them (its
    frame split, no sliver of a last step; output left out); returns simulated time,
    steps, pressure iterations per step, wall seconds."""
    s.step(1e-4)  # compile and warm up outside the timing
    s.timer.reset()
    t, steps, iters = 0.0, 0, []
    frame = 1.0 / FPS
    t0 = time.perf_counter()
    while t < end - 1e-9:
        next_frame = min((int(t / frame + 1e-9) + 1) * frame, end)
        dt = frame_dt_split(t, next_frame, s.max_stable_dt())
        s.step(dt)
        t = time_after(t, next_frame, dt)
        steps += 1
        iters.append(s.step_stats["pressure_iterations"])
    return t, steps, iters, time.perf_counter() - t0


def run_dfsph(res: int, end: float, device: str) -> dict:
    s = make_solver(scene(res, solver="dfsph"), device)
    t, steps, iters, wall = timed_run(s, end)
    return {"particle_radius": 0.5 / res, "particles": s.num_particles(), "simulated_s": t, "steps": steps,
            "s_per_step": wall / steps, "wall_per_sim_s": wall / t,
            "mean_pressure_iterations": sum(iters) / len(iters), "phase_s": dict(s.timer.totals)}


def run(res: int, end: float, preconditioner: str, device: str) -> dict:
    s = make_solver(scene(res, preconditioner), device)
    t, steps, iters, wall = timed_run(s, end)
    cells = s.grid.num_cells  # (res - 2)^3, inside mantaflow's walls
    return {
        "resolution": res, "preconditioner": preconditioner, "particles": s.num_particles(),
        "simulated_s": t, "steps": steps, "wall_s": wall, "s_per_step": wall / steps,
        "steps_per_frame": steps / (t * FPS), "wall_per_sim_s": wall / t,
        "cg_iterations_per_step": sum(iters) / len(iters),
        "phase_s": dict(s.timer.totals),
        # the Warp allocations the solver holds (particle slots included), and the estimate
        # the solver refuses too large grids by
        "bytes_per_cell": device_bytes(s) / cells,
        "bytes_per_cell_estimate": estimate_bytes(cells, s.particles.capacity, apic=s.cfg.transfer == "apic") / cells,
    }


def compare(res: int, end: float, dfsph_end: float, repeat: int, device: str, threads: int,
            manta: tuple | None) -> dict:
    """One resolution: embrun's multigrid FLIP and mantaflow in turn ``repeat`` times (the fastest
    of each compared), embrun's Jacobi-PCG and its DFSPH at matching detail once each."""
    sides = {"multigrid": lambda: run(res, end, "multigrid", device)}
    labels = {"multigrid": f"embrun FLIP {res}^3, {end} s on {device}"}
    if manta:
        sides["mantaflow"] = lambda: peer.run_dam_break(*manta, res, end, threads)
        labels["mantaflow"] = f"mantaflow FLIP {res}^3, {end} s, {threads} OpenMP threads"
    entry = alternate(repeat, sides, labels, "wall_per_sim_s")
    mg = entry["multigrid"]
    print(f"embrun FLIP {res}^3, Jacobi-PCG, {min(end, 0.2)} s ...", flush=True)
    entry["jacobi"] = run(res, min(end, 0.2), "jacobi", device)
    if dfsph_end > 0:
        print(f"embrun DFSPH at matching detail, {dfsph_end} s ...", flush=True)
        sph = entry["dfsph_matching_detail"] = run_dfsph(res, dfsph_end, device)
        # over different simulated spans (the start of a dam break is cheaper) when the ends differ
        entry["flip_over_dfsph_wall_per_sim_s"] = mg["wall_per_sim_s"] / sph["wall_per_sim_s"]
    if manta:
        ref = entry["mantaflow"]
        entry["ratio_vs_mantaflow"] = {  # embrun / mantaflow: below 1 is faster (or fewer)
            key: mg[key] / ref[key] for key in ("wall_per_sim_s", "s_per_step", "steps_per_frame",
                                                 "cg_iterations_per_step")}
        entry["speedup_vs_mantaflow"] = ref["wall_per_sim_s"] / mg["wall_per_sim_s"]
    return entry


def report(entry: dict) -> None:
    columns = {"embrun FLIP": entry["multigrid"]}
    if "mantaflow" in entry:
        columns["mantaflow"] = entry["mantaflow"]
    print(f"\n{entry['multigrid']['resolution']}^3:", end="")
    print_table(columns, [("wall s per simulated s (fastest)", "wall_per_sim_s", "{:.2f}"),
                          ("s per step", "s_per_step", "{:.4f}"),
                          ("steps per frame", "steps_per_frame", "{:.2f}"),
                          ("CG iterations per step", "cg_iterations_per_step", "{:.1f}")])
    for title, side in columns.items():
        print(f"  {title} runs (wall s per simulated s): "
              + ", ".join(f"{v:.2f}" for v in side["all_runs_wall_per_sim_s"]))
    if "speedup_vs_mantaflow" in entry:
        print(f"  speed-up (mantaflow time / embrun time): {entry['speedup_vs_mantaflow']:.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="32^3 for 0.2 s (both solvers, one run each)")
    ap.add_argument("--res", type=int, nargs="*", default=[64, 128])
    ap.add_argument("--end", type=float, default=2.0)
    ap.add_argument("--ends", type=float, nargs="*", default=None,
                    help="simulated seconds per resolution, one per --res (default: --end for all)")
    ap.add_argument("--dfsph-ends", type=float, nargs="*", default=None,
                    help="simulated seconds of the DFSPH run at matching detail, one per --res "
                         "(default: as FLIP up to 64^3, at most 0.1 s above; 0 skips it)")
    ap.add_argument("--repeat", type=int, nargs="*", default=None,
                    help="runs of each solver per resolution, one count per --res (default 1 each), embrun and "
                         "mantaflow in turn: the fastest of each is compared, every run's wall time is kept "
                         "(this machine's speed swings by 20-40 %% within a day, and more between days)")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--threads", type=int, default=None,
                    help="CPU threads of embrun and OpenMP threads of mantaflow (default: EMBRUN_THREADS or all cores)")
    ap.add_argument("--mantaflow", default=None, metavar="DIR",
                    help=f"mantaflow peer folder (default: ${peer.ENV}, else shared/peers/mantaflow beside the "
                         "checkout)")
    ap.add_argument("--skip-peer", action="store_true", help="time embrun alone")
    args = ap.parse_args()
    device = backend.resolve_device(args.device)
    resolutions, end = ([32], 0.2) if args.quick else (args.res, args.end)
    ends = [end] * len(resolutions) if args.quick or args.ends is None else args.ends
    if len(ends) != len(resolutions):
        ap.error(f"--ends: give one time per resolution ({len(resolutions)}), got {len(ends)}")
    dfsph_ends = args.dfsph_ends or [e if r <= 64 else min(e, 0.1) for r, e in zip(resolutions, ends, strict=True)]
    if len(dfsph_ends) != len(resolutions):
        ap.error(f"--dfsph-ends: give one time per resolution ({len(resolutions)}), got {len(dfsph_ends)}")
    repeats = args.repeat or [1] * len(resolutions)
    if len(repeats) != len(resolutions) or min(repeats) < 1:
        ap.error(f"--repeat: give one count of 1 or more per resolution ({len(resolutions)}), got {repeats}")
    if args.threads is not None:
        if args.threads < 1:
            ap.error(f"--threads: give 1 or more, got {args.threads}")
        launch.set_cpu_threads(args.threads)
    threads = launch.cpu_threads()
    manta = None
    if not args.skip_peer:
        try:
            folder = peer.peer_dir(args.mantaflow)
            manta = (peer.executable(folder), folder)
        except PeerMissing as e:
            print(f"flip benchmark: {e}", file=sys.stderr)
            raise SystemExit(2) from None
    results = []
    for res, end, dfsph_end, repeat in zip(resolutions, ends, dfsph_ends, repeats, strict=True):
        entry = compare(res, end, dfsph_end, repeat, device, threads, manta)
        results.append(entry)
        report(entry)
    path = write_result("flip", {"device": device, "threads": threads, "quick": args.quick,
                                 "peer": "mantaflow 0.13 (tum-pbs/mantaflow 1f380bb)" if manta else None,
                                 "results": results})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
