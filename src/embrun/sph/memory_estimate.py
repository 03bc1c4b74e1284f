"""What an SPH run needs, known from the scene before any particle is sampled.

Particles: the fluid lattice of each fluid volume (a box's exact lattice, a sphere's
share pi/6 of its bounding lattice, a mesh's whole bounding lattice), the boundary
shells of the walls (the layers of the wall lattice, as sample_wall_shell lays them) and
of every obstacle (its surface times the kernel support, at most its bounds' volume). Bytes: per fluid particle,
per boundary particle, per cell of the neighbour grids, and per lattice point of the
largest shape sampled at once. Work: the point-shape distance tests of the sampling (each
fluid's lattice against the domain, the obstacles and the earlier fluids; each obstacle's
lattice against the walls and the earlier obstacles).

A run that needs more than MEMORY_SHARE of the device's memory, or whose sampling would
test more than MAX_SAMPLING_TESTS points, is refused with the estimate in the message,
as the FLIP solver refuses a grid beyond the device (grid/flip.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from embrun.geometry.sampling import shape_bounds
from embrun.memory import available_memory
from embrun.scene import BoxShape, Scene, SceneError, SphereShape

#: peak bytes per fluid particle: solver arrays, neighbour lists, sampling temporaries (the
#: README's measured peak per fluid particle, boundary included, rounded up)
FLUID_BYTES = 1024
#: bytes per boundary particle: position, volume, its neighbour-grid entries, sampling
BOUNDARY_BYTES = 64
#: bytes per cell of the fluid and the boundary neighbour grid (an int32 start each)
CELL_BYTES = 8
#: bytes per lattice point of a shape being sampled (float64 coordinates, distances, mask)
LATTICE_BYTES = 96
#: refuse runs whose estimate exceeds this share of the device's memory (as FLIP)
MEMORY_SHARE = 0.75
#: most point-shape distance tests the sampling may take
MAX_SAMPLING_TESTS = 1e9


@dataclass(frozen=True)
class SPHEstimate:
    """Counts (floats: a scene far beyond any machine counts to infinity, not to an error)."""

    fluid: float
    boundary: float
    cells: float
    lattice: float  #: the largest lattice sampled at once
    tests: float  #: point-shape distance tests of the sampling

    @property
    def bytes(self) -> float:
        return (self.fluid * FLUID_BYTES + self.boundary * BOUNDARY_BYTES + self.cells * CELL_BYTES
                + self.lattice * LATTICE_BYTES)


def _lattice(lo: np.ndarray, hi: np.ndarray, spacing: float, per_axis=np.round) -> float:
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.prod(np.maximum(per_axis((hi - lo) / spacing), 1.0)))


def _surface(shape, lo: np.ndarray, hi: np.ndarray) -> float:
    if isinstance(shape, SphereShape):
        return 4.0 * math.pi * shape.radius**2
    e = hi - lo
    return float(2.0 * (e[0] * e[1] + e[1] * e[2] + e[2] * e[0]))


def estimate(scene: Scene) -> SPHEstimate:
    """Particles, grid cells and sampling work of ``scene`` on an SPH solver."""
    cfg = scene.solver
    spacing = 2.0 * float(cfg.particle_radius)
    support = float(cfg.support_factor) * float(cfg.particle_radius)
    dlo, dhi = (np.asarray(b, dtype=np.float64) for b in (scene.domain.min, scene.domain.max))
    n_obstacles = len(scene.obstacles)
    fluid = tests = lattice = 0.0
    for k, f in enumerate(scene.fluids):
        lo, hi = shape_bounds(f)
        if isinstance(f, BoxShape):
            points = _lattice(lo, hi, spacing)
            fluid += points
        else:
            points = _lattice(lo, hi, spacing, np.ceil)
            fluid += points * (math.pi / 6.0 if isinstance(f, SphereShape) else 1.0)
        lattice = max(lattice, points)
        tests += points * (1 + n_obstacles + k)
    boundary = 0.0
    if scene.domain.walls:
        layers = max(1.0, math.ceil(support / spacing - 0.5 + 1e-4))
        with np.errstate(over="ignore", invalid="ignore"):
            inside = np.maximum(np.round((dhi - dlo) / spacing), 1.0)
            boundary += float(np.prod(inside + 2 * layers) - np.prod(inside))
    for k, o in enumerate(scene.obstacles):
        lo, hi = shape_bounds(o)
        points = _lattice(lo - 1.5 * spacing, hi + 1.5 * spacing, spacing, np.ceil)  # the shell's lattice
        boundary += min(_surface(o, lo, hi) * support, float(np.prod(hi - lo))) / spacing**3
        lattice = max(lattice, points)
        tests += points * (1 + k + int(scene.domain.walls))
    cells = _lattice(dlo - support, dhi + support, support, np.ceil)
    return SPHEstimate(fluid, boundary, 2.0 * cells, lattice, tests)


def _count(x: float) -> str:
    return f"{x:,.0f}" if x < 1e12 else f"{x:.2g}"


def check_sph_scene(scene: Scene, device: str) -> SPHEstimate:
    """Refuse (SceneError) an SPH scene beyond the device's memory or the sampling's work limit."""
    est = estimate(scene)
    r = scene.solver.particle_radius
    avail = available_memory(device)
    if not est.bytes <= MEMORY_SHARE * avail:
        raise SceneError(
            f"solver.particle_radius: at {r:g} the scene needs about {_count(est.fluid)} fluid and "
            f"{_count(est.boundary)} boundary particles and {_count(est.cells)} grid cells, about "
            f"{est.bytes / 2**30:.3g} GiB, more than {int(MEMORY_SHARE * 100)} % of the {avail / 2**30:.1f} GiB "
            f"of '{device}'; use a larger particle_radius or a smaller domain"
        )
    if not est.tests <= MAX_SAMPLING_TESTS:
        raise SceneError(
            f"solver.particle_radius: at {r:g} sampling the scene's {len(scene.fluids)} fluid volumes and "
            f"{len(scene.obstacles)} obstacles would take about {_count(est.tests)} point-shape tests, more "
            f"than {MAX_SAMPLING_TESTS:.0e}; use a larger particle_radius or fewer shapes"
        )
    return est
