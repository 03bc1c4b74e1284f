"""Scene schema (pydantic) and loading from JSON or TOML.

A Scene is one validated description of a run. Bad input is refused before any
work starts with a :class:`SceneError` naming the field and what is allowed.
The shapes come from :mod:`embrun.geometry.shapes` (and are importable from here);
the ``solver`` section is one of the registered solvers' config models
(:mod:`embrun.solvers`).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from embrun import solvers
from embrun.errors import SceneError
from embrun.geometry.shapes import (
    BoxShape,
    Domain,
    FluidBox,
    FluidMesh,
    FluidSphere,
    FluidVolume,
    MeshShape,
    Obstacle,
    ObstacleBox,
    ObstacleMesh,
    ObstacleSphere,
    SphereShape,
)
from embrun.schema import PositiveFloat, SchemaModel, SolverSettings, Vec3

__all__ = [
    "ATTRIBUTES",
    "BoxShape",
    "Domain",
    "FluidBox",
    "FluidMesh",
    "FluidSphere",
    "FluidVolume",
    "Material",
    "MeshShape",
    "Obstacle",
    "ObstacleBox",
    "ObstacleMesh",
    "ObstacleSphere",
    "Output",
    "PositiveFloat",
    "Scene",
    "SceneError",
    "SolverConfig",
    "SolverSettings",
    "SphereShape",
    "Vec3",
    "apply_overrides",
    "json_schema",
    "load_scene",
    "read_scene_dict",
    "scene_from_dict",
]

# --------------------------------------------------------------------------- parts


class Material(SchemaModel):
    rest_density: PositiveFloat = 1000.0
    #: kinematic viscosity in m^2/s used by the Laplacian viscosity term
    viscosity: Annotated[float, Field(ge=0)] = 0.001
    #: kinematic viscosity against solids (0: free-slip walls, as SPlisHSPlasH's default)
    boundary_viscosity: Annotated[float, Field(ge=0)] = 0.0


#: the ``solver`` section: one of the registered solvers' config models, by ``type``
SolverConfig = solvers.config_union()

ATTRIBUTES = ("position", "velocity", "density", "pressure", "id", "mass", "kind")


class Output(SchemaModel):
    fps: Annotated[float, Field(gt=0, le=1000)] = 30.0
    end_time: PositiveFloat = 2.0
    #: per-particle attributes written to each frame (position always)
    attributes: list[Literal["position", "velocity", "density", "pressure", "id", "mass", "kind"]] = [
        "position",
        "velocity",
        "density",
    ]
    #: full solver state every N frames (to resume from); 0 disables checkpoints
    checkpoint_every: Annotated[int, Field(ge=0)] = 10


class Scene(SchemaModel):
    name: str = "scene"
    up_axis: Literal["y", "z"] = "y"
    domain: Domain = Domain()
    gravity: Vec3 = (0.0, -9.81, 0.0)
    material: Material = Material()
    fluids: Annotated[list[FluidVolume], Field(min_length=1)]
    obstacles: list[Obstacle] = []
    solver: SolverConfig = solvers.DEFAULT_CONFIG()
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
            return [o.model_dump() if isinstance(o, SchemaModel) else o for o in value]
        return value

    @model_validator(mode="after")
    def _moving_obstacles_supported(self) -> Scene:
        if self.solver.moving_obstacles:
            return self
        movers = solvers.moving_obstacle_solvers()
        for k, o in enumerate(self.obstacles):
            if o.moving:
                field = "velocity" if any(v != 0.0 for v in o.velocity) else "angular_velocity"
                raise ValueError(
                    f"obstacles.{k}.{field}: moving obstacles need solver.type = "
                    f"{' or '.join(repr(n) for n in movers)} (the {self.solver.type} boundary is static); "
                    f"set velocity and angular_velocity to [0, 0, 0] or use {' or '.join(movers)}"
                )
        return self

    # Paths in mesh shapes are relative to the scene file; load_scene rewrites them.


# --------------------------------------------------------------------------- loading


def _format_validation_error(err: ValidationError, source: str) -> str:
    lines = [f"{source}: invalid scene"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown field"
        elif e["type"] == "union_tag_invalid":
            msg = f"{msg}"
        lines.append(f"  {loc}: {msg}")
    return "\n".join(lines)


def _parse_value(text: str) -> Any:
    """Parse an override value: JSON when it parses (numbers, lists, true), else a string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``key.sub=value`` overrides (list items by index) to a raw scene dict."""
    data = json.loads(json.dumps(data))
    for item in overrides:
        if "=" not in item:
            raise SceneError(f"'{item}': expected key=value, e.g. solver.particle_radius=0.01", param="overrides")
        key, _, raw = item.partition("=")
        parts = [p for p in key.strip().split(".") if p]
        if not parts:
            raise SceneError(f"'{item}': empty key", param="overrides")
        node: Any = data
        for depth, p in enumerate(parts[:-1]):
            path = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                if not p.isdigit() or int(p) >= len(node):
                    raise SceneError(f"'{item}': {path} is not an index of a {len(node)}-item list", param="overrides")
                node = node[int(p)]
            else:
                node = node.setdefault(p, {})
            if not isinstance(node, dict | list):
                raise SceneError(f"'{item}': {path} is a value, not a section", param="overrides")
        last = parts[-1]
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise SceneError(f"'{item}': {last} is not an index of a {len(node)}-item list", param="overrides")
            node[int(last)] = _parse_value(raw)
        else:
            node[last] = _parse_value(raw)
    return data


def read_scene_dict(path: str | Path) -> dict[str, Any]:
    """Read a JSON or TOML scene file into a dict, with a clear error when malformed."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"scene file '{p}' does not exist")
    text = p.read_text(encoding="utf-8", errors="replace")
    suffix = p.suffix.lower()
    try:
        if suffix == ".toml":
            data = tomllib.loads(text)
        elif suffix == ".json":
            data = json.loads(text)
        else:
            raise SceneError(f"scene file '{p}': unknown format '{suffix}'; allowed: .json, .toml")
    except json.JSONDecodeError as e:
        raise SceneError(f"scene file '{p}': malformed JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"scene file '{p}': malformed TOML: {e}") from None
    if not isinstance(data, dict):
        raise SceneError(f"scene file '{p}': the top level must be an object/table")
    return data


def _resolve_mesh_paths(data: dict[str, Any], base: Path) -> None:
    for section in ("fluids", "obstacles"):
        for item in data.get(section, []) or []:
            if isinstance(item, dict) and item.get("shape") == "mesh" and isinstance(item.get("path"), str):
                mp = Path(item["path"])
                if not mp.is_absolute():
                    item["path"] = str((base / mp).resolve())


def scene_from_dict(data: dict[str, Any], source: str = "scene", check_geometry: bool = True) -> Scene:
    """Validate a raw dict into a Scene (and, by default, check its meshes and overlaps)."""
    try:
        scene = Scene.model_validate(data)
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
