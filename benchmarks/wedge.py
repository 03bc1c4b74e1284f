"""Benchmark: a wedge of 8 small dam breaks on a local Ray of 2 workers (1 CPU thread each)
against the same 8 runs one after the other in one process on the same cores (2 threads);
then a paired dataset (``embrun.batch.dataset``) of ``--dataset-samples`` samples on the same
2 workers.

Reported: the wall time of each way, the speed-up, Ray's start-up, the round trip of an empty
task, and Ray's overhead per sample (the wedge's wall time times the workers, less the time the
runs themselves took, per sample); for the dataset the wall time per sample, each sample's LR
run, HR run and correspondence times, and the correspondence's time per frame against the time
of simulating one HR frame. Writes benchmarks/results/wedge.json with the machine load.

    uv run --all-extras python benchmarks/wedge.py [--end-time 0.3] [--dataset-samples 4]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import write_result  # noqa: E402

SCENE = {
    "name": "dam",
    "domain": {"min": [0, 0, 0], "max": [0.6, 0.4, 0.12]},
    "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.15, 0.3, 0.12]}],
    "solver": {"type": "dfsph", "particle_radius": 0.015},
    "output": {"fps": 30, "end_time": 0.3, "checkpoint_every": 5},
}
VARY = {"solver.particle_radius": [0.012, 0.015], "fluids.0.max.1": [0.15, 0.2, 0.25, 0.3]}
WORKERS = 2
#: the dataset: the shipped small spec's dam break against an obstacle, fewer samples, shorter
DATASET_SPEC = """
name = "bench"
seed = 1
samples = {samples}
end_time = {end_time}
held_out = 0.25
[resolution]
radius = 0.01
[correspondence]
cells = 64
[[scenes]]
path = "{scene}"
[scenes.vary]
"fluids.0.max.1" = {{ uniform = [0.2, 0.4] }}
"obstacles.0.center.0" = {{ uniform = [0.45, 0.65] }}
"""


def dataset_timing(tmp: Path, samples: int, end_time: float) -> dict:
    """Make a paired dataset on the running Ray; its timings."""
    from embrun.batch.dataset import make_dataset
    from embrun.io.sequence import Sequence

    scene = Path(__file__).resolve().parents[1] / "datasets" / "scenes" / "dam_obstacle.json"
    spec = tmp / "dataset.toml"
    spec.write_text(DATASET_SPEC.format(samples=samples, end_time=end_time, scene=scene))
    t0 = time.perf_counter()
    result = make_dataset(spec, tmp / "dataset", workers=WORKERS, cpus_per_run=1)
    wall = time.perf_counter() - t0
    walls = [r["wall_s"] for r in result.records if r["status"] == "done"]
    frames = len(Sequence(tmp / "dataset" / result.records[0]["lr"]))
    corr = sum(w["correspondence"] for w in walls) / (len(walls) * frames)
    hr = sum(w["hr"] for w in walls) / (len(walls) * frames)
    return {"samples": samples, "end_time": end_time, "frames": frames, "failed": len(result.failed),
            "wall_s": wall, "wall_s_per_sample": wall / samples,
            "sample_in_task_s": [{k: round(v, 3) for k, v in w.items()} for w in walls],
            "correspondence_s_per_frame": corr, "hr_simulation_s_per_frame": hr,
            "correspondence_to_hr_frame": corr / hr}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--end-time", type=float, default=0.3)
    ap.add_argument("--dataset-samples", type=int, default=4)
    args = ap.parse_args()
    from embrun import launch, simulate
    from embrun.batch import build_samples, wedge
    from embrun.batch.ray_jobs import import_ray

    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scene = dict(SCENE, output=dict(SCENE["output"], end_time=args.end_time))
        (tmp / "s.json").write_text(json.dumps(scene))
        samples = build_samples(tmp / "s.json", VARY)

        # one after the other, one process, both cores (kernels compiled by a first warm-up run)
        launch.set_cpu_threads(WORKERS)
        simulate(samples[0].scene, tmp / "warmup", device="cpu", end_time=1 / 30)
        t0 = time.perf_counter()
        serial = []
        for s in samples:
            t = time.perf_counter()
            simulate(s.scene, tmp / "serial" / s.name, device="cpu")
            serial.append(time.perf_counter() - t)
        serial_wall = time.perf_counter() - t0

        ray = import_ray()  # its workers at this process's priority, as the serial runs
        t0 = time.perf_counter()
        ray.init(num_cpus=WORKERS, include_dashboard=False, log_to_driver=False, configure_logging=False)
        ray_start = time.perf_counter() - t0
        noop = ray.remote(lambda: None)
        ray.get(noop.remote())  # a worker started
        t0 = time.perf_counter()
        ray.get([noop.remote() for _ in range(20)])
        round_trip = (time.perf_counter() - t0) / 20
        t0 = time.perf_counter()
        result = wedge(tmp / "s.json", VARY, tmp / "wedge", workers=WORKERS, cpus_per_run=1)
        wedge_wall = time.perf_counter() - t0
        dataset = dataset_timing(tmp, args.dataset_samples, args.end_time)
        ray.shutdown()
    load_after = os.getloadavg()

    runs = [r["wall_time"] for r in result.records]
    overhead = (wedge_wall * WORKERS - sum(runs)) / len(runs)
    out = {
        "size": f"8 runs: particle_radius {VARY['solver.particle_radius']} x column height "
                f"{VARY['fluids.0.max.1']}, end time {args.end_time} s at 30 fps",
        "machine_load": {"loadavg_before": load_before, "loadavg_after": load_after,
                         "note": "shared 2-core machine; other work ran beside it"},
        "serial_one_process_2_threads_s": serial_wall,
        "serial_runs_s": serial,
        "wedge_2_workers_1_thread_s": wedge_wall,
        "wedge_runs_in_task_s": runs,
        "speedup": serial_wall / wedge_wall,
        "ray_init_s": ray_start,
        "ray_empty_task_round_trip_s": round_trip,
        "ray_overhead_per_sample_s": overhead,
        "failed": len(result.failed),
        "dataset": dataset,
    }
    path = write_result("wedge", out)
    print(json.dumps(out, indent=2))
    print(f"written: {path}")


if __name__ == "__main__":
    main()
