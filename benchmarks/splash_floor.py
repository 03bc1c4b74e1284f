"""Benchmark: where the Chamfer distance between the upsampled splash and the fine run's comes
from, and how much of it any placement of fine particles about the input could remove.

Runs on the folders ``benchmarks/splash.py --keep DIR`` leaves (``DIR/coarse``, ``DIR/fine``,
``DIR/upsampled``); splash sets, splash frames and the Chamfer mean as there
(:mod:`embrun.splash.metrics`: mean over the splash frames of the per-frame symmetric Chamfer
distance, half the sum of the two directions' mean nearest distances). Per pair:

- ``frames``: per splash frame, both directions for the input (``fine_to_input``,
  ``input_to_fine``) and the upsampled output (``fine_to_up``, ``up_to_fine``), and how far
  the fine run's splash is from the input's liquid: ``fine_to_liquid`` (mean distance of a
  fine splash particle to the nearest input particle of any kind) and the share of the fine
  splash farther than R and 2 R from it (R the input's radius);
- ``phases``: each phase's share of the Chamfer mean (throw t < 0.3 s, the sheet, the
  fall-back from the first frame after 0.95 s), input and upsampled;
- ``regions``: the fine-to-X direction split into the fine splash within 2 R of X's splash
  and the rest, and the X-to-fine direction into X's splash within 2 R of the fine run's and
  the rest (each part's contribution to the mean, summed over the frames' means);
- ``histograms``: the four directions' nearest distances (bins of 0.01 m, pooled over the
  splash frames, each frame weighted 1 / its count as in the mean);
- ``oracle``: a placement near a set X (the input's splash, or all its liquid) by someone who
  knows the fine run: each fine splash particle's nearest point within delta of X (delta = k R;
  at delta = 0 the input particles nearest to a fine splash particle, each once: the best
  choice of which input particles are splash). Its Chamfer distance to the fine run's splash
  is measured. No set within delta of X can come nearer than half the mean of
  max(d(f, X) - delta, 0) over the fine splash f (its fine-to-set direction alone):
  ``oracle_reduction_at_most`` is the largest reduction against the input's any such set
  can have (a proof-grade bound, loose by up to the other direction);
  ``phases.*.picked``: what those picked input particles are (shares the input's classifier
  calls splash, ballistic, outside the bulk, with few neighbours; median phi / R);
- ``spread``: placements that only use the input: each input splash particle's 16 points
  uniformly in a ball of k R about it, or along its velocity, the input's splash moved
  ballistically by +-1, 2 frames, its x spread about the middle scaled; the upsampled fine
  particles each moved uniformly within k R;
- ``emission``: the upsampled output plus 16 points in a ball of R about every input particle
  that is ballistic and near the surface (phi > theta R) but not splash (lever: seed splash
  where the coarse surface moves freely), or (``emission_away``, Ihmsen-style) about x + R n
  of every surface particle (phi > -R/2, not splash) moving away from the bulk (velocity
  along the level set's outward normal n) faster than a speed; with the volume each adds
  (the whole parent's: ``emission_volume_error``);
- ``classifier_search``: the input's splash chosen by the classifier at other parameters
  (min_neighbours 8/15/23 x tolerance 0.1/0.25/0.5 x enter 1/2 x leave 1/3/5, the measure's
  classifier of the fine run unchanged): the best few by Chamfer reduction against the
  default classifier's input splash (over the splash frames where both have splash; empty
  frames counted), with their volume error — whether a choice of the classifier's thresholds
  finds the input particles the oracle at delta = 0 picks;
- ``coarse_scale``: the fine run classified at the input's scale (its radius 2 r for the
  kernel and the radius test, ``min_neighbours`` x 8 for its density), against which the
  input and the upsampled output are measured as above: whether the gap is the classifier's
  resolution or the place of the splash. The issue's figure stays the one of
  benchmarks/splash.py (the fine run classified at its own radius).

Result: benchmarks/results/splash_floor.json (one entry per DIR).

    uv run python benchmarks/splash_floor.py DIR [DIR ...]
"""

