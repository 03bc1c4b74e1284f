"""FLIP's steps over state they are given (embrun.grid.steps): composed by hand on a grid
and scratch made outside the solver they give the solver's step bitwise, and the projection
step makes a grid given directly divergence-free."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from embrun import backend
from embrun.grid import advect, transfer
from embrun.grid.active import Band, FluidNodes
from embrun.grid.density import DensityCorrection
from embrun.grid.extrapolate import Extrapolator
from embrun.grid.flip import P2G_LAYERS, grid_layout
from embrun.grid.mac import FLUID, SOLID, MACGrid
from embrun.grid.pressure import PressureSolver
from embrun.grid.solids import Solids
from embrun.grid.steps import SolidBoundary, rasterize
from embrun.neighbors import CellGrid
from embrun.scene import scene_from_dict
from embrun.solver import make_solver

#: a small dam break with an obstacle in the surge's way (6 cells per column width)
DAM = {
    "domain": {"min": [0, 0, 0], "max": [0.4, 0.25, 0.1]},
    "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.1, 0.2, 0.1]}],
    "obstacles": [{"shape": "box", "min": [0.25, 0.0, 0.0], "max": [0.3, 0.05, 0.1]}],
    "solver": {"type": "flip", "cell_size": 0.1 / 6},
}


class _HandState:
    """The grid-side state and scratch of a FLIP step, made here from the scene (not taken
    from a solver), for the steps to run on with a solver's particles."""

    def __init__(self, scene, particles, capacity: int) -> None:
        cfg, dev = scene.solver, "cpu"
        h, dims = grid_layout(scene)
        self.grid = MACGrid(scene.domain.min, h, dims, scene.domain.walls, dev)
        self.solids = Solids(scene, self.grid)
        origin = np.asarray(self.grid.origin)
        self.cells = CellGrid(origin, origin + (np.asarray(dims) - 0.5) * h, h, capacity, dev)
        self.band = Band(self.grid, int(math.ceil(cfg.cfl)) + 2)
        self.fluid_nodes = FluidNodes(self.grid)
        self.p2g = transfer.ParticleToGrid(self.grid)
        self.extrapolator = Extrapolator(self.grid, int(math.ceil(cfg.cfl)) + 1)
        self.pressure = PressureSolver(self.grid, cfg.preconditioner, cfg.pressure_tolerance, cfg.max_cg_iterations)
        self.density = DensityCorrection(self.grid)
        self.solid_boundary = SolidBoundary()
        self.particles = particles
        self.spacing = h / cfg.particles_per_cell ** (1.0 / 3.0)
        self.margin = 0.25 * self.spacing
        self.lo = wp.vec3(*np.asarray(scene.domain.min, dtype=np.float32))
        self.hi = wp.vec3(*np.asarray(scene.domain.max, dtype=np.float32))
        self.time, self.prev_dt, self.steps = 0.0, 0.0, 0

    def step(self, scene, reseeder, dt: float) -> dict:
        """One FLIP step as the named steps, in the order of embrun.grid.steps' notes."""
        p, g, cells, cfg = self.particles, self.grid, self.cells, scene.solver
        self.solids.update(self.time)
        band, wet = rasterize(p, g, cells, self.band, self.fluid_nodes, self.p2g, self.extrapolator, False,
                              self.spacing)
        self.extrapolator.run(g, wet, from_flags=False, layers=P2G_LAYERS)
        g.save_old()
        self.pressure.build(g)
        density_it = self.density.solve(g, cells, self.pressure, cfg.particles_per_cell)
        removed, added = reseeder.run(p, cells, g, band, self.margin, False, self.steps + 1)
        g.apply_forces(scene.gravity, dt, float(scene.material.boundary_viscosity), wet)
        warm = dt / self.prev_dt if self.prev_dt > 0.0 else None
        iterations, _ = self.pressure.project(g, wet, warm, build=False)
        self.extrapolator.run(g, band, valid_nodes=wet)
        self.solid_boundary.enforce(g, self.solids, band)
        shift, max_shift = self.density.shift(g, self.pressure, wet, density_it)
        self.solids.update(self.time + dt)
        advect.transfer_and_advect_particles(p, g, transfer.MODE_BLEND, float(cfg.flip_ratio), shift, max_shift,
                                             self.solids.any, dt, self.margin, self.lo, self.hi)
        self.time, self.prev_dt, self.steps = self.time + dt, float(dt), self.steps + 1
        return {"pressure_iterations": iterations, "density_iterations": density_it, "added": added,
                "removed": removed}


