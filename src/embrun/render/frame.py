"""One preview image: domain box, obstacles, particles (coloured by speed) or surface mesh.

For a frame holding a grid level set (the hybrid solver's), the particle image also draws the
grid's liquid: its coarse surface at the depth the surface meshes take it from
(:func:`embrun.post.surface.levelset_mesh`), in the water colour (frames hold no grid
velocity), under the band's particles."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import TypeAdapter

from embrun.geometry.motion import RigidMotion
from embrun.io.grid_levelset import decode_levelset
from embrun.io.sequence import Frame
from embrun.io.surface_mesh import SurfaceMesh
from embrun.particles import ParticleKind
from embrun.post.surface import SurfaceParams, levelset_mesh
from embrun.render.camera import Camera, box_corners
from embrun.render.raster import Canvas
from embrun.render.text import draw_colorbar, draw_text
from embrun.scene import Obstacle

WATER = (0.30, 0.58, 0.92)
OBSTACLE = (0.62, 0.60, 0.56)
OUTLINE = (0.70, 0.72, 0.76)
TOP, BOTTOM = np.array([0.17, 0.18, 0.21]), np.array([0.07, 0.07, 0.09])
BOX_EDGES = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
             (0, 4), (1, 5), (2, 6), (3, 7)]
BOX_TRIS = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                     [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def background(width: int, height: int) -> np.ndarray:
    """The empty image (H, W, 3) float: a dark vertical gradient."""
    t = np.linspace(0.0, 1.0, height)[:, None, None]
    return np.broadcast_to((1 - t) * TOP + t * BOTTOM, (height, width, 3)).astype(np.float32)


def uv_sphere(center, radius: float, n_lat: int = 12, n_lon: int = 24):
    th = np.linspace(0.0, np.pi, n_lat + 1)
    ph = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    i = np.arange(n_lat)[:, None] * n_lon
    j = np.arange(n_lon)[None, :]
    a, b = i + j, i + (j + 1) % n_lon
    c, d = a + n_lon, b + n_lon
    tris = np.concatenate([np.stack([a, c, b], -1), np.stack([b, c, d], -1)], 0).reshape(-1, 3)
    return np.asarray(center) + radius * v, tris


@dataclass
class ObstacleMesh:
    """An obstacle's triangles as placed in the scene and its rigid motion."""

    vertices: np.ndarray
    triangles: np.ndarray
    motion: RigidMotion | None = None

    def vertices_at(self, t: float) -> np.ndarray:
        return self.vertices if self.motion is None else self.motion.place(self.vertices, t)


def _motion(ob: dict[str, Any]) -> RigidMotion:
    """The rigid motion of a box or sphere obstacle of a Sequence's scene (a dict)."""
    shape = TypeAdapter(Obstacle).validate_python(ob)
    lo, hi = shape.bounds()
    return shape.motion(0.5 * (np.asarray(lo) + np.asarray(hi)))


def obstacle_meshes(scene: dict[str, Any]) -> list[ObstacleMesh]:
    """Boxes and spheres of the scene's obstacles as triangle meshes (mesh obstacles are
    not drawn: their files may not travel with the Sequence)."""
    out = []
    for ob in (scene or {}).get("obstacles", []) or []:
        if ob.get("shape") == "box":
            verts, tris = box_corners(np.asarray(ob["min"]), np.asarray(ob["max"])), BOX_TRIS
        elif ob.get("shape") == "sphere":
            verts, tris = uv_sphere(ob["center"], float(ob["radius"]))
        else:
            continue
        out.append(ObstacleMesh(verts, tris, _motion(ob)))
    return out


@dataclass
class View:
    """What stays fixed over a video: camera, domain box, obstacles, colour scale."""

    camera: Camera
    lo: np.ndarray
    hi: np.ndarray
    obstacles: list[ObstacleMesh]
    particle_radius: float
    speed_max: float
    cmap: Any

    def lights(self) -> tuple[np.ndarray, np.ndarray]:
        """Light direction in world and in view (right, up, towards camera) coordinates."""
        r, u, f = self.camera.basis()
        world = -f + 0.9 * u - 0.5 * r
        world /= np.linalg.norm(world)
        return world, np.array([world @ r, world @ u, -(world @ f)])


def visible_particles(frame: Frame) -> np.ndarray:
    """Indices of particles to draw: all but the fictitious ones under the surface."""
    if "kind" in frame:
        return np.flatnonzero(frame["kind"] != int(ParticleKind.FICTITIOUS))
    return np.arange(len(frame))


def render_frame(view: View, frame: Frame | None = None, mesh: SurfaceMesh | None = None,
                 label: str | None = None) -> np.ndarray:
    """An (H, W, 3) uint8 image of ``frame``'s particles, or of ``mesh`` when given (and the
    frame's splash particles, which meshes leave out)."""
    cam = view.camera
    canvas = Canvas(background(cam.width, cam.height))
    light_world, light_view = view.lights()
    corners = box_corners(view.lo, view.hi)
    edges = np.array(BOX_EDGES)
    canvas.lines(cam, corners[edges[:, 0]], corners[edges[:, 1]], OUTLINE)
    t = frame.time if frame is not None else 0.0
    for ob in view.obstacles:
        canvas.triangles(cam, ob.vertices_at(t), ob.triangles, OBSTACLE, light_world)
    if mesh is not None:
        canvas.triangles(cam, mesh.vertices, mesh.triangles, WATER, light_world)
        if frame is not None and "kind" in frame:
            # the fine splash particles of `embrun splash` are not in the mesh: spheres
            fine = np.flatnonzero(frame["kind"] == int(ParticleKind.SPLASH))
            radius = frame["radius"][fine] if "radius" in frame else view.particle_radius
            canvas.spheres(cam, frame.position[fine], radius, np.tile(WATER, (len(fine), 1)), light_view)
    elif frame is not None:
        grid = decode_levelset(frame)
        if grid is not None:
            liquid = levelset_mesh(grid, SurfaceParams().grid_offset * view.particle_radius)
            canvas.triangles(cam, liquid.vertices, liquid.triangles, WATER, light_world)
        idx = visible_particles(frame)
        speed = (np.linalg.norm(frame.velocity[idx], axis=1) if "velocity" in frame
                 else np.zeros(len(idx)))
        colors = view.cmap(np.clip(speed / view.speed_max, 0.0, 1.0))[:, :3]
        radius = frame["radius"][idx] if "radius" in frame else view.particle_radius
        canvas.spheres(cam, frame.position[idx], radius, colors, light_view)
    img = canvas.image().astype(np.float32) / 255.0
    size = max(7.0, cam.height / 40.0)
    if mesh is None and frame is not None:
        draw_colorbar(img, view.cmap, view.speed_max, "speed m/s")
    if frame is not None:
        draw_text(img, f"t = {frame.time:.2f} s", int(0.5 * size), cam.height - int(1.8 * size),
                  size)
    if label:
        draw_text(img, label, int(0.5 * size), int(0.4 * size), 1.3 * size)
    return (np.clip(img, 0, 1) * 255.0 + 0.5).astype(np.uint8)
