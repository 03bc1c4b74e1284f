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
from embrun.errors import SceneError, path_argument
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
from embrun.scene_fields import AdhesionCoefficient, Density, Duration, Gravity, SurfaceTensionCoefficient, Viscosity
from embrun.scene_limits import SceneLimitError, check_depth, check_file_size, unique_keys
from embrun.schema import PositiveFloat, SchemaModel, SolverSettings, Vec3

#: most fluid volumes, and most obstacles, of one scene
MAX_SHAPES = 1000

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
    rest_density: Density = 1000.0
    #: kinematic viscosity in m^2/s used by the Laplacian viscosity term
    viscosity: Viscosity = 0.001
    #: kinematic viscosity against solids (0: free-slip walls, as SPlisHSPlasH's default)
    boundary_viscosity: Viscosity = 0.0
    #: SPH solvers: a_i = -gamma sum_j K_ij (m_j C(r_ij) x_ij / r_ij + n_i - n_j)
    #: (embrun.sph.surface_tension); 0.2-0.5 pulls a cube round within a few tenths of a second
    surface_tension: SurfaceTensionCoefficient = 0.0
    #: SPH solvers: a_i = -beta sum_b psi_b A(r_ib) x_ib / r_ib over the boundary particles b
    adhesion: AdhesionCoefficient = 0.0


#: the ``solver`` section: one of the registered solvers' config models, by ``type``
SolverConfig = solvers.config_union()

ATTRIBUTES = ("position", "velocity", "density", "pressure", "id", "mass", "kind")


class Output(SchemaModel):
    fps: Annotated[float, Field(gt=0, le=1000)] = 30.0
    end_time: Duration = 2.0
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
    gravity: Gravity = (0.0, -9.81, 0.0)
    material: Material = Material()
    fluids: Annotated[list[FluidVolume], Field(min_length=1, max_length=MAX_SHAPES)]
    obstacles: Annotated[list[Obstacle], Field(max_length=MAX_SHAPES)] = []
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

    @model_validator(mode="after")
    def _surface_tension_supported(self) -> Scene:
        for name in ("surface_tension", "adhesion"):
            if getattr(self.material, name) > 0 and not self.solver.has_surface_tension:
                raise ValueError(
                    f"material.{name}: the {self.solver.type} solver has no surface tension or adhesion; "
                    f"set it to 0 or use solver.type = 'dfsph' or 'wcsph'"
                )
        return self

    # Paths in mesh shapes are relative to the scene file; load_scene rewrites them.


# --------------------------------------------------------------------------- loading


#: pydantic error types that say a value has the wrong type (their message names the value)
_TYPE_ERRORS = ("float_type", "int_type", "bool_type", "string_type", "finite_number", "tuple_type", "list_type")


def _shown(value: Any) -> str:
    text = f"the string {value!r}" if isinstance(value, str) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def format_validation_error(err: ValidationError, source: str) -> str:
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


def parse_value(text: str) -> Any:
    """Parse an override value: JSON when it parses (numbers, lists, true), else a string."""
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return text
    except ValueError as e:  # an integer of more digits than Python converts
        raise SceneError(f"value '{text[:40]}...': a number too long to read ({str(e).partition(':')[0]})",
                         param="overrides") from None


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
            node[int(last)] = parse_value(raw)
        else:
            node[last] = parse_value(raw)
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


def resolve_mesh_paths(data: dict[str, Any], base: Path) -> None:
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
        raise SceneError(format_validation_error(e, source)) from None
    if check_geometry:
        from embrun.geometry.checks import check_scene_geometry

        check_scene_geometry(scene, source)
    return scene


def load_scene(path: str | Path, overrides: list[str] | None = None, check_geometry: bool = True) -> Scene:
    """Load, override and validate a scene file. Raises SceneError on bad input."""
    p = Path(path_argument(path, "path", SceneError))
    if overrides is not None and (isinstance(overrides, str) or not isinstance(overrides, list | tuple)
                                  or not all(isinstance(o, str) for o in overrides)):
        raise SceneError(f"expected a list of 'key=value' strings, got {overrides!r}"[:160], param="overrides")
    data = read_scene_dict(p)
    if overrides:
        data = apply_overrides(data, overrides)
    resolve_mesh_paths(data, p.parent)
    return scene_from_dict(data, source=str(p), check_geometry=check_geometry)


def json_schema() -> dict[str, Any]:
    """The scene schema as JSON Schema (for editor completion)."""
    return Scene.model_json_schema()