from __future__ import annotations

import argparse
import itertools
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

from benchmarks.common import write_result  # noqa: E402
from embrun.io.sequence import read_sequence  # noqa: E402
from embrun.metrics import chamfer, nearest, nearest_distances  # noqa: E402
from embrun.splash import SplashParams  # noqa: E402
from embrun.splash.classify import BulkField, Classifier, ClassifyParams, outside_bulk  # noqa: E402
from embrun.splash.metrics import splash_sets  # noqa: E402
from embrun.splash.process import scene_gravity  # noqa: E402

BINS = np.arange(0.0, 0.305, 0.01)
SPAWN = 16


def unit_ball(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Points uniformly in the unit ball, ``shape + (3,)``."""
    d = rng.normal(size=(*shape, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d * rng.random((*shape, 1)) ** (1.0 / 3.0)


def oracle(fine: np.ndarray, near: np.ndarray, delta: float) -> tuple[float, float]:
    """(Chamfer distance to ``fine`` of each fine point's nearest point within ``delta`` of
    ``near``, the mean of max(d(f, near) - delta, 0): a floor for any set within ``delta``
    of ``near`` is half of it). At delta 0, the chosen points of ``near``, each once."""
    d, idx = nearest(fine, near)
    centre = near[idx]
    if delta == 0.0:
        placed = near[np.unique(idx)]
    else:
        scale = np.where(d > delta, delta / np.maximum(d, 1e-300), 1.0)[:, None]
        placed = centre + (fine - centre) * scale
    return chamfer(placed, fine), float(np.maximum(d - delta, 0.0).mean())


def picked_summary(picks: list[dict]) -> dict:
    """The oracle's picks over some frames: how many, and which share of them the input's
    classifier calls splash, is ballistic, is outside the bulk (phi > 0), has few neighbours."""
    total = {k: sum(p[k] for p in picks) for k in ("count", "input_splash", "picked_splash", "picked_ballistic",
                                                 "picked_outside", "picked_few_neighbours")}
    n = max(total["count"], 1)
    return {"picked": total["count"], "input_splash": total["input_splash"],
            "share_splash": total["picked_splash"] / n, "share_ballistic": total["picked_ballistic"] / n,
            "share_outside": total["picked_outside"] / n, "share_few_neighbours": total["picked_few_neighbours"] / n,
            "input_splash_picked": total["picked_splash"] / max(total["input_splash"], 1),
            "median_phi_R": float(np.median([p["median_phi_R"] for p in picks]))}


def outward_normal(field: BulkField, points: np.ndarray, eps: float) -> np.ndarray:
    """The unit gradient of the bulk's level set at ``points`` (central differences)."""
    grad = np.stack([field.query(points + eps * e)[1] - field.query(points - eps * e)[1] for e in np.eye(3)], axis=1)
    return grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)


def coarse_states(coarse, params):
    """Per frame of the input: (splash mask, ballistic mask, bulk mask, phi, positions, velocities)."""
    cl = Classifier(params, scene_gravity(coarse.scene), coarse.fps)
    lo, hi = coarse.meta["domain"]["min"], coarse.meta["domain"]["max"]
    out = []
    for i in range(len(coarse)):
        fr = coarse[i]
        x, v = fr.position.astype(np.float64), fr.velocity.astype(np.float64)
        ids = np.asarray(fr["id"]).astype(np.int64)
        ballistic, j = cl.ballistic(ids, x)
        outside, bulk, phi = outside_bulk(x, coarse.particle_radius, params.min_neighbours, lo, hi, "cpu")
        splash, _ = cl.update(ids, x, outside & ballistic, j)
        out.append((splash, ballistic, bulk, phi, x, v))
    return out


def split(d_from: np.ndarray, near: np.ndarray) -> tuple[float, float]:
    """Contributions to the mean of ``d_from`` of the points ``near`` and of the rest."""
    n = len(d_from)
    return float(d_from[near].sum() / n), float(d_from[~near].sum() / n)


