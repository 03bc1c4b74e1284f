"""Benchmark: neural up-resing on held-out paired runs (embrun.neural).

On each held-out sample (split "test") of a paired dataset, per LR frame, the symmetric
Chamfer distance to the paired HR frame of

- the LR particles themselves;
- naive upsampling: k children uniformly at random in each LR particle's cube (new each frame);
- the sub-lattice: k children on the octant centres of each LR particle's cube, carried with it;
- SPH-interpolated advection: children starting on the sub-lattice, each frame moved by the LR
  velocity field interpolated at them (Shepard-normalised poly6 window, radius 4 LR radii);
- the model (``embrun.neural.upres``, the shipped one by default), and its raw predictions
  without the temporal blend (``model_blend1``).

Also: the time ``upres`` takes per frame (network + I/O, and the network alone) against the HR
run's simulation time per frame; the flicker (mean frame-to-frame acceleration of the output
particles, by id) of each against the HR run's; the model's training time and data size (from its
training folder and the dataset index); a side-by-side video LR | up-resed | HR. EMD is not
computed (scipy, for an assignment solver, is not a dependency). Result: benchmarks/results/upres.json.

    uv run python benchmarks/upres.py --data DATASET [DATASET ...] [--model M] [--train-folder M.train] [--video]

With several datasets, the figures are over all their held-out samples, and per dataset.
The timing against the HR simulation on the shipped dam break (both simulations and upres in
this process, the same threads), at one size or several (``--speed-scales``: the domain and
column that many times as long and wide, the same radii):

    uv run python benchmarks/upres.py --speed-only --speed-radius 0.005 --speed-scales 1 2 --threads 1 --result R
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

from benchmarks.common import RESULTS, write_result  # noqa: E402
from embrun.io.sequence import Sequence, read_sequence  # noqa: E402
from embrun.metrics import chamfer  # noqa: E402
from embrun.neural.baselines import lattice_children, naive_children  # noqa: E402
from embrun.neural.data import read_dataset  # noqa: E402
from embrun.neural.graph import radius_graph  # noqa: E402
from embrun.neural.layers import poly6_window  # noqa: E402
from embrun.neural.train import use_cpu_threads  # noqa: E402
from embrun.neural.upres import DEFAULT_MODEL, NeuralUpres, UpresParams  # noqa: E402

K = 8


def interpolated_velocity(points: np.ndarray, x: np.ndarray, v: np.ndarray, reach: float) -> np.ndarray:
    """The LR velocity field at ``points``: Shepard-normalised poly6-windowed neighbour average."""
    g = radius_graph(points, x, reach)
    w = poly6_window(torch.linalg.vector_norm(g.offset, dim=1) / reach).numpy().astype(np.float64)
    num = np.zeros((len(points), 3))
    den = np.zeros(len(points))
    np.add.at(num, g.target.numpy(), w[:, None] * v[g.source.numpy()])
    np.add.at(den, g.target.numpy(), w)
    return num / np.maximum(den, 1e-12)[:, None]


def sph_advected(lr: Sequence) -> list[np.ndarray]:
    """Children on the sub-lattice at frame 0, then carried by the interpolated LR velocity."""
    lo, hi = lr.bounds
    r = lr.particle_radius
    f0 = lr[0]
    y = lattice_children(f0.position, r, K)
    out, before = [y.copy()], f0
    for i in range(1, len(lr)):
        f = lr[i]
        dt = f.time - before.time
        v0 = interpolated_velocity(y, before.position, before.velocity, 4 * r)
        v1 = interpolated_velocity(y, f.position, f.velocity, 4 * r)
        y = np.clip(y + dt * 0.5 * (v0 + v1), lo, hi)
        out.append(y.copy())
        before = f
    return out


def flicker(frames: list[np.ndarray], times: np.ndarray) -> float:
    """Mean |x(t+1) - 2 x(t) + x(t-1)| / dt^2 over the particles (same order every frame)."""
    acc = [np.linalg.norm(c - 2 * b + a, axis=1).mean() / (times[i + 1] - times[i]) ** 2
           for i, (a, b, c) in enumerate(zip(frames, frames[1:], frames[2:], strict=False))]
    return float(np.mean(acc))


def by_id(seq: Sequence, indices: list[int]) -> list[np.ndarray]:
    """Positions of the frames, each sorted by particle id (the ids of the first frame)."""
    out = []
    for i in indices:
        f = seq[i]
        out.append(np.asarray(f.position, np.float64)[np.argsort(f["id"], kind="stable")])
    return out


class TimedUpres(NeuralUpres):
    """The post-process, timing the network's part of each frame."""

    def predict(self, now, before, radius):
        t = time.perf_counter()
        out = super().predict(now, before, radius)
        self.network_s = getattr(self, "network_s", 0.0) + time.perf_counter() - t
        return out


