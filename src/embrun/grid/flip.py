"""FLIP / PIC / APIC liquid on a MAC grid (Bridson, "Fluid Simulation for Computer
Graphics"; Zhu & Bridson 2005; Jiang et al. 2015), registered as solver "flip".

One step (Algorithm 2 of the thesis, completed):
  1. the solids at the step's time (moving obstacles, :mod:`embrun.grid.solids`), bin
     particles by cell (row order), the liquid's band of grid nodes
  2. P2G and the liquid level set in one scatter from the particles (no atomics: blocks
     of cells in 8 colours, :mod:`embrun.grid.transfer`), mark cells fluid/air/solid,
     extrapolate the weighted faces, keep u_old
  3. density correction: solve A Phi = h^2 (n / n0 - 1) (n particles in a cell, n0 the
     seeding count; only the over-full share at the free surface) with the pressure
     operator; -grad Phi is a particle shift that takes over-full cells back to n0
     (:mod:`embrun.grid.density`)
  4. density control (reseed empty interior cells / remove beyond 2 n0)
  5. gravity, solid faces: the solid's normal velocity (0 for static solids), no-slip friction with
     material.boundary_viscosity > 0; pressure projection (ghost fluid, MGPCG, warm start)
  6. velocity extrapolation, solid faces again
  7. G2P (PIC/FLIP blend or APIC) and, in the same pass, RK2 advection with CFL sub-steps
     plus the density shift, out of the solids where they are at the step's end
The time step (max_stable_dt): cfl cells per step of the largest liquid face velocity
after the last projection (mantaflow's adaptTimestep on the MAC grid's max velocity;
before the first step the fastest particle's), at most PARTICLE_CELLS cells per step
of the fastest particle, which advection sub-steps, and cfl cells of a moving obstacle.
All grid kernels run over the band (nodes within a few cells of a particle) or over the
fluid cells, not the whole grid (:mod:`embrun.grid.active`).
Every grid quantity is rebuilt from the particles each step, so the particle arrays
(with the id counter and step count) are the whole state, but for the last pressure and
time step, the warm start of the next pressure solve (also in the checkpoint).
Each numbered part is a step over state it is given (:mod:`embrun.grid.steps`): the solver
holds the state and the steps' scratch, and :meth:`FLIPLiquid.step` calls them in order.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from embrun import particles as particle_set
from embrun.errors import SceneError, SolverError
from embrun.grid import active, levelset, mac, pressure, reduce, reseed, transfer
from embrun.grid import advect as advect_mod
from embrun.grid import extrapolate as extrap_mod
from embrun.grid.active import Band, FluidNodes
from embrun.grid.config import FLIPSolver as FLIPConfig
from embrun.grid.density import DensityCorrection
from embrun.grid.extrapolate import Extrapolator
from embrun.grid.mac import MACGrid
from embrun.grid.particles import bytes_per_particle, flip_particles
from embrun.grid.pressure import PressureSolver
from embrun.grid.reduce import Reducer
from embrun.grid.reseed import Reseeder
from embrun.grid.solids import Solids
from embrun.grid.steps import SolidBoundary, rasterize
from embrun.memory import available_memory
from embrun.neighbors import CellGrid
from embrun.scene import Scene
from embrun.solver import Solver

#: fewest cells along the longest domain axis
MIN_CELLS = 8
#: most cells along one axis (far more than any memory holds: refused before the memory estimate)
MAX_CELLS = 2**20
#: refuse runs whose estimated memory exceeds this share of the device's memory
MEMORY_SHARE = 0.75
#: particle slots per seeded particle (room for reseeding)
CAPACITY_FACTOR = 1.5
#: extrapolation layers right after P2G, on the faces next to fluid cells only: they fill
#: the faces of fluid cells that got no particle weight (those within two faces of a
#: weighted one); the extrapolation after the projection reaches as far as advection samples
P2G_LAYERS = 2
#: the time step: cfl cells per step of the grid's fastest liquid face after the last
#: projection (as mantaflow), and at most this many cells per step of the fastest particle,
#: half the blow-up distance (a FLIP spray particle may be faster than the grid; advection
#: sub-steps it): fewer steps per frame than a bound of cfl cells on the particles too
PARTICLE_CELLS = 2.5


def grid_layout(scene: Scene) -> tuple[float, tuple[int, int, int]]:
    """Cell size and cells per axis of a FLIP scene (refuses grids that are too small)."""
    cfg = scene.solver
    lo, hi = np.asarray(scene.domain.min, dtype=np.float64), np.asarray(scene.domain.max, dtype=np.float64)
    extent = hi - lo
    field = "solver.cell_size" if cfg.cell_size is not None else "solver.resolution"
    h = cfg.cell_size_in(scene.domain)
    if not h > 0.0:
        raise SceneError(f"{field}: the cell size must be positive (got {h})")
    if float(np.max(extent / h)) > MAX_CELLS:
        raise SceneError(
            f"{field}: a cell size of {h:.3g} m gives {float(np.max(extent / h)):.3g} cells along the longest "
            f"domain axis; at most {MAX_CELLS} are possible (use a larger cell_size or a smaller resolution)"
        )
    dims = tuple(int(max(1, math.ceil(e / h - 1e-6))) for e in extent)
    if max(dims) < MIN_CELLS:
        raise SceneError(
            f"{field}: the grid has {dims[0]}x{dims[1]}x{dims[2]} cells; at least {MIN_CELLS} cells "
            "along the longest domain axis are needed (use a smaller cell_size or a larger resolution)"
        )
    return h, dims


def _fluid_box_volume(scene: Scene) -> float:
    """Sum of the fluid volumes' bounding boxes clipped to the domain (an upper bound)."""
    from embrun.geometry.sampling import shape_bounds

    lo, hi = np.asarray(scene.domain.min), np.asarray(scene.domain.max)
    total = 0.0
    for f in scene.fluids:
        flo, fhi = (np.asarray(b, dtype=np.float64) for b in shape_bounds(f))
        total += float(np.prod(np.clip(np.minimum(fhi, hi) - np.maximum(flo, lo), 0.0, None)))
    return total


