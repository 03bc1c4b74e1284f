"""The band maintenance's point queries (embrun.hybrid.queries): the nearest distance is the
float32 minimum over the whole set (the same bits as a brute-force NumPy minimum) for cells
of the reach and finer; with a stop it is exact wherever it is the stop or more and below the
stop elsewhere; the rest lattice's points near a set hold every lattice point within the
reach, and their level set from flat indices is the trilinear sample at their positions."""

import numpy as np
import pytest

from embrun.hybrid.coupling import CoarseGrid
from embrun.hybrid.queries import PointSet, RestLattice

LO, HI = np.zeros(3), np.array([0.5, 0.4, 0.3])


def _surface(rng, n):
    """A wavy sheet at y ~ 0.2 and a few loose points (a drop's spray)."""
    pts = rng.uniform(0.0, 1.0, size=(n, 3)) * HI
    pts[: 4 * n // 5, 1] = 0.2 + 0.01 * np.sin(20 * pts[: 4 * n // 5, 0])
    return pts


def _brute(q, pts, reach):
    """float32 min over the set of (dx^2 + dy^2) + dz^2, capped at reach^2, square-rooted."""
    q32, p32 = np.float32(q), np.float32(pts)
    d = q32[:, None, :] - p32[None, :, :]
    dd = (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]
    cap = np.float32(reach) * np.float32(reach)
    return np.sqrt(np.minimum(dd.min(axis=1), cap))


@pytest.mark.parametrize("cells", [1, 2, 3])
def test_nearest_is_the_exact_minimum(cells):
    rng = np.random.default_rng(7)
    reach = 0.07
    pts = _surface(rng, 300)
    q = rng.uniform(-0.02, 1.02, size=(2000, 3)) * HI
    ps = PointSet(pts, LO - reach, HI + reach, reach, "cpu", cell=reach / cells)
    exact = _brute(q, pts, reach)
    assert np.array_equal(ps.nearest(q), exact)
    assert np.array_equal(ps.nearest(q, 0.03), _brute(q, pts, 0.03))
    stop = 0.025
    early = ps.nearest(q, stop=stop)
    beyond = exact >= stop
    assert np.array_equal(early[beyond], exact[beyond])
    assert np.all(early[~beyond] < stop) and np.all(early[~beyond] >= exact[~beyond])
    assert (~beyond).sum() > 100  # the stop was exercised


def test_lattice_points_near_a_set_and_their_level_set():
    rng = np.random.default_rng(8)
    d, reach = 0.02, 0.07
    pts = _surface(rng, 300)
    lattice = RestLattice(LO, HI, d, "cpu")
    every = np.arange(int(np.prod(lattice.dims)))
    q = lattice.points(every)
    close = every[_brute(q, pts, reach) < reach]
    flat = lattice.near(pts, reach)
    assert np.all(np.diff(flat) > 0) and np.isin(close, flat).all()
    assert len(flat) < len(every)  # it does leave points out
    grid = CoarseGrid(LO, HI, 0.1)
    grid.phi = rng.normal(size=grid.dims)
    assert np.array_equal(lattice.sample(flat, grid.phi, grid.lo, grid.dx), grid.sample_phi(lattice.points(flat)))


def test_lattice_points_close_to_sets():
    """RestLattice.close marks exactly the lattice points closer than the radius to a point of
    any of the sets (float64 distances), and refuses a radius of the spacing or more."""
    rng = np.random.default_rng(9)
    d = 0.02
    lattice = RestLattice(LO, HI, d, "cpu")
    a, b = rng.uniform(0.0, 1.0, size=(150, 3)) * HI, rng.uniform(0.0, 1.0, size=(80, 3)) * HI
    sets = [PointSet(p, LO - 0.04, HI + 0.04, 0.04, "cpu") for p in (a, b)]
    q = lattice.points(np.arange(int(np.prod(lattice.dims))))
    both = np.float64(np.float32(np.concatenate([a, b])))
    dist = np.sqrt(((q[:, None, :] - both[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
    radius = 0.9 * d
    close = lattice.close(sets, radius)
    margin = np.abs(dist - radius) > 1e-9  # (points on the sphere: either way)
    assert np.array_equal(close[margin], (dist < radius)[margin]) and close.sum() > 100
    with pytest.raises(ValueError, match="spacing"):
        lattice.close(sets, d)
