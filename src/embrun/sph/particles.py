"""The part shared by the SPH solvers: particles from the scene, neighbour search,
density, non-pressure forces, integration, time step and state I/O.

The particles are a single-buffered :class:`~embrun.particles.ParticleSet` (``self.particles``),
stored in cell (row) order and re-sorted every step by the cell grid. Each has a
stable int32 ``id`` (its index in the initial sampling); :meth:`SPHSolverBase.state`
reports rows ordered by id, :meth:`checkpoint` the internal order (bitwise resume).
Every particle carries its own mass (uniform for a pure fluid; a hybrid solver can
give heavier fictitious particles more): all sums use m_j per neighbour. A method's own
per-particle state that must follow the sort (DFSPH's stiffness) is a carried attribute
registered on the set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from embrun.errors import SolverError
from embrun.geometry.sampling import sample_fluids, sample_solid_shells
from embrun.launch import launch
from embrun.neighbors import CellGrid
from embrun.particles import ParticleSet
from embrun.scene import Scene
from embrun.solver import PhaseTimer, Solver
from embrun.sph.boundary import Boundary
from embrun.sph.fluid_neighbours import FluidNeighbours
from embrun.sph.kernels import KERNEL_IDS, lattice_density_sum
from embrun.sph.memory_estimate import check_sph_scene
from embrun.sph.steps import (
    Span,
    SPHFields,
    SPHParams,
    add_boundary,
    compute_non_pressure,
    drift_step,
    find_neighbours,
    kick_step,
    span_max,
    span_mean,
)
from embrun.sph.surface_tension import add_surface_forces
from embrun.sph.wall_pressure import add_hydrostatic_walls


def neighbour_capacity(support: float, spacing: float) -> int:
    """Initial list stride: the support sphere's volume in lattice cells plus 25 % (the lists
    grow on demand). At support 4 r: 42 slots, against 26 neighbours (+ 1 slot for the particle
    itself during the build) on the rest lattice."""
    return int(1.25 * 4.0 / 3.0 * math.pi * (support / spacing) ** 3) + 1


@dataclass(frozen=True)
class SPHConstants:
    """A scene's SPH constants: particle radius r, support H, kernel id, rest density, fluid
    and boundary viscosity, Akinci's surface tension and adhesion coefficients, whether the
    walls take the hydrostatic pressure (``solver.wall_pressure``)."""

    r: float
    H: float
    kind: int
    rho0: float
    nu: float
    nu_boundary: float
    surface_tension: float
    adhesion: float
    hydrostatic_walls: bool

    @classmethod
    def of(cls, scene: Scene) -> SPHConstants:
        cfg, mat = scene.solver, scene.material
        r = float(cfg.particle_radius)
        return cls(r=r, H=float(cfg.support_factor) * r, kind=KERNEL_IDS[cfg.kernel],
                   rho0=float(mat.rest_density), nu=float(mat.viscosity),
                   nu_boundary=float(mat.boundary_viscosity), surface_tension=float(mat.surface_tension),
                   adhesion=float(mat.adhesion), hydrostatic_walls=cfg.wall_pressure == "hydrostatic")


def sample_fluid_particles(scene: Scene, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """The scene's fluid lattice at ``spacing``; refuses a scene that gives no particle."""
    pos, vel = sample_fluids(scene, spacing)
    if len(pos) == 0:
        raise SolverError(
            f"the fluids of scene '{scene.name}' hold no particle at particle_radius {0.5 * spacing:g}"
        )
    return pos, vel


@wp.kernel
def _relative_density_excess(
    start: int, rho: wp.array(dtype=float), rho0: float, out: wp.array(dtype=float)
):
    i = wp.tid() + start
    out[i] = wp.max(rho[i] / rho0 - 1.0, 0.0)


