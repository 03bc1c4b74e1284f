"""Synthetic Sequences for post-processing tests (no solver needed).

``falling_sphere(path)``: a lattice ball of particles (spacing 2 r) falling freely
under gravity, x(t) = x0 + v0 t - g t^2 / 2, with density, id and mass per particle,
per-step diagnostics in every frame and a box obstacle in the scene.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
