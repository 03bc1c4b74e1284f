"""The hybrid's liquid volume over 10 s of the wave tank (issue 16: within 1 % over 10 s);
writes benchmarks/results/hybrid_wave_volume.json (not a test: each run takes minutes).

The tank is the accuracy test's (tests/test_hybrid_accuracy.py): 24 x 8 particle diameters,
10 deep, r = 0.01, its surface stepping up by one diameter per quarter of its length, run by
the hybrid solver alone for ``--end-time`` seconds, once per coarse-grid pressure tolerance
(``--tolerances``, x 1e-4: the run is chaotic, so one run's worst frame is no figure by
itself). Per run: the liquid volume of every frame (band + grid,
embrun.hybrid.volume.frame_liquid_volume) against frame 0's, its worst frame and the values
at 2, 5 and 10 s; band particles absorbed and seeded in total, the band and fictitious counts
at the end, the fastest band particle over the frames, wall time.

    uv run python -m benchmarks.hybrid_wave_volume                       # 10 s, 5 tolerances
    uv run python -m benchmarks.hybrid_wave_volume --end-time 1 --tolerances 1   # a smoke run
"""

from __future__ import annotations

import argparse
import shutil
import time
from typing import Any

import numpy as np

from benchmarks.common import scratch, write_result

R = 0.01
TANK = (0.48, 0.40, 0.16)
DEPTH = 0.20
FPS = 20.0
GOAL = 0.01


def tank(end_time: float, grid_tolerance: float) -> dict[str, Any]:
    """The accuracy test's wave tank for the hybrid solver (fictitious particles written, so
    that the frames give their count)."""
    d, quarter = 2 * R, TANK[0] / 4
    fluids = [{"shape": "box", "min": [0, 0, 0], "max": [TANK[0], DEPTH, TANK[2]]}]
    fluids += [{"shape": "box", "min": [k * quarter, DEPTH, 0.0], "max": [(k + 1) * quarter, DEPTH + k * d, TANK[2]]}
               for k in (1, 2, 3)]
    return {"name": "wave_tank_volume", "domain": {"min": [0, 0, 0], "max": list(TANK)}, "fluids": fluids,
            "solver": {"type": "hybrid", "particle_radius": R, "grid_tolerance": grid_tolerance,
                       "write_fictitious": True},
            "output": {"fps": FPS, "end_time": end_time, "checkpoint_every": 0,
                       "attributes": ["position", "velocity", "kind"]}}


def run(end_time: float, grid_tolerance: float) -> dict[str, Any]:
    """One run of the tank and its volume figures."""
    from embrun.hybrid.volume import frame_liquid_volume
    from embrun.io.sequence import read_sequence
    from embrun.particles import ParticleKind
    from embrun.scene import scene_from_dict
    from embrun.simulation import Simulation

    out = scratch("hybrid-wave-volume")
    try:
        scene = scene_from_dict(tank(end_time, grid_tolerance), check_geometry=False)
        t0 = time.perf_counter()
        Simulation(scene, out, device="cpu", force=True).run(progress=False)
        wall = time.perf_counter() - t0
        seq = read_sequence(out)
        times, errors, absorbed, seeded, fastest = [], [], 0.0, 0.0, 0.0
        v0 = frame_liquid_volume(seq[0], scene)
        for frame in seq:
            times.append(float(frame.time))
            errors.append(frame_liquid_volume(frame, scene) / v0 - 1.0)
            steps = frame.steps or {}
            absorbed += float(np.sum(steps.get("absorbed", 0.0)))
            seeded += float(np.sum(steps.get("seeded", 0.0)))
            band = np.asarray(frame["kind"]) != int(ParticleKind.FICTITIOUS)
            fastest = max(fastest, float(np.max(np.linalg.norm(np.asarray(frame.velocity)[band], axis=1))))
        last = seq[len(seq) - 1]
        fictitious = int(np.sum(np.asarray(last["kind"]) == int(ParticleKind.FICTITIOUS)))
        errors_a = np.asarray(errors)
        at = {f"volume_error_at_{t:g}s": float(errors_a[np.argmin(np.abs(np.asarray(times) - t))])
              for t in (2.0, 5.0, 10.0) if t <= end_time}
        return {"grid_tolerance": grid_tolerance, "wall_s": wall, "frames": len(seq),
                "volume_error_worst": float(np.max(np.abs(errors_a))),
                "worst_at_s": times[int(np.argmax(np.abs(errors_a)))], **at,
                "absorbed": absorbed, "seeded": seeded, "band_end": len(last) - fictitious,
                "fictitious_end": fictitious, "max_band_speed": fastest,
                "times": times, "volume_errors": errors}
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--end-time", type=float, default=10.0)
    ap.add_argument("--tolerances", type=float, nargs="+", default=[1.0, 0.5, 0.75, 1.5, 2.0],
                    help="coarse-grid pressure tolerances, x 1e-4")
    ap.add_argument("--name", default="hybrid_wave_volume", help="result file name (benchmarks/results)")
    args = ap.parse_args()
    runs = []
    for tol in args.tolerances:
        r = run(args.end_time, tol * 1e-4)
        print(f"grid_tolerance {tol:g}e-4: worst {100 * r['volume_error_worst']:.3f} % at {r['worst_at_s']:.2f} s, "
              f"absorbed {r['absorbed']:.0f}, seeded {r['seeded']:.0f}, wall {r['wall_s']:.0f} s", flush=True)
        runs.append(r)
    worst = max(r["volume_error_worst"] for r in runs)
    path = write_result(args.name, {"end_time": args.end_time, "goal": GOAL, "worst_over_runs": worst,
                                    "met": bool(worst < GOAL), "runs": runs})
    print(f"worst over {len(runs)} runs: {100 * worst:.3f} % (goal {100 * GOAL:g} %) -> {path}")


if __name__ == "__main__":
    main()
