"""SPH steps as functions over state they are given (no solver object).

Every step takes

- ``particles``: any object with ``x, v`` (vec3 arrays), ``xf, vf`` (their flat float
  views), ``mass`` and ``n`` (:class:`embrun.particles.ParticleSet`, or an SPH solver);
- a :class:`Span`, the particles ``[start, start + count)`` the step updates; the others
  take part in the sums as they are (positions and velocities held fixed);
- the neighbour lists (:class:`~embrun.sph.fluid_neighbours.FluidNeighbours`), the
  :class:`~embrun.sph.boundary.Boundary`, the per-particle :class:`SPHFields`, the
  :class:`SPHParams` and the device.

A span over all particles launches exactly what a whole-domain solver does (same kernels,
same sizes, split over CPU threads by ``embrun.launch.launch(..., gather=True)``); a span that starts past 0 is one
launch of ``count`` threads from ``start``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from embrun.launch import launch
from embrun.sph.boundary import Boundary
from embrun.sph.fluid_neighbours import FluidNeighbours
from embrun.sph.forces import drift, kick, non_pressure_accel
from embrun.sph.kernel_params import SPHParams, Viscosity


@dataclass(frozen=True)
class Span:
    """The particles ``[start, start + count)`` of a set."""

    start: int
    count: int

    @classmethod
    def all(cls, n: int) -> Span:
        return cls(0, int(n))

    @property
    def stop(self) -> int:
        return self.start + self.count

    def covers(self, n: int) -> bool:
        """Whether the span holds all of the first n particles."""
        return self.start == 0 and self.count >= n


def launch_span(kernel, span: Span, inputs: list, device: str) -> None:
    """Launch a gather kernel (first parameter ``start``) over the particles of ``span``."""
    if span.start == 0:
        launch(kernel, span.count, inputs, device, gather=True)
    elif span.count > 0:
        wp.launch(kernel, dim=span.count, inputs=[span.start, *inputs], device=device)


@dataclass
class SPHFields:
    """Per-particle arrays of one step: density, boundary gradient sum (Akinci 2012),
    acceleration, a per-particle error (the solves' and the statistics'), and a one-entry
    sum for device reductions."""

    rho: wp.array
    gb: wp.array
    accel: wp.array
    err: wp.array
    sum_out: wp.array

    @classmethod
    def allocate(cls, n: int, device: str) -> SPHFields:
        return cls(
            rho=wp.zeros(n, dtype=float, device=device),
            gb=wp.zeros(n, dtype=wp.vec3, device=device),
            accel=wp.zeros(n, dtype=wp.vec3, device=device),
            err=wp.zeros(n, dtype=float, device=device),
            sum_out=wp.zeros(1, dtype=float, device=device),
        )


def span_mean(values: wp.array, span: Span, sum_out: wp.array, device: str) -> float:
    """Average of ``values`` over the span (one host sync). On the CPU a NumPy sum over the
    array's own memory (far cheaper there than a device reduction); on a GPU a device sum
    and a 4-byte copy."""
    if span.count <= 0:
        return 0.0
    if device == "cpu":
        return float(values.numpy()[span.start:span.stop].sum(dtype=np.float64)) / span.count
    wp.utils.array_sum(values[span.start:span.stop], out=sum_out)
    return float(sum_out.numpy()[0]) / span.count


def span_max(values: wp.array, span: Span) -> float:
    """Largest entry of ``values`` over the span."""
    return float(np.max(values.numpy()[span.start:span.stop])) if span.count > 0 else 0.0


def find_neighbours(particles, grid, nbrs: FluidNeighbours, params: SPHParams, fields: SPHFields,
                    with_divergence: bool = False) -> None:
    """Re-sort all particles by cell (``particles.reorder``: a ParticleSet carries its ids and
    registered attributes along), build the lists and the fluid density (and the fluid
    velocity divergence)."""
    n = particles.n
    grid.build(particles.x, n)
    particles.reorder(grid)
    nbrs.build(grid, particles.x, particles.mass, n, params.H, params.kind, fields.rho,
               particles.vf if with_divergence else None)


def add_boundary(particles, boundary: Boundary, nbrs: FluidNeighbours, fields: SPHFields) -> None:
    """Boundary density and gradient sums (Akinci 2012), over all particles."""
    boundary.add_sums(particles.x, particles.n, fields.rho, fields.gb, nbrs.total)


def viscosity_args(boundary: Boundary, params: SPHParams) -> list:
    """The :class:`~embrun.sph.kernel_params.Viscosity` launch arguments."""
    return Viscosity.pack(bgrid=boundary.grid.info, xb=boundary.x, psi=boundary.psi, nb=boundary.n, H=params.H,
                          kind=params.kind, nu=params.nu, nu_b=params.nu_b, gravity=params.gravity)


def compute_non_pressure(particles, span: Span, nbrs: FluidNeighbours, boundary: Boundary, params: SPHParams,
                         fields: SPHFields, device: str) -> None:
    """accel = gravity + viscosity over the span."""
    launch_span(non_pressure_accel, span,
                [particles.xf, particles.vf, fields.rho, *nbrs.args, params.rho0, *viscosity_args(boundary, params),
                 fields.accel], device)


def kick_step(particles, span: Span, fields: SPHFields, dt: float, device: str) -> None:
    """v += dt accel over the span (symplectic Euler, velocity half)."""
    launch_span(kick, span, [particles.v, fields.accel, float(dt)], device)


def drift_step(particles, span: Span, dt: float, lo: wp.vec3, hi: wp.vec3, device: str) -> None:
    """x += dt v over the span, clamped into the domain lo..hi."""
    launch_span(drift, span, [particles.x, particles.v, float(dt), lo, hi], device)
