"""Scene schema (pydantic) and loading from JSON or TOML.

A Scene is one validated description of a run. Bad input is refused before any
work starts with a :class:`SceneError` naming the field and what is allowed.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from embrun.geometry.motion import RigidMotion
from embrun.scene_fields import (
    NUMBER_RULES,
    AngularVelocity,
    Density,
    Duration,
    Gravity,
    Length,
    Point,
    Scale,
    Velocity,
    Viscosity,
)
from embrun.scene_limits import SceneLimitError, check_depth, check_file_size, unique_keys

Vec3 = tuple[float, float, float]
PositiveFloat = Annotated[float, Field(gt=0)]
#: most fluid volumes, and most obstacles, of one scene
MAX_SHAPES = 1000


class SceneError(ValueError):
    """A scene that cannot be run: malformed file, bad field, impossible geometry."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, **NUMBER_RULES)


# --------------------------------------------------------------------------- shapes


class BoxShape(_Model):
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


class SphereShape(_Model):
    shape: Literal["sphere"] = "sphere"
    center: Point
    radius: Length

    def bounds(self) -> tuple[Vec3, Vec3]:
        c, r = self.center, self.radius
        return (c[0] - r, c[1] - r, c[2] - r), (c[0] + r, c[1] + r, c[2] + r)


class MeshShape(_Model):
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


class _Motion(_Model):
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


# --------------------------------------------------------------------------- parts


