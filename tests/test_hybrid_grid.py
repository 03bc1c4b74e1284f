"""The hybrid solver's coarse MAC grid (embrun.hybrid.coupling): a liquid at rest stays at rest
under gravity when the domain's length is no multiple of the coarse cell (the grid's last cells
then reach past the domain's walls: they must act as walls, not as air)."""

import numpy as np
import pytest

from embrun.hybrid.coupling import CoarseGrid


@pytest.mark.parametrize("extent", [0.96, 1.0, 1.05])
def test_hydrostatic_pool_stays_at_rest(extent):
    """A pool half the domain deep whose level set reads air past the walls (no particle is
    there), gravity for one step and the projection with its free surface: every face velocity
    in the liquid stays below 1e-6 of g dt (with those cells as air the pool drained sideways
    at about g dt)."""
    dt, g = 0.005, 9.81
    grid = CoarseGrid([0, 0, 0], [extent, 1.0, extent], 0.16)
    x = grid.centres().reshape(*grid.dims, 3)
    past = (x[..., 0] > extent) | (x[..., 2] > extent)
    grid.phi = np.where(past, grid.dx, x[..., 1] - 0.5)
    grid.add_gravity([0.0, -g, 0.0], dt)
    grid.project(dt, 0.0, 1e-10)
    liquid = (grid.phi < 0) & ~grid.solid
    for a in range(3):
        n = grid.dims[a]
        near = np.zeros(grid.u[a].shape, dtype=bool)
        inner = [slice(None)] * 3
        inner[a] = slice(1, n)
        near[tuple(inner)] = np.take(liquid, range(0, n - 1), axis=a) & np.take(liquid, range(1, n), axis=a)
        assert np.abs(grid.u[a][near]).max() < 1e-6 * g * dt


def test_cells_past_the_walls_are_solid():
    """Cells whose centre lies past the domain's walls are solid and take the level set of the
    last cell inside along their axis."""
    grid = CoarseGrid([0, 0, 0], [1.0, 0.96, 0.96], 0.16)
    assert grid.dims == (7, 6, 6)
    assert grid.solid[6].all() and not grid.solid[:6].any()
    phi = np.arange(np.prod(grid.dims), dtype=float).reshape(grid.dims)
    out = grid.extend_into_solid(phi)
    np.testing.assert_array_equal(out[6], phi[5])
    np.testing.assert_array_equal(out[:6], phi[:6])
