"""Benchmark: how much of the Chamfer distance to the HR run any up-resing can remove (the floor).

On each held-out sample of the paired datasets, per LR frame against its paired HR frame (as
benchmarks/upres.py), the symmetric Chamfer distance of

- naive, sub-lattice and the model (``embrun upres``, the shipped model): the figures the
  issue's goals are on;
- ``floor_rerun``: a second HR run of the same scene, its CFL number 0.4 -> 0.35 (an equally
  valid HR simulation that takes other time steps): how close to the HR run another HR run of
  the same scene comes; an up-resing of the LR run cannot be expected to come closer;
  ``floor_rerun_<name>``: further independent HR reruns (``RERUNS``: CFL 0.3, a tighter
  pressure solve, the fluid seeded a quarter HR spacing higher), so that the floor comes with its
  spread over reruns (``floor_rerun_spread``), not one sample of it;
- ``floor_jitter``: the HR particles themselves, each moved uniformly within its own cube
  (side 2 HR radii): naive upsampling with the exact HR shape, the part of naive's distance
  that is random placement, not shape;
- ``floor_coarse_sub_lattice``: the HR particles coarse-grained to LR resolution (one point per
  occupied LR cube, side 2 LR radii, at the mean of its HR particles; cubes with at least half
  of their 8 HR particles) with the sub-lattice's 8 children each: the sub-lattice with the HR
  run's own large-scale shape.

Result: benchmarks/results/upres_floor.json.

    uv run python benchmarks/upres_floor.py --data DATASET [DATASET ...] [--model M] --threads 1
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

import embrun  # noqa: E402
from benchmarks.common import write_result  # noqa: E402
from embrun.io.sequence import read_sequence  # noqa: E402
from embrun.metrics import chamfer  # noqa: E402
from embrun.neural.baselines import lattice_children, naive_children  # noqa: E402
from embrun.neural.data import read_dataset  # noqa: E402
from embrun.neural.train import use_cpu_threads  # noqa: E402
from embrun.neural.upres import DEFAULT_MODEL, NeuralUpres  # noqa: E402
from embrun.scene import apply_overrides, scene_from_dict  # noqa: E402

K = 8
RERUN_CFL = 0.35
#: the further reruns: name -> the scene overrides (``key.sub=value``, as ``embrun run --set``)
#: that make them, or a function of the HR scene that returns them
RERUNS = {
    "cfl_0.3": ["solver.cfl=0.3"],
    "tolerance": ["solver.max_density_error=0.00025", "solver.max_divergence_error=0.0005"],
    "seeding": lambda scene: raised_fluids(scene, 0.5 * scene["solver"]["particle_radius"]),
}


def coarse_grained(hr: np.ndarray, lr_radius: float, origin: np.ndarray) -> np.ndarray:
    """One point per LR cube (side 2 LR radii, from ``origin``) holding at least K/2 HR
    particles, at their mean."""
    cube = np.floor((hr - origin) / (2 * lr_radius)).astype(np.int64)
    keys, inverse, counts = np.unique(cube, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((len(keys), 3))
    np.add.at(sums, inverse.reshape(-1), hr)
    keep = counts >= K // 2
    return sums[keep] / counts[keep, None]


def raised_fluids(scene: dict, by: float) -> list[str]:
    """Overrides that raise every box or sphere fluid by ``by`` (along y, against gravity): its
    seeding lattice (which starts at a box's near corner, or is centred on a sphere) holds other
    particles of the same shape, which settle onto the floor within the first frame."""
    out = []
    for i, fluid in enumerate(scene["fluids"]):
        keys = ("min", "max") if fluid.get("shape") == "box" else ("center",) if "center" in fluid else ()
        out += [f"fluids.{i}.{k}.1={fluid[k][1] + by!r}" for k in keys]
    return out


def rerun(hr_path: Path, out: Path, changes=None) -> embrun.Sequence:
    """The HR run's scene again (positions only) with ``changes`` (see ``RERUNS``; default: the
    CFL number RERUN_CFL)."""
    scene = read_sequence(hr_path).scene
    changes = [f"solver.cfl={RERUN_CFL}"] if changes is None else changes
    scene = apply_overrides(scene, changes(scene) if callable(changes) else changes)
    scene["output"]["attributes"] = ["position"]
    embrun.simulate(scene_from_dict(scene), out, device="cpu")
    return read_sequence(out)


def floor_sample(lr_path: Path, hr_path: Path, corr_path: Path, model: Path, work: Path) -> dict:
    lr, hr = read_sequence(lr_path), read_sequence(hr_path)
    paired = read_sequence(corr_path).derived_from["params"]["paired_frames"]
    name = f"{lr_path.parents[2].name}_{lr_path.parent.name}"
    NeuralUpres(model).run(lr, work / f"{name}_up")
    up = read_sequence(work / f"{name}_up")
    again = rerun(hr_path, work / f"{name}_hr_cfl")
    others = {k: rerun(hr_path, work / f"{name}_hr_{k}", v) for k, v in RERUNS.items()}
    rng = np.random.default_rng(0)
    r, r_hr = lr.particle_radius, hr.particle_radius
    origin = np.asarray(lr.bounds[0], np.float64)
    rows: dict[str, list[float]] = {k: [] for k in ("naive", "sub_lattice", "model", "floor_rerun", "floor_jitter",
                                                    "floor_coarse_sub_lattice")}
    rows.update({f"floor_rerun_{k}": [] for k in others})
    for i in range(len(lr)):
        x = np.asarray(lr[i].position, np.float64)
        h = np.asarray(hr[paired[i]].position, np.float64)
        rows["naive"].append(chamfer(naive_children(x, r, K, rng), h))
        rows["sub_lattice"].append(chamfer(lattice_children(x, r, K), h))
        rows["model"].append(chamfer(up[i].position, h))
        rows["floor_rerun"].append(chamfer(again[min(paired[i], len(again) - 1)].position, h))
        for k, seq in others.items():
            rows[f"floor_rerun_{k}"].append(chamfer(seq[min(paired[i], len(seq) - 1)].position, h))
        rows["floor_jitter"].append(chamfer(h + rng.uniform(-r_hr, r_hr, size=h.shape), h))
        rows["floor_coarse_sub_lattice"].append(chamfer(lattice_children(coarse_grained(h, r, origin), r, K), h))
    return {"sample": name, "frames": len(lr), "lr_particles": len(lr[0]), "hr_particles": len(hr[0]),
            "rerun_frames": len(again), "chamfer_m": {k: float(np.mean(v)) for k, v in rows.items()},
            "chamfer_m_last_third": {k: float(np.mean(v[2 * len(v) // 3:])) for k, v in rows.items()}}


def summary(samples: list[dict]) -> dict:
    mean = {k: float(np.mean([s["chamfer_m"][k] for s in samples])) for k in samples[0]["chamfer_m"]}
    goal = 0.6 * mean["naive"]   # the issue's -40 % vs naive
    reruns = [k for k in mean if k.startswith("floor_rerun")]
    below_naive = [1.0 - mean[k] / mean["naive"] for k in reruns]
    return {"held_out_samples": len(samples), "chamfer_m": mean,
            "goal_chamfer_m_40pc_below_naive": goal,
            "goal_chamfer_m_15pc_below_sub_lattice": 0.85 * mean["sub_lattice"],
            "model_vs_naive": 1.0 - mean["model"] / mean["naive"],
            "floor_rerun_vs_naive": 1.0 - mean["floor_rerun"] / mean["naive"],
            "floor_rerun_vs_sub_lattice": 1.0 - mean["floor_rerun"] / mean["sub_lattice"],
            "floor_rerun_spread": {"reruns": reruns, "vs_naive": dict(zip(reruns, below_naive, strict=True)),
                                   "vs_naive_min": min(below_naive), "vs_naive_max": max(below_naive),
                                   "vs_naive_mean": float(np.mean(below_naive))},
            "floor_coarse_sub_lattice_vs_naive": 1.0 - mean["floor_coarse_sub_lattice"] / mean["naive"],
            "floor_coarse_sub_lattice_vs_sub_lattice": 1.0 - mean["floor_coarse_sub_lattice"] / mean["sub_lattice"],
            "model_gap_closed_sub_lattice_to_coarse_floor":
                (mean["sub_lattice"] - mean["model"]) / (mean["sub_lattice"] - mean["floor_coarse_sub_lattice"]),
            "model_gap_closed_naive_to_coarse_floor":
                (mean["naive"] - mean["model"]) / (mean["naive"] - mean["floor_coarse_sub_lattice"])}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, nargs="+", required=True, help="dataset folder(s); their test splits")
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--result", default="upres_floor")
    a = ap.parse_args()
    use_cpu_threads(a.threads)
    work = Path(tempfile.mkdtemp(prefix="embrun-upres-floor-"))
    per_dataset, samples = {}, []
    for data in a.data:
        mine = [floor_sample(s.correspondence.parent, s.hr, s.correspondence, a.model, work)
                for s in read_dataset(data, "test")]
        for s in mine:
            print(json.dumps(s), flush=True)
        per_dataset[str(data)] = summary(mine)
        samples += mine
    result = {"data": [str(d) for d in a.data], "model": str(a.model), "rerun_cfl": RERUN_CFL,
              "reruns": {k: "fluids raised by half an HR radius" if callable(v) else v for k, v in RERUNS.items()},
              "samples": samples, **summary(samples), "per_dataset": per_dataset}
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, indent=1))
    print("wrote", write_result(a.result, result))


if __name__ == "__main__":
    main()