def classifier_search(coarse, coarse_sets, fine_sets, keep: int = 5) -> list[dict]:
    """The input's splash under other classifier parameters against the fine run's (see the
    module's notes): the ``keep`` best by Chamfer reduction against the default's."""
    frames = [i for i in range(len(coarse)) if len(coarse_sets[i].position) and len(fine_sets[i].position)]
    fine_volume = sum(fine_sets[i].volume for i in frames)
    found = []
    for mn, tol, enter, leave in itertools.product((8, 15, 23), (0.1, 0.25, 0.5), (1, 2), (1, 3, 5)):
        sets = splash_sets(coarse, ClassifyParams(mn, tol, enter, leave))
        ok = [i for i in frames if len(sets[i].position)]
        ours = np.mean([chamfer(sets[i].position, fine_sets[i].position) for i in ok])
        default = np.mean([chamfer(coarse_sets[i].position, fine_sets[i].position) for i in ok])
        found.append({"min_neighbours": mn, "tolerance": tol, "enter": enter, "leave": leave,
                      "chamfer_reduction": float(1.0 - ours / default), "empty_frames": len(frames) - len(ok),
                      "volume_error": float(sum(sets[i].volume for i in frames) / fine_volume - 1.0)})
    return sorted(found, key=lambda r: -r["chamfer_reduction"])[:keep]