def test_steps_composed_by_hand_give_the_solvers_step_bitwise():
    """Six steps of the small dam break (obstacle, density correction, reseeding, warm
    starts): the steps run on a grid, lists and scratch made outside the solver, with a
    second solver's particles, give the particles (positions, velocities, ids, count), the
    grid velocity and the warm-start pressure of the solver's own step, bitwise."""
    backend.init()
    scene = scene_from_dict(DAM, check_geometry=False)
    ref = make_solver(scene, "cpu")
    other = make_solver(scene, "cpu")  # only its particles (and their reseeding buffers) are used
    hand = _HandState(scene, other.particles, other.particles.capacity)
    assert hand.grid is not ref.grid and hand.grid.dims == ref.grid.dims
    assert ref.mode == transfer.MODE_BLEND
    for _ in range(6):
        dt = ref.max_stable_dt()
        ref.step(dt)
        stats = hand.step(scene, other.reseeder, dt)
        assert stats["pressure_iterations"] == ref.step_stats["pressure_iterations"]
        assert stats["density_iterations"] == ref.step_stats["density_iterations"]
        a, b = ref.particles.host(), hand.particles.host()
        assert len(a["x"]) == len(b["x"])
        for key in ("x", "v", "id"):
            np.testing.assert_array_equal(b[key], a[key])
        for k in range(3):
            np.testing.assert_array_equal(hand.grid.vel[k].numpy(), ref.grid.vel[k].numpy())
        np.testing.assert_array_equal(hand.pressure.previous.numpy(), ref.pressure.previous.numpy())
    # the run exercised the density correction and the obstacle's push-out
    assert ref.step_stats["density_iterations"] > 0
    assert (ref.grid.flags.numpy() == SOLID).any()


def _blob_grid(n: int, seed: int) -> MACGrid:
    """A walled n^3 grid holding a liquid ball (flags and level set) with random face velocities."""
    g = MACGrid((0.0, 0.0, 0.0), 1.0 / n, (n, n, n), True, "cpu")
    c = (np.arange(n) + 0.5) / n
    z, y, x = np.meshgrid(c, c, c, indexing="ij")  # flat index x fastest
    phi = (np.sqrt((x - 0.5) ** 2 + (y - 0.4) ** 2 + (z - 0.5) ** 2) - 0.3).astype(np.float32)
    g.phi.assign(phi.ravel())
    g.flags.assign(np.where(phi < 0, FLUID, 0).astype(np.int32).ravel())
    rng = np.random.default_rng(seed)
    for a in range(3):
        g.vel[a].assign(rng.standard_normal(g.face_counts[a]).astype(np.float32))
    return g


def test_projection_step_on_grids_given_directly():
    """Forces and the projection, over the fluid nodes, on two grids of one layout with one
    PressureSolver (scratch, not state): each grid's liquid ends divergence-free to the
    solver's tolerance (the divergence norm falls by the relative residual, b = -h^2 div u),
    the faces away from the liquid keep their velocity, and a grid of another layout is
    refused."""
    backend.init()
    n, tol = 16, 1e-5
    grids = [_blob_grid(n, seed) for seed in (1, 2)]
    ps = PressureSolver(grids[0], "multigrid", tol, 200)
    div = wp.zeros(grids[0].num_cells, dtype=float, device="cpu")
    for g in grids:
        fluid = g.flags.numpy() == FLUID
        wet = FluidNodes(g).build(g.all_nodes)
        assert 0 < wet.count < g.num_nodes
        before = [g.vel[a].numpy().copy() for a in range(3)]
        g.apply_forces((0.0, -9.81, 0.0), 1e-3, 0.0, wet)
        g.divergence(div)
        d0 = np.linalg.norm(div.numpy()[fluid])
        iterations, residual = ps.project(g, wet)
        g.divergence(div)
        d1 = np.linalg.norm(div.numpy()[fluid])
        assert 0 < iterations < 200 and residual <= tol
        assert d1 <= 1.05 * tol * d0, (d1, d0)
        touched = np.zeros(g.num_nodes, dtype=bool)
        touched[wet.indices.numpy()[: wet.count]] = True
        nx, ny, nz = g.node_dims
        for a in range(3):
            d = [n, n, n]
            d[a] += 1
            far = ~touched.reshape(nz, ny, nx)[: d[2], : d[1], : d[0]].ravel()
            np.testing.assert_array_equal(g.vel[a].numpy()[far], before[a][far])
    with pytest.raises(ValueError, match="PressureSolver was made for a grid of"):
        ps.project(MACGrid((0.0, 0.0, 0.0), 1.0 / n, (n, n, n + 1), True, "cpu"))
