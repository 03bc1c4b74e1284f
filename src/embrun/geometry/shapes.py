"""The shapes a scene is made of (pydantic models): boxes, spheres and triangle meshes as
fluid volumes and obstacles (with their rigid motion), and the domain box.

The geometry modules (signed distances, sampling, checks) work on these; the scene
(:mod:`embrun.scene`) composes them.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from embrun.geometry.motion import RigidMotion
from embrun.scene_fields import AngularVelocity, Duration, Length, Point, Scale, Velocity
from embrun.schema import SchemaModel, Vec3


class BoxShape(SchemaModel):
    shape: Literal["box"] = "box"
    min: Point
    max: Point

    @model_validator(mode="after")
    def _positive_size(self) -> BoxShape:
        if any(hi <= lo for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(f"box max {self.max} must be greater than min {self.min} on every axis")
        return self

    def bounds(self) -> tuple[Vec3, Vec3]:
        return self.min, self.max


class SphereShape(SchemaModel):
    shape: Literal["sphere"] = "sphere"
    center: Point
    radius: Length

    def bounds(self) -> tuple[Vec3, Vec3]:
        c, r = self.center, self.radius
        return (c[0] - r, c[1] - r, c[2] - r), (c[0] + r, c[1] + r, c[2] + r)


class MeshShape(SchemaModel):
    """A closed triangle mesh (OBJ, STL or PLY), scaled then translated."""

    shape: Literal["mesh"] = "mesh"
    path: str
    scale: Scale = 1.0
    translate: Point = (0.0, 0.0, 0.0)


class FluidBox(BoxShape):
    velocity: Velocity = (0.0, 0.0, 0.0)


class FluidSphere(SphereShape):
    velocity: Velocity = (0.0, 0.0, 0.0)


class FluidMesh(MeshShape):
    velocity: Velocity = (0.0, 0.0, 0.0)


class _Motion(SchemaModel):
    """An obstacle's rigid motion: a constant ``velocity`` (m/s) and ``angular_velocity``
    (rad/s, about ``pivot``: by default the centre of the obstacle's bounds) from t = 0 until
    ``stop_time`` (s; None: it never stops), then at rest (see embrun.geometry.motion).
    Moving obstacles need the FLIP solver (the SPH boundary particles are static)."""

    velocity: Velocity = Field((0.0, 0.0, 0.0),
                               description="translation velocity in m/s, magnitude at most 1000 (FLIP only)")
    angular_velocity: AngularVelocity = Field(
        (0.0, 0.0, 0.0), description="angular velocity in rad/s about the pivot, magnitude at most 1000 (FLIP only)")
    pivot: Point | None = Field(None, description="the point it rotates about, at t = 0 (none: its bounds' centre)")
    stop_time: Duration | None = Field(None, description="time in s the obstacle stops at, at most 1e5 (none: never)")

    @property
    def moving(self) -> bool:
        return any(v != 0.0 for v in (*self.velocity, *self.angular_velocity))

    def motion(self, bounds_centre) -> RigidMotion:
        """The motion, its pivot defaulting to ``bounds_centre`` (the obstacle's bounds' centre)."""
        pivot = tuple(self.pivot) if self.pivot is not None else tuple(float(c) for c in bounds_centre)
        return RigidMotion(tuple(self.velocity), tuple(self.angular_velocity), pivot, self.stop_time)

    def displacement(self, t: float) -> tuple[float, float, float]:
        """How far the pivot has moved at time t."""
        te = RigidMotion(stop_time=self.stop_time).elapsed(t)
        return tuple(float(v) * te for v in self.velocity)


class ObstacleBox(BoxShape, _Motion):
    pass


class ObstacleSphere(SphereShape, _Motion):
    pass


class ObstacleMesh(MeshShape, _Motion):
    pass


FluidVolume = Annotated[FluidBox | FluidSphere | FluidMesh, Field(discriminator="shape")]
Obstacle = Annotated[ObstacleBox | ObstacleSphere | ObstacleMesh, Field(discriminator="shape")]


class Domain(SchemaModel):
    """The simulation box. With ``walls`` its six faces are solid."""

    min: Point = (0.0, 0.0, 0.0)
    max: Point = (1.0, 1.0, 1.0)
    walls: bool = True

    @model_validator(mode="after")
    def _positive_size(self) -> Domain:
        if any(hi <= lo for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(f"domain max {self.max} must be greater than min {self.min} on every axis")
        return self
