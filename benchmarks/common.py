"""Shared pieces of the benchmarks: runs in subprocesses (clean peak memory), machine facts,
surge-front and density-error metrics applied the same way to embrun and its peers, JSON results."""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dam_break_front.csv"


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


def run_embrun(scene: dict[str, Any], out: Path, threads: int, device: str = "cpu") -> dict[str, Any]:
    """Run one embrun simulation in a fresh process; return its summary and memory use."""
    arg = json.dumps({"scene": scene, "out": str(out), "threads": threads, "device": device})
    env = dict(os.environ, EMBRUN_THREADS=str(threads))
    proc = subprocess.run([sys.executable, "-c", _EMBRUN_CHILD, arg], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"embrun run failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("EMBRUN_RESULT "))
    return json.loads(line[len("EMBRUN_RESULT "):])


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


def martin_moyce() -> np.ndarray:
    """Martin & Moyce (1952) surge front, rows (T, Z) (see ../shared/reference)."""
    rows = []
    for line in REFERENCE.read_text().splitlines():
        if line.startswith("#") or line.startswith("T") or not line.strip():
            continue
        rows.append([float(v) for v in line.split(",")])
    return np.asarray(rows)


def front_error_vs_reference(times: np.ndarray, fronts: np.ndarray, a: float, g: float = 9.81,
                             t_max: float = 3.0) -> dict[str, float]:
    """Relative error of a surge-front curve against Martin & Moyce for 0 < T < t_max."""
    ref = martin_moyce()
    ref = ref[ref[:, 0] < t_max]
    T = times * np.sqrt(2 * g / a)
    Z = fronts / a
    sim = np.interp(ref[:, 0], T, Z)
    rel = np.abs(sim - ref[:, 1]) / ref[:, 1]
    return {"max_relative_error": float(rel.max()), "mean_relative_error": float(rel.mean()),
            "points": int(len(ref))}


def density_error(density: np.ndarray, rest_density: float) -> float:
    """Average relative compression, mean(max(rho/rho0 - 1, 0)): the DFSPH error measure."""
    return float(np.mean(np.maximum(density / rest_density - 1.0, 0.0)))
