"""Synthetic Sequences for post-processing tests (no solver needed).

``falling_sphere(path)``: a lattice ball of particles (spacing 2 r) falling freely
under gravity, x(t) = x0 + v0 t - g t^2 / 2, with density, id and mass per particle,
per-step diagnostics in every frame and a box obstacle in the scene.

``hybrid_slab(path)``: frames as the hybrid solver writes them: a layer of band particles on
the rest lattice (spacing 2 r) at the top of a slab of liquid whose coarse grid level set
(``grid_phi``, the whole liquid's, negative below the free surface) fills the rest.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from embrun.io.grid_levelset import encode_levelset
from embrun.io.sequence import Frame, Sequence
from embrun.io.sequence_writer import SequenceMeta, SequenceWriter

G = 9.81


def ball_lattice(center, radius: float, spacing: float) -> np.ndarray:
    """Points of a cubic lattice (spacing) inside the ball, as float32."""
    n = int(np.ceil(radius / spacing)) + 1
    k = np.arange(-n, n + 1) * spacing
    g = np.stack(np.meshgrid(k, k, k, indexing="ij"), -1).reshape(-1, 3)
    g = g[np.einsum("ij,ij->i", g, g) <= radius * radius]
    return (g + np.asarray(center)).astype(np.float32)


def falling_sphere(path: str | Path, frames: int = 4, particle_radius: float = 0.01,
                   radius: float = 0.1, fps: float = 30.0, up_axis: str = "y") -> Sequence:
    up = np.array([0.0, 1.0, 0.0]) if up_axis == "y" else np.array([0.0, 0.0, 1.0])
    center = np.array([0.5, 0.5, 0.5]) + 0.2 * up
    x0 = ball_lattice(center, radius, 2 * particle_radius)
    n = len(x0)
    v0 = np.array([0.3, 0.0, -0.2])
    scene = {"name": "falling sphere", "up_axis": up_axis,
             "obstacles": [{"shape": "box", "min": [0.1, 0.0, 0.1], "max": [0.3, 0.15, 0.3]},
                           {"shape": "sphere", "center": [0.75, 0.15, 0.7], "radius": 0.08}]}
    meta = SequenceMeta(scene=scene, solver="synthetic", fps=fps, particle_radius=particle_radius,
                        domain={"min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0]}, up_axis=up_axis,
                        attributes=["position", "velocity", "density", "id", "mass"])
    writer = SequenceWriter.create(path, meta)
    rng = np.random.default_rng(0)
    for i in range(frames):
        t = i / fps
        vel = v0 - G * t * up
        pos = x0 + v0 * t - 0.5 * G * t * t * up
        dts = np.full(3, 1.0 / (3 * fps))
        writer.write_frame(Frame(
            index=i, time=t,
            attributes={
                "position": pos.astype(np.float32),
                "velocity": np.broadcast_to(vel, (n, 3)).astype(np.float32)
                + rng.normal(0, 0.01, (n, 3)).astype(np.float32),
                "density": (1000.0 + rng.normal(0, 2.0, n)).astype(np.float32),
                "id": np.arange(n, dtype=np.int32),
                "mass": np.full(n, 1000.0 * (2 * particle_radius) ** 3, dtype=np.float32),
            },
            steps={"time": t - dts[::-1].cumsum() + dts[0], "dt": dts,
                   "pressure_iterations": np.array([3, 4, 5]),
                   "density_error": np.array([4e-4, 3e-4, 5e-4])},
            step=3 * i))
    return writer.sequence()


@dataclass(frozen=True)
class HybridSlab:
    """The geometry of :func:`hybrid_slab`: the liquid is the box ``lower`` .. ``upper``
    (its top is the free surface), the band the part of it above ``band_bottom``."""

    lower: np.ndarray
    upper: np.ndarray
    band_bottom: float
    particle_radius: float

    @property
    def volume(self) -> float:
        return float(np.prod(self.upper - self.lower))


def hybrid_slab(path: str | Path, frames: int = 1, particle_radius: float = 0.01, cells: int = 5,
                depth_cells: int = 4, band_layers: int = 4, coarse_factor: int = 4,
                fps: float = 30.0) -> tuple[Sequence, HybridSlab]:
    """A Sequence of ``frames`` identical hybrid frames: ``cells`` x ``depth_cells`` x ``cells``
    coarse cells (``coarse_factor`` particle diameters each) of liquid from y = 0, its free
    surface a quarter cell below the grid's top, ``band_layers`` layers of band particles
    under it. The grid's level set is y - surface (liquid below, across the whole grid)."""
    s = 2.0 * particle_radius
    dx = coarse_factor * s
    lower = np.array([0.1, 0.0, 0.1])
    shape = (cells, depth_cells, cells)
    top = lower[1] + depth_cells * dx - 0.25 * dx
    centres = [lower[a] + dx * (np.arange(shape[a]) + 0.5) for a in range(3)]
    phi = np.broadcast_to(centres[1][None, :, None] - top, shape)
    n = int(round(cells * dx / s))
    k = lower[0] + s * (np.arange(n) + 0.5)
    ys = top - s * (np.arange(band_layers) + 0.5)
    band = np.stack(np.meshgrid(k, ys, k + (lower[2] - lower[0]), indexing="ij"), -1).reshape(-1, 3)
    m = len(band)
    meta = SequenceMeta(scene={"name": "hybrid slab"}, solver="hybrid", fps=fps,
                        particle_radius=particle_radius,
                        domain={"min": [0.0, 0.0, 0.0], "max": [0.2 + cells * dx, 1.2 * depth_cells * dx,
                                                                0.2 + cells * dx]},
                        up_axis="y", attributes=["position", "velocity", "id"])
    writer = SequenceWriter.create(path, meta)
    for i in range(frames):
        writer.write_frame(Frame(
            index=i, time=i / fps,
            attributes={"position": band.astype(np.float32), "velocity": np.zeros((m, 3), np.float32),
                        "id": np.arange(m, dtype=np.int64)},
            steps={"dt": np.full(2, 0.5 / fps), **encode_levelset(phi, lower + 0.5 * dx, dx)},
            step=2 * i))
    upper = np.array([lower[0] + n * s, top, lower[2] + n * s])
    return writer.sequence(), HybridSlab(lower, upper, top - band_layers * s, particle_radius)
