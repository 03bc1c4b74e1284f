"""The hybrid narrow-band solver (``solver.type = "hybrid"``): DFSPH particles in a band of
width W at the liquid's surface, a coarse MAC grid holding the whole liquid, and fictitious
particles between them.

One step:
  1. band: neighbour search, density with the walls (Akinci 2012) and the fictitious
     particles (two-scale sums, :mod:`embrun.hybrid.two_scale`), alpha factors,
     non-pressure forces (gravity, viscosity, surface tension), the constant-density DFSPH
     solve over the band with the fictitious particles as moving boundaries (their motion
     over the step folded into the predicted density), positions;
  2. maintenance (:mod:`embrun.hybrid.band`): surface particles, depths; the level set of
     the whole liquid on the coarse grid: the band's near its particles (colour field and
     distance to the surface particles), the grid's advected one where no particle is;
  3. grid (:mod:`embrun.hybrid.coupling`): semi-Lagrangian advection, P2G from the band
     and fictitious particles, gravity, the pressure projection with the free surface and
     the volume correction's source (:mod:`embrun.hybrid.volume`), extrapolation;
  4. G2P: band particles below the band (W .. W + H deep) blend their velocity towards the
     grid's by ``velocity_blend`` (off by default: the band keeps its own); band particles
     deeper than W + H are absorbed, holes in the band are seeded on the rest lattice with
     the grid's velocity; the fictitious floor (W .. W + H deep) moves with the grid's
     velocity, drops and fills (from the rest lattice) to follow the surface.
The grid is small (cells of ``coarse_factor`` diameters) and lives on the host (NumPy);
the band's SPH runs on the Warp device.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from embrun.errors import SceneError, SolverError
from embrun.geometry.sampling import sample_solid_shells
from embrun.hybrid.band import Maintenance, open_to_grid_liquid, surface_mask
from embrun.hybrid.config import HybridSolver as HybridConfig
from embrun.hybrid.config import fills
from embrun.hybrid.coupling import CoarseGrid
from embrun.hybrid.fictitious import FictitiousLayer, padded
from embrun.hybrid.queries import PointSet, RestLattice
from embrun.hybrid.two_scale import add_fictitious_sums, floor_reaction, fold_moving_boundary
from embrun.hybrid.volume import band_fraction, correction_source, liquid_volume
from embrun.io.grid_levelset import encode_levelset
from embrun.neighbors import CellGrid
from embrun.particles import ParticleKind, ParticleSet
from embrun.scene import Scene
from embrun.solver import PhaseTimer, Solver
from embrun.sph.boundary import Boundary
from embrun.sph.dfsph import DFSPHScratch, SolveSettings, alpha_factor, dfsph_solve
from embrun.sph.fluid_neighbours import FluidNeighbours
from embrun.sph.kernels import lattice_density_sum
from embrun.sph.memory_estimate import check_sph_scene
from embrun.sph.particles import SPHConstants, neighbour_capacity, sample_fluid_particles
from embrun.sph.steps import (
    Span,
    SPHFields,
    SPHParams,
    add_boundary,
    compute_non_pressure,
    drift_step,
    find_neighbours,
    kick_step,
)
from embrun.sph.surface_tension import add_surface_forces
from embrun.sph.wall_pressure import add_hydrostatic_walls

#: ids of the fictitious particles in frames (they are re-sampled every step: no lasting id)
FICTITIOUS_ID_BASE = 2**30
#: below this volume fraction a lattice point in the band is a hole to seed (one missing
#: particle in a full neighbourhood leaves 0.68 with the cubic spline at support 4 r)
HOLE_COLOUR = 0.6
#: without the volume correction the volume (a diagnostic then: it samples the band's
#: lattice, as costly as a step's SPH part) is measured every VOLUME_EVERY steps
VOLUME_EVERY = 10
#: cells per reach of the surface particles' set for the depth queries (finer cells: each
#: query scans about the ball's footprint on the surface instead of a block three reaches wide)
SURFACE_CELLS = 2
#: share of the classify stop within which a lattice point is left out at once (a float64
#: distance that far below the float32 threshold is below it in any rounding)
CLOSE = 0.999
#: Jacobi relaxation and warm start of the band's density solve (as DFSPH's)
OMEGA = 0.5
WARM = 0.5


def _check_grid_fits(scene: Scene, cfg: HybridConfig) -> None:
    """Refuse a domain whose sides are not whole numbers of coarse cells: the grid's part
    cell at a wall lets the bulk's liquid drain (a 4.5-cell pool lost 27 % of its volume in
    0.3 s); name the coarse factors that fit."""
    extent = np.asarray(scene.domain.max, dtype=np.float64) - np.asarray(scene.domain.min, dtype=np.float64)
    if fills(extent, cfg.coarse_cell()):
        return
    cells = extent / cfg.coarse_cell()
    fits = sorted(cfg.fitting_coarse_factors(extent), key=lambda f: abs(f - cfg.coarse_factor))
    hint = (f"the nearest coarse factors that fit: {', '.join(f'{f:.4g}' for f in fits[:4])}" if fits
            else "no coarse factor in 2 .. 16 fits: change the domain or the particle radius")
    raise SceneError(f"solver.coarse_factor: the domain ({' x '.join(f'{e:g}' for e in extent)} m) is "
                     f"{' x '.join(f'{c:g}' for c in cells)} coarse cells of {cfg.coarse_cell():g} m; the "
                     f"hybrid's grid needs a whole number along every side ({hint})")


class HybridLiquid(Solver):
    def __init__(self, scene: Scene, device: str, timer: PhaseTimer | None = None) -> None:
        super().__init__(scene, device, timer)
        cfg = scene.solver
        if not isinstance(cfg, HybridConfig):
            raise SceneError(f"solver.type: the hybrid solver needs a hybrid solver section, got '{cfg.type}'")
        if scene.obstacles:
            raise SceneError("obstacles: the hybrid solver runs liquid in the domain box only (no obstacles yet)")
        _check_grid_fits(scene, cfg)
        check_sph_scene(scene, device)
        self.cfg = cfg
        c = SPHConstants.of(scene)
        self.r, self.H, self.kind_id, self.rho0 = c.r, c.H, c.kind, c.rho0
        self.d = 2.0 * self.r
        self.surface_tension, self.adhesion = c.surface_tension, c.adhesion
        self.nu, self.nu_boundary = c.nu, c.nu_boundary
        self.gravity = np.asarray(scene.gravity, dtype=np.float64)
        self.time = 0.0
        self.steps = 0
        #: the mutation switch: False leaves the fictitious layer empty (the band then has a
        #: free surface at its inner edge and sinks)
        self.fictitious_enabled = True

        pos, vel = sample_fluid_particles(scene, self.d)
        self.lo_np = np.asarray(scene.domain.min, dtype=np.float64)
        self.hi_np = np.asarray(scene.domain.max, dtype=np.float64)
        self.lo, self.hi = wp.vec3(*self.lo_np), wp.vec3(*self.hi_np)
        self.grid_lo, self.grid_hi = self.lo_np - self.H, self.hi_np + self.H
        self.particle_mass = self.rho0 / lattice_density_sum(self.d, self.H, cfg.kernel)
        self.particle_volume = self.d**3
        walls, volumes = sample_solid_shells(scene, self.d, self.H)
        self.walls = Boundary(walls, volumes, self.grid_lo, self.grid_hi, self.H, self.kind_id,
                              self.particle_mass / self.d**3, device)
        self.params = SPHParams(H=self.H, kind=self.kind_id, rho0=self.rho0, nu=self.nu, nu_b=self.nu_boundary,
                                gravity=wp.vec3(*self.gravity), hydrostatic=int(c.hydrostatic_walls))
        self.W = cfg.band_depth()
        self.geometry = Maintenance(r=self.r, d=self.d, H=self.H, W=self.W, reach=self.H)
        #: distance to the surface searched for depths; deeper points are "deep"
        self.depth_reach = self.W + self.H + 2.0 * self.d
        #: reach of the depth queries of maintenance: exact below W + H (absorption, blend,
        #: seeds and the floor read nothing deeper)
        self.surface_reach = self.W + self.H - self.r + 0.5 * self.d
        self.grid = CoarseGrid(self.lo_np, self.hi_np, cfg.coarse_cell())
        # light fictitious particles: the band's spacing, mass and support
        self.layer = FictitiousLayer(self.lo_np, self.hi_np, self.d, self.particle_mass, self.H, self.H, device)
        #: the rest lattice that seeds and fictitious particles are placed on
        self.lattice = RestLattice(self.lo_np, self.hi_np, self.d, device)

        # the band: the sampled liquid within W of its surface; the rest is the grid's
        rho = self._lattice_density(pos)
        surface = self._near_surface(pos[surface_mask(rho, self.rho0)])
        depth = surface.nearest(pos) + self.r
        band = depth < self.W
        self.particles = ParticleSet(0, device, radius=self.r, mass=self.particle_mass, per_particle_mass=True,
                                     kind=ParticleKind.BAND)
        self.kappa = self.particles.register("kappa", float)
        #: the step count after the step that seeded a band particle (0: sampled at the start)
        self.particles.register("seeded", wp.int32)
        self._allocate(int(2 * band.sum()) + 1024)
        self.particles.load(pos[band], vel[band])
        self.rho_out = np.full(self.particles.n, self.rho0, dtype=np.float32)
        everything = PointSet(pos, self.grid_lo, self.grid_hi, self.H, device)
        self.grid.phi = self._level_set(everything, surface, None)
        self.grid.transfer(pos, vel)
        self.grid.extrapolate()
        self._sample_fictitious(pos[band], surface, PointSet(pos[band], self.grid_lo, self.grid_hi, self.H, device))
        #: the liquid volume to keep (band + grid)
        self.target_volume = self.liquid_volume()
        #: the last measured volume (every VOLUME_EVERY steps, or every step with the correction)
        self.volume = self.target_volume
        #: the largest distance a band particle may have moved since the last maintenance
        self.travel = 0.0
        #: the bound since the last maintenance, this step included (a statistic)
        self.step_travel = 0.0
        self.step_stats = {}
        #: the fictitious particles' velocity change from the band's pressure in the last step
        #: (``band_to_grid = "floor_reaction"``), in the layer's order
        self.floor_push = np.zeros((0, 3))

    # -- set-up ----------------------------------------------------------------------
    def _allocate(self, capacity: int) -> None:
        """Room for ``capacity`` band particles: the set and every per-particle array."""
        dev = self.device
        self.particles.reserve(capacity)
        self.kappa = self.particles.kappa
        self.fields = SPHFields.allocate(capacity, dev)
        self.scratch = DFSPHScratch.allocate(capacity, dev)
        self.src = wp.zeros(capacity, dtype=float, device=dev)
        self.fictitious_count = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.nbrs = FluidNeighbours(capacity, neighbour_capacity(self.H, self.d), dev)
        self.cells = CellGrid(self.grid_lo, self.grid_hi, self.H, capacity, dev)
        self.normals = wp.zeros(capacity, dtype=wp.vec3, device=dev) if self.surface_tension > 0 else None

    def _ensure_capacity(self, n: int) -> None:
        if n > self.particles.capacity:
            self._allocate(int(1.5 * n) + 1024)

    def _lattice_density(self, pos: np.ndarray) -> np.ndarray:
        """Density of the sampled liquid (fluid and walls) at its own particles."""
        pts = PointSet(pos, self.grid_lo, self.grid_hi, self.H, self.device)
        none = PointSet(np.zeros((0, 3)), self.grid_lo, self.grid_hi, self.H, self.device)
        return self._colour(pos, pts, none) * self.rho0

    # -- the liquid's level set --------------------------------------------------------
    def _level_set(self, band: PointSet, surface: PointSet, advected: np.ndarray | None) -> np.ndarray:
        """phi at the coarse cell centres (negative inside, metres): near band (and
        fictitious) particles from their colour field c (phi = (1/2 - c) H near the surface)
        and the distance to the surface particles (deeper); elsewhere the advected grid
        level set, as liquid only where it is deeper than the band (any shallower liquid
        would have band particles)."""
        nodes = self.grid.centres()
        volume = self.particle_mass / self.rho0
        c = band.volume_fraction(nodes, volume, self.H, self.kind_id)
        cf = np.zeros_like(c)
        if self.layer.n:
            layer = PointSet.sorted_in(self.layer.x, self.layer.n, self.layer.cells, self.layer.reach(self.H))
            cf = layer.volume_fraction(nodes, volume, self.H, self.kind_id)
        c = c + cf
        # (cells of the reach: most nodes are far from the surface, where the surface set's
        # finer cells would scan 49 empty rows instead of 9)
        coarse = PointSet(surface.host, self.grid_lo, self.grid_hi, self.depth_reach, self.device)
        depth = np.minimum(coarse.nearest(nodes) + self.r, self.depth_reach)
        # inside: the colour field says so, or the node is W or more from the surface particles
        # at the fictitious floor (the band's inner edge) or in the grid's own liquid
        far = c <= 0.0
        floor = (cf > 0.0) & (depth >= self.W)
        grid_liquid = far & (depth >= self.W)
        if advected is not None:
            grid_liquid &= advected.reshape(-1) < 0.0
            grid_liquid |= self._held_liquid(advected.reshape(-1), cf)
        else:
            grid_liquid[:] = False
        inside = (c >= 0.5) | floor | grid_liquid
        # within a support of the surface the colour field places the surface: the distance to
        # the nearest surface particle + r overstates the depth of a node beside or above that
        # particle's centre (and the coarse level set then reads liquid above the band's top)
        deep = inside & (floor | grid_liquid | (depth > self.H))
        outside = np.maximum(band.nearest(nodes) - self.r, 0.5 * self.H)
        phi = np.where(deep, -depth, np.where(far, outside, (0.5 - c) * self.H))
        phi = np.where(inside, np.minimum(phi, 0.0), np.maximum(phi, 1e-6 * self.H))
        return self.grid.extend_into_solid(phi.reshape(self.grid.dims))

    def _held_liquid(self, advected: np.ndarray, floor_colour: np.ndarray) -> np.ndarray:
        """Nodes at the fictitious floor (its colour reaches them) that the last step's
        (advected) level set holds more than a support inside: the grid's liquid, whatever
        their distance to the surface particles (the surface moves less than a diameter per
        step, and the floor lies a support deep or more). The grid's liquid under the floor
        has no particles, so the colour field at the floor's lower edge is about one half:
        where the band is thinner than W such a node is less than W from the surface, and
        with the colour a little under one half it read air for a step, an air cell inside
        the grid's liquid (in the projection and in the volume)."""
        return (advected < -self.H) & (floor_colour > 0.0)

    # -- Solver interface ----------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.particles.n

    def density_settings(self) -> SolveSettings:
        cfg = self.cfg
        return SolveSettings(1, cfg.max_density_error, 0, cfg.min_iterations, cfg.max_iterations, WARM, OMEGA)

    def step(self, dt: float) -> None:
        ps, t, dev = self.particles, self.timer, self.device
        stats: dict[str, float] = {}
        span = Span.all(ps.n)
        with t.phase("neighbour search"):
            find_neighbours(ps, self.cells, self.nbrs, self.params, self.fields)
        with t.phase("density & alpha"):
            add_boundary(ps, self.walls, self.nbrs, self.fields)
            add_fictitious_sums(ps.x, ps.n, self.layer, self.H, self.kind_id, self.fields.rho, self.fields.gb,
                                self.nbrs.total, self.src, self.fictitious_count, dev)
            alpha_factor(span, self.nbrs, self.fields, self.scratch, dev)
            self.rho_out = self.fields.rho.numpy()[: ps.n].copy()
        with t.phase("non-pressure forces"):
            compute_non_pressure(ps, span, self.nbrs, self.walls, self.params, self.fields, dev)
            add_hydrostatic_walls(ps, span, self.walls, self.params, self.fields, dev)
            add_surface_forces(ps, span, self.nbrs, self.walls, self.params, self.fields, self.surface_tension,
                               self.adhesion, self.normals, dev)
            kick_step(ps, span, self.fields, dt, dev)
        with t.phase("pressure solve"):
            fold_moving_boundary(self.fields.rho, self.src, ps.n, dt, self.fields.rho, dev)
            result = dfsph_solve(ps, span, self.nbrs, self.walls, self.params, self.fields, self.scratch,
                                 self.kappa, dt, self.density_settings(), dev)
            stats["pressure_iterations"] = result.iterations
            stats["density_error"] = result.error
            if self.cfg.band_to_grid == "floor_reaction":  # (the positions and kappa of this solve)
                self.floor_push = floor_reaction(self.layer, ps.x, ps.mass, self.kappa, self.cells, self.H,
                                                 self.kind_id, dt, dev)
        with t.phase("integration"):
            drift_step(ps, span, dt, self.lo, self.hi, dev)
        self._couple(dt, stats)
        self.time += float(dt)
        self.steps += 1
        self.step_stats = stats

    def _couple(self, dt: float, stats: dict[str, float]) -> None:
        """Steps 2-4 of the module notes; absorbing, seeding and the floor's drop and fill only
        when :meth:`_maintenance_due` (the blend and the floor's velocity every step)."""
        ps, g, geo = self.particles, self.grid, self.geometry
        with self.timer.phase("band maintenance"):
            x = ps.x.numpy()[: ps.n].astype(np.float64)
            v = ps.v.numpy()[: ps.n].astype(np.float64)
            maintain = self._maintenance_due(v, dt)
            # the surface moves less than a diameter per step: a band particle more than W inside
            # the last step's level set is not at the surface, whatever its neighbourhood (a band
            # particle beside the grid's liquid with no floor between looks one-sided); nor is a
            # new seed whose open side the last level set holds inside the liquid: it lies H .. W
            # deep by construction, over the grid's liquid until the floor reaches under it, and
            # taken for a surface particle it has the lattice under it seeded in turn, a chain
            # of seeds into the grid's liquid
            grad = self._gradient_sum()
            at_surface = surface_mask(self.rho_out, self.rho0, self.fictitious_count.numpy()[: ps.n],
                                      np.sqrt(np.einsum("ij,ij->i", grad, grad)) * (self.H / self.rho0))
            at_surface[at_surface] = g.sample_phi(x[at_surface]) >= -self.W
            young = at_surface & self.geometry.young_seed(ps.seeded.numpy()[: ps.n], self.steps)
            at_surface[young] = ~open_to_grid_liquid(x[young], grad[young], g.sample_phi, self.H)
            surface = self._near_surface(x[at_surface])
            band = PointSet(x, self.grid_lo, self.grid_hi, self.H, self.device)
            depth = self._band_depth(x, surface)
        with self.timer.phase("grid"):
            g.advect(dt)
        with self.timer.phase("band maintenance"):
            g.phi = self._level_set(band, surface, g.phi)
        with self.timer.phase("grid"):
            xf, vf = self.layer.host()
            if self.cfg.band_to_grid == "floor_reaction":
                # the band's velocities reach the grid's horizontal faces as in the velocity
                # coupling (a wave's flow); the vertical faces take the floor's velocities and the
                # band's vertical push on the floor as momentum (the band meets the bulk's inertia)
                g.transfer(np.concatenate([x, xf]), np.concatenate([v, vf]), axes=(0, 2))
                g.transfer(xf, vf, axes=(1,))
                g.add_momentum(xf, self.layer.mass.numpy()[: self.layer.n] * self.floor_push[:, 1], self.rho0, 1)
            else:
                g.transfer(np.concatenate([x, xf]), np.concatenate([v, vf]))
            # with a force coupling the band's weight reaches the grid through the floor's push:
            # the band-covered faces take no gravity of their own (it would count the band twice)
            g.add_gravity(self.gravity, dt, None if self.cfg.band_to_grid == "velocity" else self.W)
            if self.cfg.volume_correction or self.steps % VOLUME_EVERY == 0:
                self.volume = self.liquid_volume()
            source = 0.0
            if self.cfg.volume_correction:
                grid_liquid = float(np.sum(g.phi < 0.0)) * g.dx**3
                source = correction_source(self.volume, self.target_volume, grid_liquid, dt)
            g.project(dt, source, self.cfg.grid_tolerance)
            g.extrapolate()
            stats["grid_iterations"] = float(g.iterations)
            stats["volume_error"] = self.volume / self.target_volume - 1.0 if self.target_volume > 0 else 0.0
        with self.timer.phase("band maintenance"):
            beta = geo.blend_weight(depth) * self.cfg.velocity_blend
            blend = beta > 0.0
            if blend.any():
                v[blend] += beta[blend, None] * (g.sample_velocity(x[blend]) - v[blend])
                ps.v.assign(padded(v, ps.capacity))
            absorbed = np.zeros(ps.n, dtype=bool)
            seeds = np.zeros((0, 3))
            if not maintain:  # the floor still moves as the band's solve predicted, with the grid's velocity
                moved = xf.astype(np.float64) + dt * vf.astype(np.float64)
                self.layer.set(moved, g.sample_velocity(moved))
            else:
                phi_at = lambda mask: g.sample_phi(x[mask])  # noqa: E731
                deep = geo.absorbed(depth, phi_at)
                absorbed = deep | geo.enclosed(
                    phi_at, self.nbrs.count.numpy()[: ps.n], self.fictitious_count.numpy()[: ps.n])
                joining = x[deep]
                if absorbed.any():
                    ps.compact((~absorbed).astype(np.int32))
                    self.rho_out = self.rho_out[~absorbed]
                    x = x[~absorbed]
                kept = PointSet(x, self.grid_lo, self.grid_hi, self.H, self.device) if absorbed.any() else band
                seeds = self._sample_fictitious(x, surface, kept, dt, joining)
            if len(seeds):
                self._ensure_capacity(ps.n + len(seeds))
                ps.append(seeds.astype(np.float32), g.sample_velocity(seeds).astype(np.float32),
                          seeded=np.full(len(seeds), self.steps + 1, np.int32))
                self.rho_out = np.concatenate([self.rho_out, np.full(len(seeds), self.rho0, np.float32)])
            stats["maintained"] = float(maintain)
            stats["travel"] = self.step_travel
            stats["absorbed"] = float(absorbed.sum())
            stats["seeded"] = float(len(seeds))
            stats["band_particles"] = float(ps.n)
            stats["fictitious_particles"] = float(self.layer.n)

    def _gradient_sum(self) -> np.ndarray:
        """sum_j m_j grad W_ij of the band particles over their fluid, wall and fictitious
        neighbours (this step's sums; it points towards the neighbours): its magnitude x H / rho0
        is about 1 on a free surface, 0 inside."""
        n = self.particles.n
        return self.nbrs.grad_sum.numpy()[:n] + self.fields.gb.numpy()[:n]

    def _near_surface(self, points: np.ndarray) -> PointSet:
        """The surface particles at ``points`` for the depth queries (the level set's reach;
        maintenance asks :attr:`surface_reach` or less)."""
        return PointSet(points, self.grid_lo, self.grid_hi, self.depth_reach, self.device,
                        cell=self.surface_reach / SURFACE_CELLS)

    def _band_depth(self, x: np.ndarray, near: PointSet) -> np.ndarray:
        """The band particles' depths as far as the blend and the absorption read them: exact
        from W (from W + H without the blend) to W + H and above it for deeper ones, below that
        for the others (a query stops at the first surface particle closer than that,
        :meth:`Maintenance.band_depth_stop`)."""
        stop = self.geometry.band_depth_stop(blending=self.cfg.velocity_blend != 0.0)
        return near.nearest(x, self.surface_reach, stop=stop) + self.r

    def _maintenance_due(self, v: np.ndarray, dt: float) -> bool:
        """Whether this step absorbs, seeds and moves the floor: once the band's fastest
        particle may have travelled ``maintenance_travel`` diameters since the last time
        (the sum of the steps' largest speed x dt bounds every particle's displacement);
        every step at 0."""
        speed = float(np.sqrt(np.max(np.einsum("ij,ij->i", v, v)))) if len(v) else 0.0
        self.travel += speed * float(dt)
        self.step_travel = self.travel
        if self.travel < self.cfg.maintenance_travel * self.d:
            return False
        self.travel = 0.0
        return True

    def _sample_fictitious(self, x: np.ndarray, near: PointSet, band: PointSet, dt: float = 0.0,
                           joining: np.ndarray | None = None) -> np.ndarray:
        """Update the fictitious floor: move it over ``dt`` with the velocity the band's solve
        saw (its moving-boundary term predicted that motion), add the band particles absorbed
        below the band (``joining``), drop those off it, fill its gaps from the rest
        lattice, give all the grid's velocity; return the lattice points to seed as band
        particles (holes in the band). ``near``: the surface particles (:meth:`_near_surface`).
        A floor that only dropped and filled stood still under a sinking band (the band cannot
        press into it), so a surface that should go down stayed up while the rising side rose:
        the liquid's volume grew."""
        geo, g, lattice = self.geometry, self.grid, self.lattice
        xf, vf = self.layer.host()
        xf = xf.astype(np.float64) + dt * vf.astype(np.float64)  # the motion the band's solve predicted
        if joining is not None:
            # an absorbed band particle becomes a floor particle in its place: as light as a band
            # particle, with the same support, so no neighbour's density changes, and the grid's
            # liquid (the floor) takes its place under the band. Absorbed where the surface rose
            # faster than the grid lifted the floor, a removed particle left a gap between the band
            # and the floor (which fills only W .. W + H deep, where the band is) that the band
            # above fell into: its liquid then overlapped the grid's and the volume fell
            xf = np.concatenate([xf, joining])
        if len(xf):
            # the queries look only as far as the floor's tests read (Maintenance.floor_depth_reach)
            depth = near.nearest(xf, geo.floor_depth_reach()) + self.r
            # (the band's set reaches H: the floor's test reads a diameter farther)
            wide = PointSet(band.host, self.grid_lo, self.grid_hi, geo.kept_reach(), self.device)
            keep = geo.fictitious_kept(depth, wide.nearest(xf, stop=geo.kept_stop()), g.sample_phi(xf))
            xf = xf[keep & self.fictitious_enabled]
        # the candidates: lattice points inside the liquid within the depth reach of a surface
        # particle, with room for a seed or a floor particle (classify's tests but the depth),
        # then H .. W + H deep; the queries stop where classify reads no further
        # (Maintenance.*_stop)
        layer = PointSet(xf, self.grid_lo, self.grid_hi, self.H, self.device)
        stop = geo.classify_stop()
        flat = lattice.near(near.host, self.surface_reach)
        flat = flat[~lattice.close([band, layer], CLOSE * stop)[flat]]  # (certainly within stop of one)
        phi = lattice.sample(flat, g.phi, g.lo, g.dx)
        flat, phi = flat[phi < 0.0], phi[phi < 0.0]
        cand = lattice.points(flat)
        nb = band.nearest(cand, stop=stop)
        # classify's tests as far as the band distance decides them (any floor distance)
        possible = geo.may_classify(nb, np.full_like(nb, np.inf), phi)
        cand, nb, phi = cand[possible], nb[possible], phi[possible]
        nf = layer.nearest(cand, stop=stop)
        room = geo.may_classify(nb, nf, phi)
        cand, nb, nf, phi = cand[room], nb[room], nf[room], phi[room]
        depth = near.nearest(cand, self.surface_reach, stop=geo.lattice_depth_stop()) + self.r
        seeds = cand[:0]
        if len(cand):
            seed, new = geo.classify(depth, nb, nf, phi)
            if seed.any():  # a real hole: the liquid's colour field there is low
                seed[seed] = self._colour(cand[seed], band, layer) < HOLE_COLOUR
            seeds = cand[seed]
            if self.fictitious_enabled:
                xf = np.concatenate([xf, cand[new]])
        self.layer.set(xf, g.sample_velocity(xf))
        return seeds

    def _colour(self, points: np.ndarray, band: PointSet, layer: PointSet) -> np.ndarray:
        """The liquid's volume fraction (band, fictitious and wall particles) at ``points``."""
        volume = self.particle_mass / self.rho0
        c = band.volume_fraction(points, volume, self.H, self.kind_id)
        c = layer.volume_fraction(points, volume, self.H, self.kind_id, out=c)
        n = len(points)
        rho = wp.array(c * self.rho0, dtype=float, device=self.device)
        gb = wp.zeros(n, dtype=wp.vec3, device=self.device)
        count = wp.zeros(n, dtype=wp.int32, device=self.device)
        self.walls.add_sums(wp.array(points, dtype=wp.vec3, device=self.device), n, rho, gb, count)
        return rho.numpy() / self.rho0

    def liquid_volume(self) -> float:
        """Band + grid liquid volume (m^3), :mod:`embrun.hybrid.volume`."""
        g = self.grid
        x = self.particles.x.numpy()[: self.particles.n]
        return liquid_volume(g.phi, g.lo, g.dx, self.lo_np, self.hi_np, self.d, self.H, g.sample_phi,
                             band_fraction(x, self.scene, self.device))

    def max_stable_dt(self) -> float:
        cfg = self.cfg
        dt = float(cfg.max_dt)
        vmax = max(self.max_speed(), self.grid.max_speed())
        if vmax > 0.0:
            dt = min(dt, cfg.cfl * self.d / vmax)
        nu = max(self.nu, self.nu_boundary)
        if nu > 0:
            dt = min(dt, 0.125 * (0.5 * self.H) ** 2 / nu)
        return max(dt, float(cfg.min_dt))

    @property
    def blowup_distance(self) -> float:
        return 5.0 * self.d

    def num_particles(self) -> int:
        return self.particles.n

    def max_speed(self) -> float:
        if self.particles.n == 0:
            return 0.0
        v = self.particles.v.numpy()[: self.particles.n]
        return float(np.sqrt(np.max(np.einsum("ij,ij->i", v, v))))

    def state(self) -> dict[str, np.ndarray]:
        n = self.particles.n
        rho = self.rho_out[:n].astype(np.float32)
        pressure = (self.kappa.numpy()[:n] * rho * rho).astype(np.float32)
        out = self.particles.frame_attributes(arrays={"density": rho, "pressure": pressure})
        if not self.cfg.write_fictitious:
            out.pop("kind")
            return out
        xf, vf = self.layer.host()
        k = len(xf)
        extra = {"position": xf.astype(np.float32), "velocity": vf.astype(np.float32),
                 "id": (FICTITIOUS_ID_BASE + np.arange(k)).astype(np.int32),
                 "mass": self.layer.mass.numpy()[:k].astype(np.float32),
                 "kind": np.full(k, int(ParticleKind.FICTITIOUS), np.int32),
                 "density": np.full(k, self.rho0, np.float32), "pressure": np.zeros(k, np.float32)}
        return {name: np.concatenate([out[name], extra[name]]) for name in out}

    def frame_fields(self) -> dict[str, np.ndarray]:
        """The whole liquid's coarse level set, for meshing and rendering the whole liquid
        (``embrun.io.grid_levelset``: origin is cell (0, 0, 0)'s centre)."""
        g = self.grid
        return encode_levelset(g.phi, g.lo + 0.5 * g.dx, g.dx)

    def checkpoint(self) -> dict[str, np.ndarray]:
        data = self.particles.checkpoint(prefix="band_")
        g = self.grid
        for a in range(3):
            data[f"grid_u{a}"] = g.u[a].copy()
        data["grid_phi"] = g.phi.copy()
        xf, vf = self.layer.host()
        data["fictitious_x"], data["fictitious_v"] = xf, vf
        data["band_density"] = self.rho_out.copy()
        data["time"] = np.array([self.time], dtype=np.float64)
        data["steps"] = np.array([self.steps], dtype=np.int64)
        data["target_volume"] = np.array([self.target_volume], dtype=np.float64)
        data["volume"] = np.array([self.volume], dtype=np.float64)
        data["maintenance_travel"] = np.array([self.travel], dtype=np.float64)
        return data

    def restore(self, data: dict[str, np.ndarray]) -> None:
        for key in ("band_x", "grid_phi", "fictitious_x", "steps", "target_volume"):
            if key not in data:
                raise SolverError(f"checkpoint lacks '{key}', needed by solver '{self.name}'")
        self._ensure_capacity(int(np.shape(data["band_x"])[0]))
        if "band_seeded" not in data:  # a checkpoint from before the seeds' step count: none young
            data = {**data, "band_seeded": np.zeros(np.shape(data["band_x"])[0], np.int32)}
        self.particles.restore(data, prefix="band_")
        g = self.grid
        for a in range(3):
            g.u[a] = np.asarray(data[f"grid_u{a}"], dtype=np.float64).copy()
        g.phi = np.asarray(data["grid_phi"], dtype=np.float64).copy()
        self.layer.set(np.asarray(data["fictitious_x"]), np.asarray(data["fictitious_v"]))
        self.rho_out = np.asarray(data["band_density"], dtype=np.float32).copy()
        self.time = float(np.asarray(data["time"])[0])
        self.steps = int(np.asarray(data["steps"]).reshape(-1)[0])
        self.target_volume = float(np.asarray(data["target_volume"])[0])
        self.volume = float(np.asarray(data.get("volume", data["target_volume"])).reshape(-1)[0])
        self.travel = float(np.asarray(data.get("maintenance_travel", [0.0]))[0])

