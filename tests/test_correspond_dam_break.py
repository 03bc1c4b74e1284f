"""The correspondence on a real paired dam break (issue 18): the same scene run at an LR radius
2r and an HR radius r, the LR particles displaced by their target displacement.

The issue's figure, "LR particles displaced by the correspondence lie closer to the HR liquid
(Chamfer at least 40 % lower)": the particles' own Chamfer has a sampling floor that no
displacement removes (the same box at both resolutions is already at about 0.9 HR spacings:
the LR lattice sits half an HR spacing off the HR one along every axis; even LR-count points
placed on HR particles, chosen knowing them, are only 38-44 % below the LR particles' own
Chamfer: benchmarks/correspondence_floor.py), so it is reported and only must not grow. The
figure is asserted on the Chamfer distance between the two liquids' surfaces
(`embrun.upres.measures`, ``surface_chamfer``), which has no such floor: at least 40 % lower
(measured 47.8 % on this pair, 43.2 % with the flow's displacement alone, before the
projection onto the levels; benchmarks/correspondence.py's pairs in its results).
"""

from pathlib import Path

import numpy as np
import pytest

from embrun.io.sequence import read_sequence
from embrun.scene import load_scene
from embrun.simulation import simulate
from embrun.upres import correspond
from embrun.upres.correspondence import PairParams
from embrun.upres.grid import common_grid
from embrun.upres.level_projection import ProjectionParams
from embrun.upres.measures import mean_measures, pair_measures

ROOT = Path(__file__).resolve().parents[1]
R = 0.0125  # HR radius; LR 2R: 250 and 2,000 particles


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    root = tmp_path_factory.mktemp("dam_pair")
    for name, r in (("lr", 2 * R), ("hr", R)):
        scene = load_scene(ROOT / "scenes" / "dam_break.json",
                           overrides=[f"solver.particle_radius={r}", "output.end_time=1.0", "output.fps=20"])
        simulate(scene, root / name, progress=False)
    lr, hr = read_sequence(root / "lr"), read_sequence(root / "hr")
    flow_only = correspond(lr, hr, root / "flow", PairParams(cells=48, project=ProjectionParams(steps=0)))
    return lr, hr, correspond(lr, hr, root / "corr", PairParams(cells=48)), flow_only


def test_displaced_lr_liquid_is_closer_to_the_hr_liquid(pair):
    """Over the 21 frames of 1 s, the displaced LR particles' liquid surface is at least 40 %
    closer (Chamfer between the surfaces) to the HR liquid's than the LR liquid's own (the
    issue's figure, module notes), the particles lie outside the HR liquid 40 % less, the
    particles' Chamfer does not grow, and the surfaces are closer than with the flow's
    displacement alone (the projection onto the levels off)."""
    lr, hr, out, flow_only = pair
    pairs = out.derived_from["params"]["paired_frames"]
    grid = common_grid(lr, hr, 64)

    def measures(seq):
        return mean_measures([pair_measures(lr, hr, grid, seq[i].position, seq[i]["target_displacement"],
                                            hr[pairs[i]].position) for i in range(len(seq))])

    m, flow = measures(out), measures(flow_only)
    print({k: (round(v["before"], 4), round(v["after"], 4)) for k, v in m.items()})
    print(f"surface Chamfer {100 * m['surface_chamfer']['reduction']:.1f} % lower "
          f"(the flow alone {100 * flow['surface_chamfer']['reduction']:.1f} %)")
    assert len(out) == 21
    assert m["surface_chamfer"]["reduction"] >= 0.40
    assert m["outside"]["reduction"] >= 0.40
    assert m["chamfer"]["after"] <= m["chamfer"]["before"]
    # the projection onto the levels earns its place: closer than the flow's displacement alone
    assert m["surface_chamfer"]["after"] < flow["surface_chamfer"]["after"]


def test_displacement_is_smooth_between_neighbours(pair):
    """Neighbouring LR particles (closer than 1.5 spacings) are displaced alike while the
    displacement itself reaches several spacings where the runs part. The flow's displacement
    (the projection off) differs between neighbours by under 0.3 spacings on average in every
    frame and by under two at most; the projection onto the levels adds a correction whose
    neighbour differences stay under one spacing, and the whole displacement keeps the
    average under 0.3 spacings in every frame (measured: displacements up to 7.9 spacings; worst
    frame mean 0.255 for the flow, 0.283 with the projection; max 1.85 for the flow, 0.80 for
    the correction, 2.02 for both)."""
    lr, _, out, flow_only = pair
    spacing = 2 * lr.particle_radius
    largest, means, flow_means, flow_worst, corr_worst, worst = 0.0, [], [], 0.0, 0.0, 0.0
    for i in range(len(out)):
        x = out[i].position.astype(np.float64)
        d = out[i]["target_displacement"].astype(np.float64)
        u = flow_only[i]["target_displacement"].astype(np.float64)
        dist = np.linalg.norm(x[:, None] - x[None], axis=-1)
        a, b = np.nonzero((dist > 0) & (dist < 1.5 * spacing))

        def diff(f):
            return np.linalg.norm(f[a] - f[b], axis=-1) / spacing  # noqa: B023

        largest = max(largest, float(np.linalg.norm(d, axis=1).max()) / spacing)
        means.append(float(diff(d).mean()))
        flow_means.append(float(diff(u).mean()))
        flow_worst = max(flow_worst, float(diff(u).max()))
        corr_worst = max(corr_worst, float(diff(d - u).max()))
        worst = max(worst, float(diff(d).max()))
    print(f"largest displacement {largest:.2f} spacings; neighbour differences: worst frame mean "
          f"{max(means):.3f} (flow alone {max(flow_means):.3f}), max {worst:.3f} (flow alone {flow_worst:.3f}, "
          f"the projection's correction {corr_worst:.3f}) spacings")
    assert largest > 4.0  # the runs part: there is something to be smooth about
    assert max(flow_means) < 0.3 and flow_worst < 2.0
    assert corr_worst < 1.0
    assert max(means) < 0.3
