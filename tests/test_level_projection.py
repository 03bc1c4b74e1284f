"""The projection of displaced particles onto their level of the other liquid
(embrun.upres.level_projection), on a ball A whose particles are given no displacement and a
ball B a little larger: the exact answer moves each particle outwards by the growth."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_sequences import ball_lattice

from embrun.errors import SceneError
from embrun.upres.grid import CellGrid3, sample_field
from embrun.upres.level_projection import ProjectionParams, project_levels

SPACING = 0.02
CENTRE = np.array([0.5, 0.5, 0.5])
R_A = 0.2
GROWTH = 0.01  # B's radius minus A's: half a flow cell


@pytest.fixture(scope="module")
def case():
    grid = CellGrid3((0.0, 0.0, 0.0), 0.01, (100, 100, 100))
    phi_b = (np.linalg.norm(grid.centres() - CENTRE, axis=-1) - (R_A + GROWTH)).astype(np.float32)
    x = ball_lattice(CENTRE, R_A - 0.5 * SPACING, SPACING)
    depth = (np.linalg.norm(x - CENTRE, axis=1) - R_A).astype(np.float32)
    return grid, phi_b, x, depth


def residual(grid, phi_b, x, d, depth):
    return np.abs(sample_field(phi_b, grid, x + d).astype(np.float64) - depth)


def test_surface_particles_land_on_their_level(case):
    """Without the neighbour blend, each particle within one spacing of A's surface ends as
    close to its level of B as its weighted Newton steps allow: the residual is at most
    (1 - w)^3 of the growth (w = 1 - |depth| / band, at least 1/2 there; exact steps on a
    sphere's SDF) plus a hundredth of it for the trilinear SDF; the particles deeper than the
    band are not moved; every correction is within its cap and points outwards."""
    grid, phi_b, x, depth = case
    params = ProjectionParams(blend=0.0)
    d = project_levels(x, np.zeros_like(x), depth, phi_b, grid, SPACING, 0.02, params)
    near = np.abs(depth) < SPACING
    deep = np.abs(depth) > 1.001 * params.band * SPACING
    assert near.sum() > 100 and deep.sum() > 100
    r = residual(grid, phi_b, x, d, depth)
    print(f"residual near the surface: mean {r[near].mean():.2e} max {r[near].max():.2e} m")
    w = 1 - np.abs(depth[near]) / (params.band * SPACING)
    assert np.all(r[near] <= (1 - w) ** params.steps * GROWTH + 0.01 * GROWTH)
    assert np.all(d[deep] == 0)
    assert np.linalg.norm(d, axis=1).max() <= params.reach * 0.02 * (1 + 1e-5)
    radial = np.einsum("ij,ij->i", d[near], (x[near] - CENTRE) / np.linalg.norm(x[near] - CENTRE, axis=1)[:, None])
    assert np.all(radial > 0)


def test_neighbour_blend_keeps_neighbours_alike(case):
    """With the default blend the surface particles still reach most of the way (mean residual
    under a quarter of the growth) while no two neighbours' corrections differ by more than
    they do without it."""
    grid, phi_b, x, depth = case
    free = project_levels(x, np.zeros_like(x), depth, phi_b, grid, SPACING, 0.02, ProjectionParams(blend=0.0))
    blended = project_levels(x, np.zeros_like(x), depth, phi_b, grid, SPACING, 0.02, ProjectionParams())
    near = np.abs(depth) < SPACING
    assert residual(grid, phi_b, x, blended, depth)[near].mean() < 0.25 * GROWTH
    dist = np.linalg.norm(x[:, None] - x[None], axis=-1)
    a, b = np.nonzero((dist > 0) & (dist < 1.5 * SPACING))

    def spread(d):
        return np.linalg.norm(d[a] - d[b], axis=1).max()

    print(f"largest neighbour difference: free {spread(free):.2e}, blended {spread(blended):.2e} m")
    assert spread(blended) < spread(free)


def test_zero_steps_keep_the_flow_and_bad_params_refused(case):
    """steps = 0 returns the displacement as given; out-of-range parameters raise SceneError
    naming them."""
    grid, phi_b, x, depth = case
    d0 = np.full_like(x, 0.003)
    assert np.array_equal(project_levels(x, d0, depth, phi_b, grid, SPACING, 0.02, ProjectionParams(steps=0)),
                          d0.astype(np.float32))
    for bad, name in ((ProjectionParams(blend=1.5), "blend"), (ProjectionParams(steps=-1), "steps"),
                      (ProjectionParams(band=float("nan")), "band"), (ProjectionParams(refine=0), "refine")):
        with pytest.raises(SceneError, match=name):
            bad.check()