def estimate_bytes(num_cells: int, capacity: int, apic: bool = True) -> int:
    """Device bytes of a FLIP run (an upper bound; ``apic``: with the affine matrices carried)."""
    return num_cells * MACGrid.bytes_per_cell() + capacity * bytes_per_particle(apic)


class FLIPLiquid(Solver):
    def __init__(self, scene: Scene, device: str, timer=None) -> None:
        super().__init__(scene, device, timer)
        cfg = scene.solver
        if not isinstance(cfg, FLIPConfig):
            raise SceneError(f"solver.type: the flip solver needs a FLIP solver section, got '{cfg.type}'")
        self.cfg = cfg
        apic = cfg.transfer == "apic"
        h, dims = grid_layout(scene)
        if cfg.cfl > max(dims):  # the band and the extrapolation reach ceil(cfl) cells: no further than the grid
            raise SceneError(f"solver.cfl: {cfg.cfl:.3g} lets a particle cross more than the grid's {max(dims)} "
                             "cells in one step; give at most that (about 1 to 5)")
        self.h = h
        self.spacing = cfg.particle_spacing(scene.domain)
        num_cells = dims[0] * dims[1] * dims[2]
        # a first bound from the fluids' bounding boxes, before any sampling work
        bound = int(CAPACITY_FACTOR * _fluid_box_volume(scene) / self.spacing**3) + 1024
        self._check_memory(num_cells, bound, apic, upper_bound=True)

        from embrun.geometry.sampling import sample_fluids

        x0, v0 = sample_fluids(scene, self.spacing, jitter=0.0, seed=0)
        if len(x0) == 0:
            raise SolverError("the scene's fluid volumes produce no FLIP particles (all inside solids?)")
        rng = np.random.default_rng(0)
        x0 = x0 + rng.uniform(-0.25, 0.25, x0.shape).astype(np.float32) * np.float32(self.spacing)
        self.margin = 0.25 * self.spacing
        lo = np.asarray(scene.domain.min, dtype=np.float32)
        hi = np.asarray(scene.domain.max, dtype=np.float32)
        x0 = np.clip(x0, lo + self.margin, hi - self.margin).astype(np.float32)
        capacity = int(CAPACITY_FACTOR * len(x0)) + 1024
        self._check_memory(num_cells, capacity, apic, upper_bound=False)

        for module in (active, mac, pressure, reduce, levelset, transfer, extrap_mod, advect_mod, reseed,
                       particle_set):
            wp.load_module(module, device=device)
        self.grid = MACGrid(scene.domain.min, h, dims, scene.domain.walls, device)
        #: static and moving solids (solid_phi and solid_vel of the grid at self.time)
        self.solids = Solids(scene, self.grid)
        self.particles = flip_particles(capacity, device, apic, 0.5 * self.spacing)
        self.particles.load(x0, v0)
        origin = np.asarray(self.grid.origin)
        self.cells = CellGrid(origin, origin + (np.asarray(dims) - 0.5) * h, h, capacity, device)
        assert self.cells.dims == dims
        # create the generic reorder kernel's overloads in one (unsplit) launch: concurrent
        # first launches of a generic kernel from the split launch's threads race in Warp
        self.cells.build(self.particles.x, 1)
        self.cells.reorder(self.particles.x, self.particles.v, self.particles.c, self.particles.id)
        self.pressure = PressureSolver(self.grid, cfg.preconditioner, cfg.pressure_tolerance, cfg.max_cg_iterations)
        #: the density correction's potential Phi and shift (see the module notes)
        self.density = DensityCorrection(self.grid)
        # a particle moves at most cfl cells in a step and samples the faces of its trilinear
        # stencil: ceil(cfl) + 1 layers beyond the faces next to the liquid cover them (the
        # dam-break tests give bitwise the same results with one layer more, not with one less)
        self.extrapolator = Extrapolator(self.grid, int(math.ceil(cfg.cfl)) + 1)
        # the band holds every face P2G weights (1 cell from a particle's cell), the
        # projection sets (2) and advection samples (a particle moves at most cfl cells, plus
        # the trilinear stencil); the extrapolation is cut off at its edge
        self.band = Band(self.grid, int(math.ceil(cfg.cfl)) + 2)
        self.fluid_nodes = FluidNodes(self.grid)
        #: free slip after the extrapolation (static solids: their nodes, listed at the first step)
        self.solid_boundary = SolidBoundary()
        self.p2g = transfer.ParticleToGrid(self.grid)
        #: no-slip friction on solid walls (scene material.boundary_viscosity, m^2/s)
        self.wall_viscosity = float(scene.material.boundary_viscosity)
        ppc = cfg.particles_per_cell
        # refill only empty interior cells: a higher minimum adds particles to cells that are
        # merely sparse and inflates the liquid
        self.reseeder = Reseeder(capacity, self.grid, 1, 2 * ppc)
        self.reducer = Reducer(capacity, 2, device)
        #: the largest particle speed after step ``_speed_step`` (-1: not measured yet)
        self._speed_step, self._speed = -1, 0.0
        #: the largest liquid face speed, over the fluid nodes (see :meth:`grid_speed`)
        self.grid_reducer = Reducer(self.grid.num_nodes, 1, device)
        self._grid_speed: float | None = None
        self._grid_speed_pending = False
        self.lo = wp.vec3(*lo)
        self.hi = wp.vec3(*hi)
        self.mode = transfer.MODE_APIC if cfg.transfer == "apic" else transfer.MODE_BLEND
        self.flip_ratio = {"pic": 0.0, "flip": 1.0}.get(cfg.transfer, float(cfg.flip_ratio))
        self.steps = 0
        #: simulated time (s): where the moving obstacles are
        self.time = 0.0
        #: the last step's dt (0: none yet); with the last pressure, the CG warm start
        self.prev_dt = 0.0
        self.rest_density = float(scene.material.rest_density)

    def _check_memory(self, num_cells: int, capacity: int, apic: bool, upper_bound: bool) -> None:
        need = estimate_bytes(num_cells, capacity, apic)
        avail = available_memory(self.device)
        if need > MEMORY_SHARE * avail:
            field = "solver.cell_size" if self.cfg.cell_size is not None else "solver.resolution"
            what = "up to " if upper_bound else ""
            raise SceneError(
                f"{field}: the FLIP grid of {num_cells} cells with {what}{capacity} particles needs about "
                f"{need / 2**30:.1f} GiB, more than {int(MEMORY_SHARE * 100)} % of the "
                f"{avail / 2**30:.1f} GiB of '{self.device}'; use a coarser grid"
            )

    # -- Solver interface --------------------------------------------------------
    @property
    def blowup_distance(self) -> float:
        return 5.0 * self.h

    def num_particles(self) -> int:
        return self.particles.n

    def max_speed(self) -> float:
        """Largest particle speed, one reduction per step (the driver's guard and the next
        time step both ask for it); a pass of its own: folded into the advection pass (blocks
        of particles per thread) it made that pass slower."""
        if self._speed_step != self.steps:
            self.reducer.max_norm(self.particles.v, self.particles.n, 0)
            self._speed, self._speed_step = self.reducer.read(0), self.steps
        return self._speed

    def grid_speed(self) -> float | None:
        """Largest |u| over the liquid faces after the last projection (None before the
        first step)."""
        if self._grid_speed_pending:
            self._grid_speed = self.grid_reducer.read(0)
            self._grid_speed_pending = False
        return self._grid_speed

    def max_stable_dt(self) -> float:
        """cfl cells per step of the grid velocity (of the particles before the first step),
        at most PARTICLE_CELLS cells per step of the fastest particle."""
        vp = self.max_speed()
        vg = self.grid_speed()
        if vg is None:
            vg = vp
        if not (math.isfinite(vp) and math.isfinite(vg)):
            return float(self.cfg.max_dt)
        dt = float(self.cfg.max_dt)
        if vg > 0.0:
            dt = min(dt, self.cfg.cfl * self.h / vg)
        if vp > 0.0:
            dt = min(dt, PARTICLE_CELLS * self.h / vp)
        vs = self.solids.max_speed(self.time)
        if vs > 0.0:  # a moving obstacle moves at most cfl cells per step
            dt = min(dt, self.cfg.cfl * self.h / vs)
        return float(dt)

    def rasterize(self):
        """Steps 1-2 up to the extrapolation: the solids at the step's start, the particles
        sorted and binned, the band, P2G with the liquid level set, the cell flags and the
        fluid nodes; returns (band, fluid nodes)."""
        self.solids.update(self.time)
        return rasterize(self.particles, self.grid, self.cells, self.band, self.fluid_nodes, self.p2g,
                         self.extrapolator, self.mode == transfer.MODE_APIC, self.spacing)

    def step(self, dt: float) -> None:
        p, g, cells, t = self.particles, self.grid, self.cells, self.timer
        removed = added = 0
        with t.phase("particle to grid"):
            band, wet = self.rasterize()
            self.extrapolator.run(g, wet, from_flags=False, layers=P2G_LAYERS)
            g.save_old()
        with t.phase("density correction"):
            self.pressure.build(g)  # the operator of the density solve and the projection
            density_it = self.density.solve(g, cells, self.pressure, self.cfg.particles_per_cell)
        if self.cfg.reseed:
            with t.phase("reseed"):
                apic = self.mode == transfer.MODE_APIC
                removed, added = self.reseeder.run(p, cells, g, band, self.margin, apic, self.steps + 1)
        with t.phase("pressure solve"):
            g.apply_forces(self.scene.gravity, dt, self.wall_viscosity, wet)
            warm = dt / self.prev_dt if self.prev_dt > 0.0 else None
            iterations, residual = self.pressure.project(g, wet, warm, build=False)
            self.prev_dt = float(dt)
        with t.phase("extrapolation"):
            self.extrapolator.run(g, band, valid_nodes=wet)
            self.solid_boundary.enforce(g, self.solids, band)
            self._measure_grid_speed(wet)
        with t.phase("grid to particle and advection"):
            shift, max_shift = self.density.shift(g, self.pressure, wet, density_it)
            self.solids.update(self.time + dt)  # particles end the step out of the solids at t + dt
            advect_mod.transfer_and_advect_particles(p, g, self.mode, self.flip_ratio, shift, max_shift,
                                                     self.solids.any, dt, self.margin, self.lo, self.hi)
        self.steps += 1
        self.time += float(dt)
        self.step_stats = {
            "pressure_iterations": float(iterations),
            "pressure_residual": float(residual),
            "density_iterations": float(density_it),
            "particles_added": float(added),
            "particles_removed": float(removed),
        }

    def _measure_grid_speed(self, wet) -> None:
        """The largest liquid face speed after the projection, over the fluid nodes (read by
        :meth:`grid_speed` when asked)."""
        g = self.grid
        self.grid_reducer.max_blocks(mac.max_face_speed_partial, [wet.indices, *g.vel, g.flags, g.info], wet.count, 0)
        self._grid_speed_pending = True

    # -- state -------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        out = self.particles.frame_attributes()
        out["density"] = np.full(self.particles.n, self.rest_density, dtype=np.float32)
        return out

    def particle_volume(self) -> float:
        """Volume (m^3) of the particles at the seeding density: N h^3 / particles_per_cell."""
        return self.particles.n * self.h**3 / self.cfg.particles_per_cell

    def liquid_volume(self) -> float:
        """Liquid volume (m^3) of the level set of the last step."""
        return levelset.liquid_volume(self.grid)

    def checkpoint(self) -> dict[str, np.ndarray]:
        h = self.particles.checkpoint()
        h["steps"] = np.array([self.steps], dtype=np.int64)
        # the CG warm start of the next step
        h["pressure"] = self.pressure.previous.numpy().copy()
        h["prev_dt"] = np.array([self.prev_dt], dtype=np.float64)
        h["time"] = np.array([self.time], dtype=np.float64)
        speed = self.grid_speed()
        h["grid_speed"] = np.array([np.nan if speed is None else speed], dtype=np.float64)
        return h

    def restore(self, data: dict[str, np.ndarray]) -> None:
        if "steps" not in data:
            raise SolverError(f"checkpoint lacks 'steps', needed by solver '{self.name}'")
        self.particles.restore(data)
        self.steps = int(np.asarray(data["steps"]).reshape(-1)[0])
        self._speed_step = -1
        self.time = float(np.asarray(data.get("time", [0.0]))[0])
        if "pressure" in data and len(data["pressure"]) == self.grid.num_cells:
            self.pressure.previous.assign(np.asarray(data["pressure"], dtype=np.float32))
            self.prev_dt = float(data["prev_dt"][0])
        else:  # a checkpoint without the warm start: start the next solve from zero
            self.pressure.previous.zero_()
            self.prev_dt = 0.0
        # the time step of the next step (none saved: from the particles, as at the start)
        speed = float(data["grid_speed"][0]) if "grid_speed" in data else math.nan
        self._grid_speed = speed if math.isfinite(speed) else None
        self._grid_speed_pending = False
