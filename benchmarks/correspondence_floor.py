"""Benchmark: the sampling floor of the particle Chamfer distance on a paired LR/HR run.

How low can the symmetric Chamfer distance between the LR particles and the HR particles go,
whatever the LR particles' placement? Per frame, three placements of about as many points as
the LR run has particles, all on the HR liquid itself, and the lowest Chamfer among them (an
achievable value: the floor is at most that):

- ``lattice``: a cubic lattice of the LR spacing (8 offsets of half a spacing) kept where the
  HR liquid's SDF is below -c (c = 0.5, 1 or 1.5 LR radii: LR particles lie about one LR
  radius under their surface); only placements within 10 % of the LR particle count;
- ``subset``: one HR particle per cell of the LR spacing (the one nearest its cell's HR
  centroid) in as many of the fullest cells as the LR run has particles (8 offsets of the
  cells): LR->HR is 0, HR->LR is what the sparse set leaves;
- ``kmeans``: Lloyd iterations (each HR particle to its nearest centre, centres to the mean
  of theirs) from the best subset, the HR->LR term near its least, and the same centres
  moved onto their nearest HR particles (``kmeans_snapped``: LR->HR 0 again).

The reduction the issue's "Chamfer at least 40 % lower" asks for is possible only where the
floor is under 60 % of the LR particles' own Chamfer. Results:
benchmarks/results/correspondence_floor[_TAG].json.

    uv run python benchmarks/correspondence_floor.py --lr LR_RUN --hr HR_RUN [--corr CORR] [--tag fine]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

from benchmarks.common import write_result  # noqa: E402
from embrun.io.sequence import read_sequence  # noqa: E402
from embrun.metrics import chamfer, nearest  # noqa: E402
from embrun.upres.grid import common_grid, sample_field  # noqa: E402
from embrun.upres.sdf import liquid_sdf  # noqa: E402

PLACEMENTS = ("lattice", "subset", "kmeans", "kmeans_snapped")
OFFSETS = [np.array([i, j, k]) * 0.5 for i in (0, 1) for j in (0, 1) for k in (0, 1)]


def lattice(phi, grid, lo, hi, spacing, radius, count):
    """The best lattice placement (module notes): (chamfer-ready points or None)."""
    out = []
    for o in OFFSETS:
        axes = [np.arange(lo[a] + (0.5 + o[a]) * spacing, hi[a], spacing) for a in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        depth = sample_field(phi, grid, pts).astype(np.float64)
        for c in (0.5, 1.0, 1.5):
            p = pts[depth <= -c * radius]
            if abs(len(p) - count) <= 0.1 * count:
                out.append(p)
    return out


def subsets(hr, spacing, count):
    """One HR particle per cell of the LR spacing, in the ``count`` fullest cells, per offset
    of the cells."""
    out = []
    for o in OFFSETS:
        key = np.floor((hr - hr.min(0)) / spacing + o).astype(np.int64)
        _, cell = np.unique(key, axis=0, return_inverse=True)
        cell = cell.ravel()
        n = cell.max() + 1
        centroid = np.zeros((n, 3))
        np.add.at(centroid, cell, hr)
        centroid /= np.bincount(cell, minlength=n)[:, None]
        d = np.linalg.norm(hr - centroid[cell], axis=1)
        order = np.lexsort((d, cell))
        first = order[np.r_[True, cell[order][1:] != cell[order][:-1]]]
        fullest = np.argsort(-np.bincount(cell, minlength=n), kind="stable")[:count]
        out.append(hr[first[fullest]])
    return out


def kmeans(hr, start, count, rng, iterations=10):
    """Lloyd iterations from ``start`` made ``count`` points (random HR particles added, or
    random points dropped)."""
    c = start.copy()
    if len(c) > count:
        c = c[rng.choice(len(c), count, replace=False)]
    elif len(c) < count:
        c = np.concatenate([c, hr[rng.choice(len(hr), count - len(c), replace=False)]])
    for _ in range(iterations):
        _, owner = nearest(hr, c)
        sums = np.zeros_like(c)
        np.add.at(sums, owner, hr)
        n = np.bincount(owner, minlength=len(c))
        c = np.where(n[:, None] > 0, sums / np.maximum(n, 1)[:, None], c)
    return c


def frame_floor(lr_pos, hr_pos, lr, hr, grid):
    spacing, radius = 2 * lr.particle_radius, lr.particle_radius
    lo, hi = hr.bounds
    phi = liquid_sdf(hr_pos, hr.particle_radius, grid, walls=hr.bounds)
    count = len(lr_pos)
    found = {}
    lat = lattice(phi, grid, lo, hi, spacing, radius, count)
    if lat:
        found["lattice"] = min(chamfer(p, hr_pos) for p in lat)
    subs = [(chamfer(p, hr_pos), p) for p in subsets(hr_pos, spacing, count)]
    best_sub = min(subs, key=lambda s: s[0])
    found["subset"] = best_sub[0]
    found["subset_count"] = len(best_sub[1])
    centres = kmeans(hr_pos, best_sub[1], count, np.random.default_rng(0))
    found["kmeans"] = chamfer(centres, hr_pos)
    found["kmeans_snapped"] = chamfer(hr_pos[nearest(centres, hr_pos)[1]], hr_pos)
    found["floor"] = min(found[k] for k in PLACEMENTS if k in found)
    return found


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lr", type=Path, required=True)
    ap.add_argument("--hr", type=Path, required=True)
    ap.add_argument("--corr", type=Path, help="the LR run's correspondence (its frame pairing and displacement)")
    ap.add_argument("--step", type=int, default=1, help="every STEP-th frame")
    ap.add_argument("--measure-cells", type=int, default=128)
    ap.add_argument("--tag", default="")
    args = ap.parse_args()
    lr, hr = read_sequence(args.lr), read_sequence(args.hr)
    corr = read_sequence(args.corr) if args.corr else None
    pairs = corr.derived_from["params"]["paired_frames"] if corr else list(range(len(lr)))
    grid = common_grid(lr, hr, args.measure_cells)
    rows = []
    for i in range(0, len(lr), args.step):
        x, y = lr[i].position.astype(np.float64), hr[pairs[i]].position.astype(np.float64)
        row = {"frame": i, "hr_frame": pairs[i], "lr_particles": len(x), "chamfer_before": chamfer(x, y)}
        if corr is not None:
            row["chamfer_after"] = chamfer(x + corr[i]["target_displacement"], y)
        row |= frame_floor(x, y, lr, hr, grid)
        rows.append(row)
        print({k: round(v, 5) if isinstance(v, float) else v for k, v in row.items()}, flush=True)
    mean = {k: float(np.mean([r[k] for r in rows if k in r])) for k in rows[0] if k not in ("frame", "hr_frame")}
    mean["lattice"] = float(np.mean([r["lattice"] for r in rows if "lattice" in r])) if any(
        "lattice" in r for r in rows) else None
    result = {"lr": str(args.lr), "hr": str(args.hr), "lr_radius": lr.particle_radius,
              "hr_radius": hr.particle_radius, "frames_measured": len(rows), "mean": mean,
              "floor_over_before": mean["floor"] / mean["chamfer_before"],
              "largest_possible_reduction": 1 - mean["floor"] / mean["chamfer_before"],
              "floor_frame0": rows[0]["floor"], "chamfer_before_frame0": rows[0]["chamfer_before"], "frames": rows}
    if corr is not None:
        result["reduction_after"] = 1 - mean["chamfer_after"] / mean["chamfer_before"]
        result["share_of_reducible_removed"] = ((mean["chamfer_before"] - mean["chamfer_after"])
                                               / (mean["chamfer_before"] - mean["floor"]))
    path = write_result("correspondence_floor" + (f"_{args.tag}" if args.tag else ""), result)
    print({k: v for k, v in result.items() if k != "frames"})
    print(path)


if __name__ == "__main__":
    main()
