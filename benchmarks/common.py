"""Shared pieces of the benchmarks: runs in subprocesses (clean peak memory), embrun and its
peers run in turn (fastest of each kept), machine facts, surge-front and density-error metrics
applied the same way to embrun and its peers, result tables and JSON results."""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, Any]:
    info: dict[str, Any] = {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                            "python": platform.python_version()}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import warp as wp

        wp.config.quiet = True
        wp.init()
        info["cuda_devices"] = [wp.get_device(f"cuda:{i}").name for i in range(wp.get_cuda_device_count())]
    except Exception:  # noqa: BLE001 - informational only
        pass
    return info


def write_result(name: str, data: dict[str, Any]) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    data = {"benchmark": name, "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "machine": machine(), **data}
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
    return path


def peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


_EMBRUN_CHILD = r"""
import json, resource, sys, time
from pathlib import Path
args = json.loads(sys.argv[1])
from embrun import launch
launch.set_cpu_threads(args["threads"])
import numpy as np
from embrun.scene import scene_from_dict
from embrun.simulation import Simulation
base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
scene = scene_from_dict(args["scene"], check_geometry=True)
sim = Simulation(scene, args["out"], device=args["device"], force=True)
t0 = time.perf_counter()
summary = sim.run(progress=False)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print("EMBRUN_RESULT " + json.dumps({"summary": summary.to_dict(), "baseline_rss": base_rss, "peak_rss": peak,
      "fluid_particles": summary.particles}))
"""


def run_process(cmd: list[str], what: str, env: dict[str, str] | None = None,
                timeout: float | None = None) -> tuple[str, str, float]:
    """Run ``cmd`` to completion (killed after ``timeout`` seconds if given); return its stdout,
    its stderr and its wall seconds. Raises RuntimeError naming ``what`` with the tails of both
    streams when it fails or runs out of time."""
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        raise RuntimeError(f"{what} ran past {timeout:g} s and was stopped") from e
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{what} failed (exit code {proc.returncode}):\n"
                           f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc.stdout, proc.stderr, wall


def tagged_json(text: str, tag: str) -> dict[str, Any]:
    """The JSON object on the line of ``text`` that starts with ``tag`` and a space."""
    prefix = tag + " "
    for line in text.splitlines():
        if line.startswith(prefix):
            return json.loads(line[len(prefix):])
    raise RuntimeError(f"no {tag} line in the output:\n{text[-3000:]}")


def run_embrun(scene: dict[str, Any], out: Path, threads: int, device: str = "cpu",
               timeout: float | None = None) -> dict[str, Any]:
    """Run one embrun simulation in a fresh process (stopped after ``timeout`` seconds if
    given: RuntimeError); return its summary and memory use."""
    arg = json.dumps({"scene": scene, "out": str(out), "threads": threads, "device": device})
    env = dict(os.environ, EMBRUN_THREADS=str(threads))
    stdout, _, _ = run_process([sys.executable, "-c", _EMBRUN_CHILD, arg], "embrun run", env=env, timeout=timeout)
    return tagged_json(stdout, "EMBRUN_RESULT")


def fastest(runs: list[dict[str, Any]], key: str) -> dict[str, Any]:
    """The run with the smallest ``key``, with every run's ``key`` added as ``all_runs_<key>``."""
    best = dict(min(runs, key=lambda r: r[key]))
    best[f"all_runs_{key}"] = [r[key] for r in runs]
    return best


def alternate(repeats: int, sides: dict[str, Callable[[], dict[str, Any]]], labels: dict[str, str],
              key: str) -> dict[str, dict[str, Any]]:
    """Run the sides in turn ``repeats`` times (a, b, a, b, ...), so that a machine whose speed
    drifts during the benchmark slows every side alike; return each side's fastest run by ``key``
    (see :func:`fastest`)."""
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in sides}
    for k in range(repeats):
        for name, run in sides.items():
            print(f"[{k + 1}/{repeats}] {labels[name]} ...", flush=True)
            runs[name].append(run())
    return {name: fastest(rs, key) for name, rs in runs.items()}


def print_table(columns: dict[str, dict[str, Any]], rows: list[tuple[str, str, str]]) -> None:
    """One column per side (title -> its result), one row per (label, key, format); '-' where a
    side lacks the key or has None."""
    print(f"\n  {'':34s}" + "".join(f"{title:>16s}" for title in columns))
    for label, key, fmt in rows:
        vals = [side.get(key) for side in columns.values()]
        print(f"  {label:34s}" + "".join(f"{fmt.format(v) if v is not None else '-':>16s}" for v in vals))


def scratch(prefix: str) -> Path:
    return Path(tempfile.mkdtemp(prefix=f"embrun-bench-{prefix}-"))


# --------------------------------------------------------------------- physics metrics


def surge_front(position: np.ndarray, x_back: float, floor_y: float, band: float) -> float:
    """Distance from the back wall of the surge front: the 99th-percentile x of the particles
    within ``band`` of the floor (robust to a few splashing particles)."""
    near = position[position[:, 1] < floor_y + band]
    if len(near) == 0:
        return float("nan")
    return float(np.percentile(near[:, 0], 99.0) - x_back)


def density_error(density: np.ndarray, rest_density: float) -> float:
    """Average relative compression, mean(max(rho/rho0 - 1, 0)): the DFSPH error measure."""
    return float(np.mean(np.maximum(density / rest_density - 1.0, 0.0)))
