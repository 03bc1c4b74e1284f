"""Surface meshes of a Sequence with splashsurf (pysplashsurf, in-process).

For every frame: SPH colour-field iso-surface by marching cubes (splashsurf), weighted
Laplacian mesh smoothing (Löschner et al. 2023), area-weighted vertex normals and the
particle velocity SPH-interpolated to the vertices. Written atomically as

    OUT/surface/mesh_00000.obj    positions, normals, triangles (any DCC tool)
    OUT/surface/mesh_00000.ply    the same plus per-vertex velocity (vx, vy, vz)
    OUT/surface/surface.json      the parameters used (checked when resuming)

Lengths (smoothing length, cube size, grid offset) are in multiples of the particle radius, as
in splashsurf. Particles of kind SPLASH (the fine particles of `embrun splash`, smaller than the
Sequence's radius) are not meshed: the renderer draws them as spheres; nor are FICTITIOUS ones
(the hybrid solver's heavy particles under its band, inside the grid's liquid).

A frame holding a grid level set (:mod:`embrun.io.grid_levelset`, the hybrid solver's coarse
level set of the whole liquid) is meshed as the union of its particles' liquid and the grid's:
the grid's liquid deeper than ``grid_offset`` below the grid's surface becomes particles on the
rest lattice (spacing 2 r, at rest) in the lattice cells no particle holds, and splashsurf meshes
them all together, so the band and the grid make one closed surface with no sheet where they
meet (the band overlaps the grid's particles by its width less the offset). Near the free
surface the band's particles alone make it: the coarse level set would blur their detail.
A ``displace`` hook
(mesh, frame) -> mesh moves the vertices of each frame's mesh before it is written (the wave
heights of a splash output, applied from :mod:`embrun.splash.surface_waves`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from embrun.errors import SceneError, SequenceError
from embrun.io.export_ply import read_ply
from embrun.io.grid_levelset import NARROW_BAND, GridLevelSet, decode_levelset
from embrun.io.sequence import META_FILE, Frame, Sequence
from embrun.io.surface_mesh import SURFACE_DIR, SurfaceMesh, mesh_file, write_mesh_ply, write_obj
from embrun.particles import ParticleKind
from embrun.post.base import FilePostProcess, Progress

#: moves a frame's mesh (its vertices) before it is written
Displace = Callable[[SurfaceMesh, Frame], SurfaceMesh]


@dataclass
class SurfaceParams:
    smoothing_length: float = 2.0   # x particle radius (kernel support = 2 x this)
    iso: float = 0.6                # iso value of the normalised colour field
    cube_size: float = 0.5          # marching-cubes cell, x particle radius
    mesh_smoothing: int = 20        # weighted Laplacian smoothing iterations
    normal_smoothing: int = 10      # smoothing iterations of the normal field
    grid_offset: float = 4.0        # x particle radius: depth below a grid level set's surface
                                    # from which its liquid is meshed (frames with one only)

    def check(self) -> None:
        if not self.grid_offset >= 0:
            raise SceneError(f"must be >= 0, got {self.grid_offset}", param="grid_offset")
        for name in ("smoothing_length", "iso", "cube_size"):
            if not getattr(self, name) > 0:
                raise SceneError(f"must be > 0, got {getattr(self, name)}", param=name)
        for name in ("mesh_smoothing", "normal_smoothing"):
            if getattr(self, name) < 0:
                raise SceneError(f"must be >= 0, got {getattr(self, name)}", param=name)


#: the kinds of particle a surface is not made of (see the module's docstring)
NOT_MESHED = (int(ParticleKind.SPLASH), int(ParticleKind.FICTITIOUS))


def surface_particles(frame: Frame, particle_radius: float, grid_offset: float
                      ) -> tuple[np.ndarray, np.ndarray | None]:
    """Positions (N, 3) and velocities (None without) of the particles a frame's surface is
    made of: its particles but the SPLASH and FICTITIOUS ones, and for a frame with a grid level
    set the grid's liquid deeper than ``grid_offset`` (x particle radius) as particles on the
    rest lattice where no particle is, at rest (frames hold no grid velocity)."""
    keep = ~np.isin(frame["kind"], NOT_MESHED) if "kind" in frame else slice(None)
    pos = np.asarray(frame.position[keep], dtype=np.float32)
    vel = np.asarray(frame.velocity[keep], dtype=np.float32) if "velocity" in frame else None
    grid = decode_levelset(frame)
    if grid is not None:
        below, reach = grid_offset * particle_radius, NARROW_BAND * grid.dx
        if below >= reach:
            raise SceneError(f"{grid_offset} particle radii ({below:.4g} m) is deeper than a frame's grid "
                             f"level set keeps distances ({NARROW_BAND:g} cells, {reach:.4g} m): the "
                             "grid's liquid would be lost where it is stored as only 'inside'",
                             param="grid_offset")
        extra = grid.liquid_points(2.0 * particle_radius, below, taken=pos)
        pos = np.concatenate([pos, extra])
        if vel is not None:
            vel = np.concatenate([vel, np.zeros_like(extra)])
    return pos, vel


def levelset_mesh(grid: GridLevelSet, below: float = 0.0) -> SurfaceMesh:
    """The surface phi = -``below`` of a grid level set (marching cubes over its cell centres),
    closed where the liquid meets the grid's sides; no normals or velocity."""
    import pysplashsurf

    # splashsurf's marching cubes takes a density (inside above the threshold): -phi, padded
    # with a layer of outside so that the liquid touching the grid's sides is closed there: the
    # padding mirrors its neighbour about the threshold, which puts the closing surface half a
    # cell out, on the grid's side
    values = np.pad(-grid.phi, 1, mode="edge")
    border = np.pad(np.zeros(grid.phi.shape, bool), 1, constant_values=True)
    values[border] = np.minimum(values[border], 2.0 * below - values[border])
    mesh = pysplashsurf.marching_cubes(np.ascontiguousarray(values, dtype=np.float32),
                                       iso_surface_threshold=float(below), cube_size=float(grid.dx),
                                       translation=(grid.origin - grid.dx).tolist())
    return SurfaceMesh(np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.triangles, dtype=np.int64),
                       None, None)


