"""How close a correspondence brings the LR particles to the HR liquid: the measures of one
LR frame, before and after its particles move by their target displacement.

- ``chamfer``: the symmetric Chamfer distance between the LR and the HR particles;
  ``to_hr``: the mean distance from each LR particle to the nearest HR one. Both have a
  sampling floor: HR particles lie between the sparse LR ones even where the two liquids
  agree exactly (the same box at both resolutions is already at a Chamfer of about 0.9 HR
  particle spacings), so only their excess over that floor can be removed;
- ``outside``: the mean distance of the LR particles outside the HR liquid (its SDF; 0
  inside), and ``outside_fraction``: the fraction of them outside it. No sampling floor;
- ``level``: the mean |phi_HR(x + d) - phi_LR(x)|, the level mismatch: a particle at some
  depth under the LR surface should land at that depth under the HR surface (what the flow
  matches; pulling every particle deep inside does not lower it);
- ``surface_chamfer``: the symmetric Chamfer distance between the two liquids' surfaces, the
  LR liquid being the one its (displaced) particles make at the LR radius, each surface
  sampled where its SDF crosses zero between the grid's cell centres. Both surfaces are
  sampled alike, so the same liquid at the two resolutions is near 0: no sampling floor.
"""

from __future__ import annotations

import numpy as np

from embrun.io.sequence import Sequence
from embrun.metrics import chamfer, nearest_distances
from embrun.upres.grid import CellGrid3, sample_field
from embrun.upres.sdf import distance_outside, liquid_sdf, surface_points

MEASURES = ("chamfer", "to_hr", "outside", "outside_fraction", "level", "surface_chamfer")


def pair_measures(lr: Sequence, hr: Sequence, grid: CellGrid3, position: np.ndarray, displacement: np.ndarray,
                  hr_position: np.ndarray) -> dict[str, float]:
    """``<measure>_before`` and ``<measure>_after`` (module notes) of LR particles at
    ``position`` moved by ``displacement``, against HR particles at ``hr_position``; the
    SDFs on ``grid`` (m)."""
    moved = position.astype(np.float64) + displacement
    phi_hr = liquid_sdf(hr_position, hr.particle_radius, grid, walls=hr.bounds)
    phi_lr = liquid_sdf(position, lr.particle_radius, grid, walls=lr.bounds)
    depth = sample_field(phi_lr, grid, position).astype(np.float64)
    hr_surface = surface_points(phi_hr, grid)
    out = {}
    for when, p in (("before", position), ("after", moved)):
        phi = phi_lr if when == "before" else liquid_sdf(moved, lr.particle_radius, grid, walls=lr.bounds)
        outside = distance_outside(p, phi_hr, grid)
        out |= {f"chamfer_{when}": chamfer(p, hr_position),
                f"to_hr_{when}": float(nearest_distances(p, hr_position).mean()),
                f"outside_{when}": float(outside.mean()),
                f"outside_fraction_{when}": float((outside > 0).mean()),
                f"level_{when}": float(np.abs(sample_field(phi_hr, grid, p) - depth).mean()),
                f"surface_chamfer_{when}": chamfer(surface_points(phi, grid), hr_surface)}
    return out


def mean_measures(rows: list[dict[str, float]]) -> dict[str, dict[str, float | None]]:
    """Per measure: its mean over ``rows`` before and after, and the reduction (1 - after /
    before; None when before is 0)."""
    result = {}
    for m in MEASURES:
        before = float(np.mean([r[f"{m}_before"] for r in rows]))
        after = float(np.mean([r[f"{m}_after"] for r in rows]))
        result[m] = {"before": before, "after": after, "reduction": 1 - after / before if before > 0 else None}
    return result