def bench_sample(lr_path: Path, hr_path: Path, corr_path: Path, model: Path, work: Path) -> dict:
    lr, hr = read_sequence(lr_path), read_sequence(hr_path)
    paired = read_sequence(corr_path).derived_from["params"]["paired_frames"]
    work = work / lr_path.parents[2].name  # the dataset's folder: samples of two datasets may share names
    up_dir = work / lr_path.parent.name
    proc = TimedUpres(model)
    t = time.perf_counter()
    proc.run(lr, up_dir)
    upres_s = (time.perf_counter() - t) / len(lr)
    network_s = proc.network_s / len(lr)
    up = read_sequence(up_dir)
    # the network's own predictions, without the temporal blend (blend 1)
    TimedUpres(model, UpresParams(blend=1.0)).run(lr, work / (lr_path.parent.name + "_blend1"))
    raw = read_sequence(work / (lr_path.parent.name + "_blend1"))
    rng = np.random.default_rng(0)
    advected = sph_advected(lr)
    rows = {name: [] for name in ("lr", "naive", "sub_lattice", "sph_advected", "model", "model_blend1")}
    for i in range(len(lr)):
        f, h = lr[i], hr[paired[i]].position
        r = lr.particle_radius
        rows["lr"].append(chamfer(f.position, h))
        rows["naive"].append(chamfer(naive_children(f.position, r, K, rng), h))
        rows["sub_lattice"].append(chamfer(lattice_children(f.position, r, K), h))
        rows["sph_advected"].append(chamfer(advected[i], h))
        rows["model"].append(chamfer(up[i].position, h))
        rows["model_blend1"].append(chamfer(raw[i].position, h))
    summary = json.loads((hr_path / "summary.json").read_text())
    hr_frame_s = float(summary["wall_time"]) / max(1, int(summary["frames_written"]))
    lr_frames = list(range(len(lr)))
    lattice_frames = [lattice_children(p, lr.particle_radius, K) for p in by_id(lr, lr_frames)]
    return {
        "sample": lr_path.parent.name, "frames": len(lr), "lr_particles": len(lr[0]), "hr_particles": len(hr[0]),
        "chamfer_m": {k: float(np.mean(v)) for k, v in rows.items()},
        "chamfer_m_last_third": {k: float(np.mean(v[2 * len(v) // 3:])) for k, v in rows.items()},
        "flicker_m_s2": {"hr": flicker(by_id(hr, list(range(len(hr)))), hr.times()),
                         "lr": flicker(by_id(lr, lr_frames), lr.times()),
                         "sub_lattice": flicker(lattice_frames, lr.times()),
                         "sph_advected": flicker(advected, lr.times()),
                         "model": flicker(by_id(up, lr_frames), up.times()),
                         "model_blend1": flicker(by_id(raw, lr_frames), raw.times())},
        "upres_s_per_frame": upres_s, "network_s_per_frame": network_s, "hr_sim_s_per_frame": hr_frame_s,
        "speedup_vs_hr": hr_frame_s / upres_s, "speedup_network_vs_hr": hr_frame_s / network_s,
        "up_dir": str(up_dir),
    }


def dam_break_scene(radius: float, end_time: float, scale: float = 1.0) -> Any:
    """The shipped dam break at particle radius ``radius``, its domain and water column ``scale``
    times as long and as wide (x, z; the heights kept): more particles at the same radius."""
    from embrun.scene import load_scene

    base = json.loads((ROOT / "scenes" / "dam_break.json").read_text())
    sized = [f"{part}.{k}={base_value * scale}"
             for part, box in (("domain.max", base["domain"]["max"]), ("fluids.0.max", base["fluids"][0]["max"]))
             for k, base_value in ((0, box[0]), (2, box[2]))]
    return load_scene(ROOT / "scenes" / "dam_break.json",
                      overrides=[f"solver.particle_radius={radius}", f"output.end_time={end_time}", *sized])


def speed_at(radius: float, end_time: float, model: Path, work: Path, scale: float = 1.0) -> dict:
    """The shipped dam break (``scale``: :func:`dam_break_scene`) at LR radius 2 ``radius`` and
    HR ``radius``: simulation time per HR frame against upres per LR frame (wall, and CPU time
    of this process), and the Chamfer distances to HR (frames paired by index)."""
    import embrun

    runs, cpu = {}, {}
    for name, r in (("lr", 2 * radius), ("hr", radius)):
        c = time.process_time()
        embrun.simulate(dam_break_scene(r, end_time, scale), work / f"speed_{name}_{scale}", device="cpu")
        cpu[name] = time.process_time() - c
        runs[name] = read_sequence(work / f"speed_{name}_{scale}")
    proc = TimedUpres(model)
    t, c = time.perf_counter(), time.process_time()
    proc.run(runs["lr"], work / f"speed_up_{scale}")
    upres_s = (time.perf_counter() - t) / len(runs["lr"])
    upres_cpu_s = (time.process_time() - c) / len(runs["lr"])
    up = read_sequence(work / f"speed_up_{scale}")
    summary = json.loads((work / f"speed_hr_{scale}" / "summary.json").read_text())
    frames_hr = max(1, int(summary["frames_written"]))
    hr_frame_s = float(summary["wall_time"]) / frames_hr
    lr, hr = runs["lr"], runs["hr"]
    last = len(lr) - 1
    return {"radius_lr": 2 * radius, "radius_hr": radius, "scale": scale, "frames": len(lr),
            "lr_particles": len(lr[0]), "hr_particles": len(hr[0]), "hr_sim_s_per_frame": hr_frame_s,
            "hr_sim_cpu_s_per_frame": cpu["hr"] / frames_hr, "upres_s_per_frame": upres_s,
            "upres_cpu_s_per_frame": upres_cpu_s, "network_s_per_frame": proc.network_s / len(lr),
            "speedup_vs_hr": hr_frame_s / upres_s, "speedup_cpu_vs_hr": cpu["hr"] / frames_hr / upres_cpu_s,
            "speedup_network_vs_hr": hr_frame_s * len(lr) / proc.network_s,
            "chamfer_m_last_frame": {
                "lr": chamfer(lr[last].position, hr[last].position),
                "sub_lattice": chamfer(lattice_children(lr[last].position, lr.particle_radius, K), hr[last].position),
                "model": chamfer(up[last].position, hr[last].position)}}


def dataset_facts(dataset: Path) -> dict:
    index = json.loads((dataset / "dataset.json").read_text())
    done = [s for s in index["samples"] if s.get("status") == "done"]
    return {"path": str(dataset), "samples": len(done), "train": sum(s["split"] == "train" for s in done),
            "test": sum(s["split"] == "test" for s in done),
            "bytes": sum(p.stat().st_size for p in (dataset / "samples").rglob("*") if p.is_file()),
            "make_wall_s": sum(sum((s.get("wall_s") or {}).values()) for s in done)}


def figures(samples: list[dict]) -> dict:
    """Mean Chamfer and flicker over held-out samples, and the ratios the issue's goals are on."""
    mean = {k: float(np.mean([s["chamfer_m"][k] for s in samples])) for k in samples[0]["chamfer_m"]}
    best_other = min(mean["sub_lattice"], mean["sph_advected"])
    flick = {k: float(np.mean([s["flicker_m_s2"][k] for s in samples])) for k in samples[0]["flicker_m_s2"]}
    return {"held_out_samples": len(samples), "chamfer_m": mean,
            "model_vs_naive": 1.0 - mean["model"] / mean["naive"],
            "model_vs_sub_lattice": 1.0 - mean["model"] / mean["sub_lattice"],
            "model_vs_best_non_learned": 1.0 - mean["model"] / best_other,
            "flicker_m_s2": flick, "flicker_model_over_hr": flick["model"] / flick["hr"]}


def training_facts(train_folder: Path | None, datasets: list[Path]) -> dict:
    facts: dict = {"datasets": [dataset_facts(d) for d in datasets]}
    if train_folder is not None and (train_folder / "metrics.csv").is_file():
        import csv

        with open(train_folder / "metrics.csv") as f:
            rows = list(csv.DictReader(f))
        facts["training"] = {"epochs": len(rows), "wall_s": sum(float(r["wall_s"]) for r in rows),
                             "final": {k: float(v) for k, v in rows[-1].items()},
                             "record": json.loads((train_folder / "train.json").read_text())}
    return facts


def held_out(datasets: list[Path], model: Path, train_folder: Path | None, work: Path) -> dict:
    """The figures over the held-out samples of every dataset, and per dataset."""
    per_dataset = {}
    samples = []
    for data in datasets:
        mine = []
        for s in read_dataset(data, "test"):  # held-out samples only
            mine.append(bench_sample(s.correspondence.parent, s.hr, s.correspondence, model, work))
            print(json.dumps(mine[-1], indent=1), flush=True)
        per_dataset[str(data)] = figures(mine)
        samples += mine
    return {
        "samples": samples,
        **figures(samples),
        "per_dataset": per_dataset,
        "speedup_vs_hr": float(np.mean([s["speedup_vs_hr"] for s in samples])),
        "speedup_network_vs_hr": float(np.mean([s["speedup_network_vs_hr"] for s in samples])),
        "goals": {"model_vs_naive": 0.40, "model_vs_best_non_learned": 0.15, "flicker_model_over_hr": 2.0,
                  "speedup_vs_hr": 20.0},
        **training_facts(train_folder, datasets),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, nargs="+", default=[], help="dataset folder(s); their test splits")
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--train-folder", type=Path, default=None)
    ap.add_argument("--result", default="upres", help="name of the result json in benchmarks/results/")
    ap.add_argument("--video", action="store_true", help="side-by-side video of the first held-out sample")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--speed-radius", type=float, default=None,
                    help="also time the shipped dam break at HR radius R (LR 2R) against upres")
    ap.add_argument("--speed-end-time", type=float, default=0.5)
    ap.add_argument("--speed-scales", type=float, nargs="+", default=[1.0],
                    help="dam break sizes for the timing (x, z of domain and column; 1 = the shipped scene)")
    ap.add_argument("--speed-only", action="store_true", help="only the timing (no held-out samples)")
    a = ap.parse_args()
    if not a.data and not a.speed_only:
        ap.error("--data is needed (or --speed-only with --speed-radius)")
    use_cpu_threads(a.threads)
    work = Path(tempfile.mkdtemp(prefix="embrun-upres-bench-"))
    result: dict = {"data": [str(d) for d in a.data], "model": str(a.model)}
    if not a.speed_only:
        result.update(held_out(a.data, a.model, a.train_folder, work))
    if a.speed_radius is not None:
        sizes = [speed_at(a.speed_radius, a.speed_end_time, a.model, work, s) for s in a.speed_scales]
        result["speed"] = sizes[0]
        if len(sizes) > 1:
            result["speed_by_scale"] = sizes
        print(json.dumps(sizes, indent=1), flush=True)
    if a.video:
        from embrun.render.preview import render_side_by_side

        s = read_dataset(a.data[0], "test")[0]
        seqs = [read_sequence(s.correspondence.parent), read_sequence(result["samples"][0]["up_dir"]),
                read_sequence(s.hr)]
        _, mp4 = render_side_by_side(seqs, work / "video", ("LR", "up-resed", "HR"), 480, 270)
        target = RESULTS / "upres_side_by_side.mp4"
        target.write_bytes(Path(mp4).read_bytes())
        result["video"] = str(target.relative_to(ROOT))
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, indent=1))
    print("wrote", write_result(a.result, result))


if __name__ == "__main__":
    main()