def reconstruct_frame(frame: Frame, particle_radius: float, params: SurfaceParams) -> SurfaceMesh:
    """The surface of one frame's liquid: its particles (all but those of kind SPLASH and
    FICTITIOUS) and the liquid of its grid level set (:func:`surface_particles`)."""
    import pysplashsurf

    pos, vel = surface_particles(frame, particle_radius, params.grid_offset)
    pos = np.ascontiguousarray(pos)
    if len(pos) == 0:
        return SurfaceMesh.empty()
    interp = {}
    if vel is not None:
        interp["velocity"] = np.ascontiguousarray(vel)
    mesh, _ = pysplashsurf.reconstruction_pipeline(
        pos, attributes_to_interpolate=interp, particle_radius=particle_radius,
        smoothing_length=params.smoothing_length, cube_size=params.cube_size,
        iso_surface_threshold=params.iso, compute_normals=True,
        mesh_smoothing_iters=params.mesh_smoothing or None,
        normals_smoothing_iters=params.normal_smoothing or None,
        mesh_smoothing_weights=True,
    )
    attrs = mesh.point_attributes
    vel = attrs.get("velocity")
    return SurfaceMesh(
        vertices=np.asarray(mesh.mesh.vertices, dtype=np.float32),
        triangles=np.asarray(mesh.mesh.triangles, dtype=np.int64),
        normals=np.asarray(attrs["normals"], dtype=np.float32),
        velocity=None if vel is None else np.asarray(vel, dtype=np.float32),
    )


class SurfaceMeshes(FilePostProcess):
    """The post-process: one OBJ and one PLY mesh per frame in ``INPUT/surface``."""

    name = SURFACE_DIR  # its folder, and its parameters file surface.json
    params_type = SurfaceParams

    def __init__(self, params: SurfaceParams | None = None, displace: Displace | None = None) -> None:
        super().__init__(params)
        self.displace = displace

    def process_frame(self, frame: Frame, seq: Sequence) -> SurfaceMesh:
        where = f"frame {frame.index} '{seq.frame_path(frame.index)}'"
        bad = ~np.isfinite(frame.position).all(axis=1)
        if bad.any():
            raise SequenceError(f"{where} cannot be meshed: {int(bad.sum())} of its {len(bad)} particles "
                                f"have non-finite positions (the first is particle {int(np.argmax(bad))})")
        try:
            mesh = reconstruct_frame(frame, seq.particle_radius, self.params)
        except BaseException as e:  # splashsurf's panics derive from BaseException
            if not isinstance(e, RuntimeError) and type(e).__name__ != "PanicException":
                raise
            why = " ".join(line.strip() for line in str(e).split("Stack backtrace")[0].splitlines() if line.strip())
            raise SequenceError(f"{where} cannot be meshed: splashsurf failed: {why}") from None
        return mesh if self.displace is None else self.displace(mesh, frame)

    def run(self, seq: Sequence, *args, **kwargs) -> list[int]:
        radius = seq.particle_radius
        if not (math.isfinite(radius) and radius > 0):
            raise SequenceError(f"'{seq.path / META_FILE}': particle_radius must be finite and > 0, "
                                f"got {radius}; its frames cannot be meshed")
        return super().run(seq, *args, **kwargs)

    def frame_files(self, folder: Path, index: int) -> list[Path]:
        return [mesh_file(folder, index, ".obj"), mesh_file(folder, index, ".ply")]

    def write_outputs(self, result: SurfaceMesh, files: list[Path]) -> None:
        obj, ply = files
        write_mesh_ply(ply, result)
        write_obj(obj, result)

    def frame_done(self, folder: Path, index: int) -> bool:
        if not super().frame_done(folder, index):
            return False
        try:
            read_ply(mesh_file(folder, index, ".ply"))
        except (SequenceError, ValueError):
            return False
        return True


def mesh_sequence(seq: Sequence, params: SurfaceParams | None = None,
                  frames: list[int] | None = None, resume: bool = False,
                  progress: Progress | None = None, displace: Displace | None = None) -> list[int]:
    """Mesh ``frames`` (default all) of ``seq`` into ``seq.path/surface``; return the frames
    meshed now. ``resume`` skips frames whose meshes are already on disk (and requires the
    same parameters). ``progress(done, total, frame_index)`` is called after each frame;
    ``displace`` (mesh, frame) -> mesh, when given, moves each mesh before it is written.
    A missing or corrupt frame raises :class:`SequenceError`; meshes already written stay."""
    return SurfaceMeshes(params, displace).run(seq, frames=frames, resume=resume, progress=progress)
