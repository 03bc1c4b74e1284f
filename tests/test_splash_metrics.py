"""The splash benchmark's measures: the Chamfer distance and the splash sets of a Sequence."""

from __future__ import annotations

import numpy as np
import pytest

from embrun.metrics import chamfer, nearest_distances


def test_nearest_distances_match_a_direct_search():
    """Each point's distance to the nearest of the other set, as a direct search finds it
    (queries inside and outside the targets' box; float32 positions: to 1e-6 in a unit box)."""
    rng = np.random.default_rng(3)
    a, b = rng.random((5000, 3)) * 1.4 - 0.2, rng.random((211, 3))
    direct = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min(axis=1)
    np.testing.assert_allclose(nearest_distances(a, b), direct, rtol=0, atol=1e-6)


def test_chamfer_of_known_sets():
    """Zero for a set with itself, the shift for a set shifted by less than half its spacing,
    symmetric, and (d + 0) / 2 when one set adds points at distance d from the other's only one."""
    g = np.stack(np.meshgrid(*[np.arange(5) * 0.1] * 3, indexing="ij"), -1).reshape(-1, 3)
    assert chamfer(g, g) == 0.0
    assert chamfer(g, g + [0.03, 0.0, 0.0]) == pytest.approx(0.03, rel=1e-6)
    a, b = np.zeros((1, 3)), np.array([[0.0, 0.0, 0.0], [0.0, 0.2, 0.0]])
    assert chamfer(a, b) == chamfer(b, a) == pytest.approx(0.5 * (0.0 + 0.1), rel=1e-6)
    with pytest.raises(ValueError):
        chamfer(a, np.zeros((0, 3)))