class Domain(_Model):
    """The simulation box. With ``walls`` its six faces are solid."""

    min: Point = (0.0, 0.0, 0.0)
    max: Point = (1.0, 1.0, 1.0)
    walls: bool = True

    @model_validator(mode="after")
    def _positive_size(self) -> Domain:
        if any(hi <= lo for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(f"domain max {self.max} must be greater than min {self.min} on every axis")
        return self


class Material(_Model):
    rest_density: Density = 1000.0
    #: kinematic viscosity in m^2/s used by the Laplacian viscosity term
    viscosity: Viscosity = 0.001
    #: kinematic viscosity against solids (0: free-slip walls, as SPlisHSPlasH's default)
    boundary_viscosity: Viscosity = 0.0


class _SPHSolver(_Model):
    particle_radius: PositiveFloat = 0.01
    kernel: Literal["cubic", "wendland", "poly6", "spiky"] = "cubic"
    #: kernel support = support_factor x particle radius (SPlisHSPlasH uses 4)
    support_factor: Annotated[float, Field(gt=2, le=8)] = 4.0
    #: CFL factor lambda: dt = lambda * particle diameter / max speed
    cfl: Annotated[float, Field(gt=0, le=1)] = 0.4
    max_dt: PositiveFloat = 0.005
    min_dt: PositiveFloat = 1e-6

    @model_validator(mode="after")
    def _dt_order(self) -> _SPHSolver:
        if self.min_dt > self.max_dt:
            raise ValueError(f"min_dt {self.min_dt} must not exceed max_dt {self.max_dt}")
        return self


class WCSPHSolver(_SPHSolver):
    type: Literal["wcsph"] = "wcsph"
    #: Tait stiffness k in Pa; None derives it from a speed of sound of 10x the
    #: largest expected speed (sqrt(2 g H))
    stiffness: PositiveFloat | None = None
    exponent: Annotated[float, Field(ge=1, le=10)] = 7.0


class DFSPHSolver(_SPHSolver):
    type: Literal["dfsph"] = "dfsph"
    #: average density error tolerance of the constant-density solve (0.05 %)
    max_density_error: PositiveFloat = 0.0005
    #: divergence error tolerance of the divergence-free solve (0.1 %), per second
    max_divergence_error: PositiveFloat = 0.001
    min_iterations: Annotated[int, Field(ge=0)] = 2
    max_iterations: Annotated[int, Field(ge=1)] = 100
    divergence_solve: bool = True


class FLIPSolver(_Model):
    type: Literal["flip"] = "flip"
    #: grid cell size in metres; or give ``resolution`` (cells along the longest axis)
    cell_size: PositiveFloat | None = None
    resolution: Annotated[int, Field(ge=4, le=1024)] | None = None
    transfer: Literal["pic", "flip", "blend", "apic"] = "blend"
    flip_ratio: Annotated[float, Field(ge=0, le=1)] = 0.97
    particles_per_cell: Annotated[int, Field(ge=1, le=64)] = 8
    #: CFL number in cells per step
    cfl: PositiveFloat = 1.5
    max_dt: PositiveFloat = 0.01
    pressure_tolerance: PositiveFloat = 1e-3
    preconditioner: Literal["multigrid", "jacobi"] = "multigrid"
    max_cg_iterations: Annotated[int, Field(ge=1)] = 500
    reseed: bool = True

    @model_validator(mode="after")
    def _one_resolution(self) -> FLIPSolver:
        if (self.cell_size is None) == (self.resolution is None):
            raise ValueError("give exactly one of cell_size or resolution")
        return self


SolverConfig = Annotated[WCSPHSolver | DFSPHSolver | FLIPSolver, Field(discriminator="type")]

ATTRIBUTES = ("position", "velocity", "density", "pressure", "id", "mass", "kind")


class Output(_Model):
    fps: Annotated[float, Field(gt=0, le=1000)] = 30.0
    end_time: Duration = 2.0
    #: per-particle attributes written to each frame (position always)
    attributes: list[Literal["position", "velocity", "density", "pressure", "id", "mass", "kind"]] = [
        "position",
        "velocity",
        "density",
    ]
    #: full solver state every N frames (for --resume); 0 disables checkpoints
    checkpoint_every: Annotated[int, Field(ge=0)] = 10


class Scene(_Model):
    name: str = "scene"
    up_axis: Literal["y", "z"] = "y"
    domain: Domain = Domain()
    gravity: Gravity = (0.0, -9.81, 0.0)
    material: Material = Material()
    fluids: Annotated[list[FluidVolume], Field(min_length=1, max_length=MAX_SHAPES)]
    obstacles: Annotated[list[Obstacle], Field(max_length=MAX_SHAPES)] = []
    solver: SolverConfig = DFSPHSolver()
    output: Output = Output()

    @model_validator(mode="after")
    def _fluid_in_domain(self) -> Scene:
        lo, hi = self.domain.min, self.domain.max
        for k, f in enumerate(self.fluids):
            if isinstance(f, MeshShape):
                continue  # checked once the mesh is loaded (geometry.check_scene_geometry)
            flo, fhi = f.bounds()
            if any(a < b - 1e-9 for a, b in zip(flo, lo, strict=True)) or any(
                a > b + 1e-9 for a, b in zip(fhi, hi, strict=True)
            ):
                raise ValueError(
                    f"fluids.{k} ({f.shape}, bounds {flo}..{fhi}) lies outside the domain {lo}..{hi}"
                )
        return self

    @field_validator("obstacles", mode="before")
    @classmethod
    def _shapes_are_obstacles(cls, value: Any) -> Any:
        """Plain shapes (BoxShape, SphereShape, MeshShape objects) are obstacles at rest."""
        if isinstance(value, list):
            return [o.model_dump() if isinstance(o, _Model) else o for o in value]
        return value

    @model_validator(mode="after")
    def _moving_obstacles_need_flip(self) -> Scene:
        for k, o in enumerate(self.obstacles):
            if o.moving and self.solver.type != "flip":
                field = "velocity" if any(v != 0.0 for v in o.velocity) else "angular_velocity"
                raise ValueError(
                    f"obstacles.{k}.{field}: moving obstacles need solver.type = 'flip' "
                    f"(the {self.solver.type} boundary is static); set velocity and angular_velocity to "
                    "[0, 0, 0] or use flip"
                )
        return self

    # Paths in mesh shapes are relative to the scene file; load_scene rewrites them.


# --------------------------------------------------------------------------- loading


#: pydantic error types that say a value has the wrong type (their message names the value)
_TYPE_ERRORS = ("float_type", "int_type", "bool_type", "string_type", "finite_number", "tuple_type", "list_type")


def _shown(value: Any) -> str:
    text = f"the string {value!r}" if isinstance(value, str) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _format_validation_error(err: ValidationError, source: str) -> str:
    lines = [f"{source}: invalid scene"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown field"
        elif e["type"] == "union_tag_invalid":
            msg = f"{msg}"
        elif e["type"] in _TYPE_ERRORS:
            msg = f"{msg}, got {_shown(e['input'])}"
        lines.append(f"  {loc}: {msg}")
    return "\n".join(lines)


def _parse_value(text: str) -> Any:
    """Parse an override value: JSON when it parses (numbers, lists, true), else a string."""
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return text
    except ValueError as e:  # an integer of more digits than Python converts
        raise SceneError(f"--set value '{text[:40]}...': a number too long to read "
                         f"({str(e).partition(':')[0]})") from None


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``key.sub=value`` overrides (list items by index) to a raw scene dict."""
    data = json.loads(json.dumps(data))
    for item in overrides:
        if "=" not in item:
            raise SceneError(f"--set '{item}': expected key=value, e.g. solver.particle_radius=0.01")
        key, _, raw = item.partition("=")
        parts = [p for p in key.strip().split(".") if p]
        if not parts:
            raise SceneError(f"--set '{item}': empty key")
        node: Any = data
        for depth, p in enumerate(parts[:-1]):
            path = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                if not p.isdigit() or int(p) >= len(node):
                    raise SceneError(f"--set '{item}': {path} is not an index of a {len(node)}-item list")
                node = node[int(p)]
            else:
                node = node.setdefault(p, {})
            if not isinstance(node, dict | list):
                raise SceneError(f"--set '{item}': {path} is a value, not a section")
        last = parts[-1]
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise SceneError(f"--set '{item}': {last} is not an index of a {len(node)}-item list")
            node[int(last)] = _parse_value(raw)
        else:
            node[last] = _parse_value(raw)
    return data


def read_scene_dict(path: str | Path) -> dict[str, Any]:
    """Read a JSON or TOML scene file into a dict, with a clear error when malformed."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"scene file '{p}' does not exist")
    suffix = p.suffix.lower()
    if suffix not in (".json", ".toml"):
        raise SceneError(f"scene file '{p}': unknown format '{suffix}'; allowed: .json, .toml")
    try:
        check_file_size(p.stat().st_size)
        text = p.read_text(encoding="utf-8", errors="replace")
        if suffix == ".toml":
            data = tomllib.loads(text)
        else:
            data = json.loads(text, object_pairs_hook=unique_keys)
        check_depth(data)
    except json.JSONDecodeError as e:
        raise SceneError(f"scene file '{p}': malformed JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"scene file '{p}': malformed TOML: {e}") from None
    except SceneLimitError as e:
        raise SceneError(f"scene file '{p}': {e}") from None
    except RecursionError:
        raise SceneError(f"scene file '{p}': nested too deeply (a scene nests a few levels)") from None
    except ValueError as e:  # an integer of more digits than Python converts
        raise SceneError(f"scene file '{p}': a number too long to read ({str(e).partition(':')[0]})") from None
    if not isinstance(data, dict):
        raise SceneError(f"scene file '{p}': the top level must be an object/table")
    return data


def _resolve_mesh_paths(data: dict[str, Any], base: Path) -> None:
    for section in ("fluids", "obstacles"):
        items = data.get(section)
        for item in items if isinstance(items, list) else []:  # anything else: the schema refuses it
            if isinstance(item, dict) and item.get("shape") == "mesh" and isinstance(item.get("path"), str):
                mp = Path(item["path"])
                if not mp.is_absolute():
                    item["path"] = str((base / mp).resolve())


def scene_from_dict(data: dict[str, Any], source: str = "scene", check_geometry: bool = True) -> Scene:
    """Validate a raw dict into a Scene (and, by default, check its meshes and overlaps)."""
    try:
        check_depth(data)
        scene = Scene.model_validate(data)
    except SceneLimitError as e:
        raise SceneError(f"{source}: {e}") from None
    except ValidationError as e:
        raise SceneError(_format_validation_error(e, source)) from None
    if check_geometry:
        from embrun.geometry.checks import check_scene_geometry

        check_scene_geometry(scene, source)
    return scene


def load_scene(path: str | Path, overrides: list[str] | None = None, check_geometry: bool = True) -> Scene:
    """Load, override and validate a scene file. Raises SceneError on bad input."""
    p = Path(path)
    data = read_scene_dict(p)
    if overrides:
        data = apply_overrides(data, overrides)
    _resolve_mesh_paths(data, p.parent)
    return scene_from_dict(data, source=str(p), check_geometry=check_geometry)


def json_schema() -> dict[str, Any]:
    """The scene schema as JSON Schema (for editor completion)."""
    return Scene.model_json_schema()
