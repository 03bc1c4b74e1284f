"""The parameter groups of the SPH kernels, each declared once (see :mod:`embrun.param_groups`).

A kernel or ``@wp.func`` decorated with ``flatten_groups`` names a group as one
parameter (``lists: NeighbourLists``) and reads its fields as ``lists.count``; Warp sees
plain top-level parameters. Launches pass each group's values with ``Group.pack``
(:attr:`FluidNeighbours.args <embrun.sph.fluid_neighbours.FluidNeighbours.args>` for the
lists).
"""

from __future__ import annotations

import warp as wp

from embrun.neighbors import GridInfo
from embrun.param_groups import ParamGroup


class ListPlanes(ParamGroup):
    """What the list build writes: per particle its entry count, and per slot a neighbour
    index and m_j grad W_ij as three component planes (the build takes the stride apart)."""

    count: wp.array(dtype=wp.int32)
    index: wp.array(dtype=wp.int32)
    gx: wp.array(dtype=float)
    gy: wp.array(dtype=float)
    gz: wp.array(dtype=float)


class NeighbourLists(ListPlanes):
    """Fluid neighbour lists (:mod:`embrun.sph.fluid_neighbours`): the planes and their stride
    ``cap``; particle i's entries are slots ``i * cap .. i * cap + count[i]``."""

    cap: int


class ListSums(ParamGroup):
    """What the list build writes per particle besides the lists: the fluid density, the
    alpha factor's sums and the neighbour count (fluid, uncut; the boundary adds its own)."""

    rho: wp.array(dtype=float)
    grad_sum: wp.array(dtype=wp.vec3)
    grad_sq: wp.array(dtype=float)
    total: wp.array(dtype=wp.int32)


class BoundarySums(ParamGroup):
    """What the boundary pass adds per fluid particle: density, psi-weighted kernel
    gradient, neighbour count."""

    rho: wp.array(dtype=float)
    gb: wp.array(dtype=wp.vec3)
    count: wp.array(dtype=wp.int32)


class SPHParams(ParamGroup):
    """What the SPH steps read besides arrays: support H, kernel id, rest density, fluid and
    boundary viscosity, gravity, the walls' pressure (a solver holds one instance)."""

    H: float
    kind: int
    rho0: float
    nu: float
    nu_b: float
    gravity: wp.vec3
    #: 1: the walls' hydrostatic pressure (sph/wall_pressure.py), 0: mirrored pressure only
    hydrostatic: int


class Viscosity(ParamGroup):
    """The boundary and material inputs of the viscosity (:func:`embrun.sph.forces.non_pressure`,
    which takes rho0 beside them): the boundary particles' grid, positions, psi and count,
    support, kernel id, fluid and boundary viscosity, gravity."""

    bgrid: GridInfo
    xb: wp.array(dtype=wp.vec3)
    psi: wp.array(dtype=float)
    nb: int
    H: float
    kind: int
    nu: float
    nu_b: float
    gravity: wp.vec3


class SolveState(ParamGroup):
    """What every DFSPH solve kernel reads: the velocities (flat float view), density,
    boundary gradient, lists, fluid + boundary neighbour count, dt, rho0, with_density (1:
    constant-density solve, 0: divergence-free solve) and min_nb (particles with fewer
    neighbours are left out)."""

    vf: wp.array(dtype=float)
    rho: wp.array(dtype=float)
    gb: wp.array(dtype=wp.vec3)
    lists: NeighbourLists
    total: wp.array(dtype=wp.int32)
    dt: float
    rho0: float
    with_density: int
    min_nb: int


class SurfaceTension(ParamGroup):
    """The constants of the surface tension (:mod:`embrun.sph.surface_tension`): support H,
    rest density rho0 (of the correction K_ij) and Akinci's coefficient gamma."""

    H: float
    rho0: float
    gamma: float


class BoundaryParticles(ParamGroup):
    """The boundary particles as a kernel loops over them: their grid, positions, psi (rest
    mass) and count."""

    bgrid: GridInfo
    xb: wp.array(dtype=wp.vec3)
    psi: wp.array(dtype=float)
    nb: int


class Adhesion(ParamGroup):
    """The inputs of the adhesion to solids (:mod:`embrun.sph.surface_tension`): the boundary
    particles, support H and Akinci's beta."""

    b: BoundaryParticles
    H: float
    beta: float