class SPHSolverBase(Solver):
    """Common set-up and helpers; subclasses implement :meth:`step`."""

    def __init__(self, scene: Scene, device: str, timer: PhaseTimer | None = None) -> None:
        super().__init__(scene, device, timer)
        check_sph_scene(scene, device)  # memory and sampling work, before any sampling
        cfg = scene.solver
        c = SPHConstants.of(scene)
        self.r, self.H, self.kind, self.rho0 = c.r, c.H, c.kind, c.rho0
        self.spacing = 2.0 * self.r
        self.nu, self.nu_boundary = c.nu, c.nu_boundary
        #: Akinci's surface tension coefficient gamma (0: off, and no pass of its own)
        self.surface_tension = c.surface_tension
        #: Akinci's adhesion coefficient beta (0: off)
        self.adhesion = c.adhesion
        self.gravity = wp.vec3(*scene.gravity)
        self.time = 0.0

        pos, vel = sample_fluid_particles(scene, self.spacing)
        n = len(pos)
        lo = np.asarray(scene.domain.min, dtype=np.float64)
        hi = np.asarray(scene.domain.max, dtype=np.float64)
        self.lo = wp.vec3(*lo)
        self.hi = wp.vec3(*hi)
        grid_lo, grid_hi = lo - self.H, hi + self.H
        self.grid = CellGrid(grid_lo, grid_hi, self.H, n, device)
        #: uniform mass that gives the rest density on an interior lattice
        self.particle_mass = self.rho0 / lattice_density_sum(self.spacing, self.H, cfg.kernel)
        # boundary rest mass per volume matches the fluid's: psi_b = V_b m / spacing^3
        wall_points, wall_volumes = sample_solid_shells(scene, self.spacing, self.H)
        self.boundary = Boundary(wall_points, wall_volumes, grid_lo, grid_hi, self.H, self.kind,
                                 self.particle_mass / self.spacing**3, device)
        self.fluid_extent = float(np.ptp(pos @ self._down_axis())) + self.spacing

        #: the fluid particles (x, v, per-particle mass, id), single-buffered: x and v, their
        #: flat views xf and vf and the registered arrays never move (no reserve after this)
        self.particles = ParticleSet(n, device, radius=self.r, mass=self.particle_mass, per_particle_mass=True)
        self.particles.load(pos, vel)

        self.rho = wp.zeros(n, dtype=float, device=device)
        self.gb = wp.zeros(n, dtype=wp.vec3, device=device)
        self.accel = wp.zeros(n, dtype=wp.vec3, device=device)
        self.scratch = wp.zeros(n, dtype=float, device=device)
        self.sum_out = wp.zeros(1, dtype=float, device=device)
        self.nbrs = FluidNeighbours(n, neighbour_capacity(self.H, self.spacing), device)
        #: what the steps of embrun.sph.steps read: the arrays above and the constants
        self.fields = SPHFields(self.rho, self.gb, self.accel, self.scratch, self.sum_out)
        #: the surface normals of the surface tension (allocated only where it is on)
        self.normals = wp.zeros(n, dtype=wp.vec3, device=device) if self.surface_tension > 0 else None
        self.params = SPHParams(H=self.H, kind=self.kind, rho0=self.rho0, nu=self.nu, nu_b=self.nu_boundary,
                                gravity=self.gravity, hydrostatic=int(c.hydrostatic_walls))

    def _down_axis(self) -> np.ndarray:
        g = np.asarray(self.scene.gravity, dtype=np.float64)
        norm = np.linalg.norm(g)
        return g / norm if norm > 0 else np.array([0.0, -1.0, 0.0])

    # the particle set's count and arrays, as the step kernels take them (pid: the ids)
    n = property(lambda self: self.particles.n)
    x = property(lambda self: self.particles.x)
    v = property(lambda self: self.particles.v)
    xf = property(lambda self: self.particles.xf)
    vf = property(lambda self: self.particles.vf)
    mass = property(lambda self: self.particles.mass)
    pid = property(lambda self: self.particles.id)

    # -- step building blocks (the steps of embrun.sph.steps over all particles) ------
    @property
    def span(self) -> Span:
        """All particles: the span the whole-domain steps run over."""
        return Span.all(self.n)

    def find_neighbours(self, with_divergence: bool = False) -> None:
        """Re-sort the particles by cell, build the lists and the fluid part of the density
        (and of the velocity divergence: ``nbrs.divergence``)."""
        find_neighbours(self.particles, self.grid, self.nbrs, self.params, self.fields, with_divergence)

    def add_boundary(self) -> None:
        """Boundary density and gradient sums (Akinci 2012)."""
        add_boundary(self.particles, self.boundary, self.nbrs, self.fields)

    def compute_non_pressure(self) -> None:
        """accel = gravity + viscosity."""
        compute_non_pressure(self.particles, self.span, self.nbrs, self.boundary, self.params, self.fields,
                             self.device)

    def add_wall_pressure(self) -> None:
        """accel += the walls' hydrostatic pressure (``solver.wall_pressure``)."""
        add_hydrostatic_walls(self.particles, self.span, self.boundary, self.params, self.fields, self.device)

    def add_surface_forces(self) -> None:
        """accel += the surface tension and the adhesion (Akinci 2013), where the scene turns them on."""
        add_surface_forces(self.particles, self.span, self.nbrs, self.boundary, self.params, self.fields,
                           self.surface_tension, self.adhesion, self.normals, self.device)

    def kick(self, dt: float) -> None:
        kick_step(self.particles, self.span, self.fields, dt, self.device)

    def drift(self, dt: float) -> None:
        drift_step(self.particles, self.span, dt, self.lo, self.hi, self.device)

    def mean(self, values: wp.array) -> float:
        """Average of the first n entries (one host sync)."""
        return span_mean(values, self.span, self.sum_out, self.device)

    def density_excess_stats(self) -> tuple[float, float]:
        """(average, max) of max(rho/rho0 - 1, 0) over the fluid."""
        launch(_relative_density_excess, self.n, [self.rho, self.rho0, self.scratch], self.device, gather=True)
        avg = self.mean(self.scratch)
        return avg, span_max(self.scratch, self.span)

    def neighbour_stats(self) -> dict[str, float]:
        total = self.nbrs.total.numpy()[: self.n]
        return {"max_neighbours": float(total.max())}

    # -- Solver interface --------------------------------------------------------
    def acoustic_dt(self) -> float:
        """Extra time-step limit of the method (none for incompressible solvers)."""
        return math.inf

    def max_stable_dt(self) -> float:
        cfg = self.scene.solver
        vmax = self.max_speed()
        dt = cfg.max_dt
        if vmax > 0:
            dt = min(dt, cfg.cfl * self.spacing / vmax)
        dt = min(dt, self.acoustic_dt(), self.viscous_dt())
        return max(dt, cfg.min_dt)

    def viscous_dt(self) -> float:
        """Stability limit of the explicit viscosity term: dt <= 0.125 h^2 / nu, h = H / 2."""
        nu = max(self.nu, self.nu_boundary)
        return 0.125 * (0.5 * self.H) ** 2 / nu if nu > 0 else math.inf

    @property
    def blowup_distance(self) -> float:
        return 5.0 * self.spacing

    def num_particles(self) -> int:
        return self.n

    def max_speed(self) -> float:
        v = self.v.numpy()[: self.n]
        return float(np.sqrt(np.max(np.einsum("ij,ij->i", v, v))))

    def pressure_array(self) -> np.ndarray:
        """Pressure (Pa) per particle in internal order."""
        return np.zeros(self.n, dtype=np.float32)

    def state(self) -> dict[str, np.ndarray]:
        rho = self.rho.numpy()[: self.n].astype(np.float32)
        pressure = self.pressure_array().astype(np.float32)
        return self.particles.frame_attributes(arrays={"density": rho, "pressure": pressure})

    def checkpoint(self) -> dict[str, np.ndarray]:
        data = self.particles.checkpoint()
        data["density"] = self.rho.numpy()[: self.n].copy()
        data["time"] = np.array([self.time], dtype=np.float64)
        return data

    def restore(self, data: dict[str, np.ndarray]) -> None:
        self.particles.restore(data, count=self.n)
        if "density" in data:
            self.rho.assign(wp.array(np.asarray(data["density"]), dtype=float, device=self.device))
        self.time = float(np.asarray(data.get("time", [0.0]))[0])
