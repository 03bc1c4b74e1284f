"""The same kernels on CUDA as on the CPU (skipped on machines without a CUDA device)."""

import numpy as np
import pytest

from embrun.scene import scene_from_dict
from embrun.solver import make_solver

pytestmark = pytest.mark.cuda


def _tank(kind):
    return scene_from_dict({
        "domain": {"min": [0, 0, 0], "max": [0.1, 0.25, 0.1]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.1, 0.2, 0.1]}],
        "material": {"viscosity": 0.01},
        "solver": {"type": kind, "particle_radius": 0.005},
    }, check_geometry=False)


@pytest.mark.parametrize("kind", ["dfsph", "wcsph"])
def test_sph_cuda_matches_cpu(kind):
    cpu, gpu = make_solver(_tank(kind), "cpu"), make_solver(_tank(kind), "cuda:0")
    for _ in range(10):
        dt = cpu.max_stable_dt()
        cpu.step(dt)
        gpu.step(dt)
    a, b = cpu.state(), gpu.state()
    # float32 sums in another order: agree to well below a particle radius
    assert np.abs(a["position"] - b["position"]).max() < 0.01 * cpu.r
    assert np.abs(a["density"] - b["density"]).max() < 1.0


def test_neighbour_grid_cuda_matches_cpu():
    import warp as wp

    from embrun.neighbors import CellGrid

    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 1, (5000, 3)).astype(np.float32)
    orders = []
    for dev in ("cpu", "cuda:0"):
        g = CellGrid((0, 0, 0), (1, 1, 1), 0.05, len(pts), dev)
        g.build(wp.array(pts, dtype=wp.vec3, device=dev), len(pts))
        orders.append((g.order.numpy()[: len(pts)], g.cell_start.numpy(), g.cell_end.numpy()))
    for a, b in zip(orders[0], orders[1], strict=True):
        np.testing.assert_array_equal(a, b)