def measure(work: Path) -> dict:
    coarse, fine = read_sequence(work / "coarse"), read_sequence(work / "fine")
    params = SplashParams().classify
    R = coarse.particle_radius
    up_sets, coarse_sets = splash_sets(read_sequence(work / "upsampled")), splash_sets(coarse, params)
    fine_sets = splash_sets(fine, params)
    scale = replace(params, min_neighbours=8 * params.min_neighbours)
    fine_cl = Classifier(scale, scene_gravity(fine.scene), fine.fps)
    own_cl = Classifier(params, scene_gravity(fine.scene), fine.fps)     # as splash_sets: for velocities
    lo, hi = fine.meta["domain"]["min"], fine.meta["domain"]["max"]
    states = coarse_states(coarse, params)
    rng = np.random.default_rng(0)
    ks = (0.0, 0.5, 1.0, 2.0, 3.0)
    directions = ("fine_to_input", "input_to_fine", "fine_to_up", "up_to_fine")
    rows, hist = [], {k: np.zeros(len(BINS) - 1) for k in directions}
    acc: dict[str, list[float]] = {}
    coarse_scale_rows = []

    def add(name: str, value: float) -> None:
        acc.setdefault(name, []).append(value)

    for i in range(len(coarse)):
        fr = fine[i]
        xf = fr.position.astype(np.float64)
        fine_ids = np.asarray(fr["id"]).astype(np.int64)
        m, _, _ = fine_cl.classify(fine_ids, xf, R, lo, hi, "cpu")
        own, _, _ = own_cl.classify(fine_ids, xf, fine.particle_radius, lo, hi, "cpu")
        c, u, f = coarse_sets[i].position, up_sets[i].position, fine_sets[i].position
        if len(c) == 0 or len(f) == 0:
            continue
        if len(u) == 0:
            raise SystemExit(f"{work}: splash frame {i} has no upsampled splash")
        if m.any():
            coarse_scale_rows.append((chamfer(c, xf[m]), chamfer(u, xf[m]), m.sum() * (2 * fine.particle_radius) ** 3,
                                      coarse_sets[i].volume, up_sets[i].volume))
        splash, ballistic, bulk, phi, x, v = states[i]
        d = {"fine_to_input": nearest_distances(f, c), "input_to_fine": nearest_distances(c, f),
             "fine_to_up": nearest_distances(f, u), "up_to_fine": nearest_distances(u, f)}
        for k, a in d.items():
            hist[k] += np.histogram(np.minimum(a, BINS[-1] - 1e-9), BINS)[0] / len(a)
        to_liquid = nearest_distances(f, x)
        row = {"frame": i, "time": fr.time, "fine_splash": len(f), "input_splash": len(c), "upsampled_splash": len(u),
               **{k: float(a.mean()) for k, a in d.items()},
               "fine_to_liquid": float(to_liquid.mean()), "fine_beyond_R": float((to_liquid > R).mean()),
               "fine_beyond_2R": float((to_liquid > 2 * R).mean()),
               "input_splash_speed_x": float(np.abs(v[splash, 0]).mean()),
               "fine_splash_speed_x": float(np.abs(fr.velocity[own, 0]).mean())}
        rows.append(row)
        f_to_c = d["fine_to_input"]
        for name, (a, near) in {"fine_to_input": (f_to_c, f_to_c <= 2 * R),
                                "fine_to_up": (d["fine_to_up"], d["fine_to_up"] <= 2 * R),
                                "input_to_fine": (d["input_to_fine"], d["input_to_fine"] <= 2 * R),
                                "up_to_fine": (d["up_to_fine"], d["up_to_fine"] <= 2 * R)}.items():
            near_part, far_part = split(a, near)
            add(f"region_{name}_near", near_part)
            add(f"region_{name}_far", far_part)
        add("input", chamfer(c, f))
        add("upsampled", chamfer(u, f))
        for k in ks:
            for name, near in (("splash", c), ("liquid", x)):
                got, floor = oracle(f, near, k * R)
                add(f"oracle_input_{name}_{k:g}R", got)
                add(f"floor_input_{name}_{k:g}R", floor)
        # what the oracle at delta = 0 picks: the input particles nearest to the fine splash
        picked = np.zeros(len(x), dtype=bool)
        picked[nearest(f, x)[1]] = True
        row["picked"] = {"count": int(picked.sum()), "input_splash": int(splash.sum()),
                         "picked_splash": int((picked & splash).sum()),
                         "picked_ballistic": int((picked & ballistic).sum()),
                         "picked_outside": int((picked & (phi > 0)).sum()),
                         "picked_few_neighbours": int((picked & ~bulk).sum()),
                         "median_phi_R": float(np.median(phi[picked]) / R)}
        cv = v[splash]
        for k in (1.0, 2.0, 4.0, 6.0):
            ball = c[:, None, :] + k * R * unit_ball(rng, (len(c), SPAWN))
            add(f"spread_ball_{k:g}R", chamfer(ball.reshape(-1, 3), f))
            along = cv / np.maximum(np.linalg.norm(cv, axis=1, keepdims=True), 1e-12)
            s = np.linspace(-1.0, 1.0, SPAWN)[None, :, None]
            add(f"spread_velocity_{k:g}R", chamfer((c[:, None, :] + k * R * s * along[:, None, :]).reshape(-1, 3), f))
        for k in (1.0, 2.0, 3.0):
            add(f"spread_upsampled_{k:g}R", chamfer(u + k * R * unit_ball(rng, (len(u),)), f))
        g = scene_gravity(coarse.scene)
        for frames in (-2, -1, 1, 2):
            t = frames / coarse.fps
            add(f"spread_shift_{frames:+d}_frames", chamfer(c + cv * t + 0.5 * g * t * t, f))
        mid = 0.5 * (coarse.meta["domain"]["min"][0] + coarse.meta["domain"]["max"][0])
        for s_x in (0.8, 1.2, 1.4):
            shifted = c.copy()
            shifted[:, 0] = np.clip(mid + s_x * (c[:, 0] - mid), coarse.meta["domain"]["min"][0],
                                    coarse.meta["domain"]["max"][0])
            add(f"spread_x_scale_{s_x:g}", chamfer(shifted, f))
        for theta in (-0.5, 0.0):
            seeds = ballistic & ~splash & (phi > theta * R)
            extra = (x[seeds][:, None, :] + R * unit_ball(rng, (int(seeds.sum()), SPAWN))).reshape(-1, 3)
            add(f"emission_phi_{theta:g}R", chamfer(np.concatenate([u, extra]), f))
            add(f"emission_phi_{theta:g}R_volume", float(seeds.sum() * (2 * R) ** 3))
        # Ihmsen-style seeds: surface particles moving away from the bulk faster than s
        surface = ~splash & (phi > -0.5 * R)
        xs, vs = x[surface], v[surface]
        normal = outward_normal(BulkField(x, bulk.astype(np.int32), R, lo, hi, "cpu"), xs, 0.5 * R)
        away = (vs * normal).sum(axis=1)
        for speed in (1.0, 2.0, 3.0):
            m = away > speed
            extra = ((xs[m] + R * normal[m])[:, None, :] + R * unit_ball(rng, (int(m.sum()), SPAWN))).reshape(-1, 3)
            add(f"emission_away_{speed:g}_m_s", chamfer(np.concatenate([u, extra]), f))
            add(f"emission_away_{speed:g}_m_s_volume", float(m.sum() * (2 * R) ** 3))
    mean = {k: float(np.mean(a)) for k, a in acc.items()}
    base = mean["input"]
    reductions = {k: 1.0 - v / base for k, v in mean.items()
                  if not k.startswith(("region", "floor")) and not k.endswith("volume")}
    fine_vol = float(sum(fine_sets[r["frame"]].volume for r in rows))
    up_vol = float(sum(up_sets[r["frame"]].volume for r in rows))
    emission_volume = {k: (up_vol + float(np.sum(acc[k]))) / fine_vol - 1.0 for k in acc if k.endswith("volume")}
    times = np.array([r["time"] for r in rows])
    phases = {}
    spans = {"throw": times < 0.3, "sheet": (times >= 0.3) & (times < 0.95), "fall_back": times >= 0.95}
    for name, sel in spans.items():
        phases[name] = {"frames": int(sel.sum()),
                        "input_share": float(np.array(acc["input"])[sel].sum() / np.sum(acc["input"])),
                        "input_mean": float(np.array(acc["input"])[sel].mean()),
                        "upsampled_mean": float(np.array(acc["upsampled"])[sel].mean()),
                        "picked": picked_summary([r["picked"] for r, s in zip(rows, sel, strict=True) if s])}
    cs = np.array(coarse_scale_rows)
    coarse_scale = {"frames": len(cs), "min_neighbours": scale.min_neighbours,
                    "chamfer_reduction": float(1.0 - cs[:, 1].mean() / cs[:, 0].mean()),
                    "volume_error_input": float(cs[:, 3].sum() / cs[:, 2].sum() - 1.0),
                    "volume_error_upsampled": float(cs[:, 4].sum() / cs[:, 2].sum() - 1.0)}
    regions = {k[len("region_"):]: float(np.mean(a)) for k, a in acc.items() if k.startswith("region")}
    return {"input_radius": R, "fine_radius": fine.particle_radius, "splash_frames": len(rows),
            "chamfer_input_mean": base, "chamfer_upsampled_mean": mean["upsampled"],
            "directions": {k: float(np.mean([r[k] for r in rows])) for k in hist},
            "fine_to_liquid_mean": float(np.mean([r["fine_to_liquid"] for r in rows])),
            "reductions": reductions,
            "oracle_reduction_at_most": {k.replace("floor", "oracle"): 1.0 - 0.5 * mean[k] / base
                                         for k in mean if k.startswith("floor")},
            "emission_volume_error": emission_volume, "upsampled_volume_error": up_vol / fine_vol - 1.0,
            "phases": phases, "regions": regions, "coarse_scale": coarse_scale,
            "classifier_search": classifier_search(coarse, coarse_sets, fine_sets),
            "histograms": {"bins_m": BINS.tolist(), **{k: (h / len(rows)).tolist() for k, h in hist.items()}},
            "frames": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path, help="folders of benchmarks/splash.py --keep")
    ap.add_argument("--result", default="splash_floor")
    args = ap.parse_args()
    pairs = {}
    for work in args.dirs:
        res = measure(work)
        pairs[f"r={res['fine_radius']:g}"] = res
        print(f"{work}: input {res['chamfer_input_mean']:.4f} m, upsampled {res['chamfer_upsampled_mean']:.4f} m")
        for k, v in res["reductions"].items():
            print(f"  {k:34s} {v:+.3f}")
    path = write_result(args.result, {"pairs": pairs})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
