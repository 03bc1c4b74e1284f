"""Number types of the scene schema: finite, not coerced, within physical limits.

Every model of the schema derives from one base whose config (:data:`NUMBER_RULES`)
makes every float and int field strict and finite: NaN and +-Infinity (which Python's
JSON reader and TOML accept) are refused, and so are strings and booleans where a
number belongs (``"0.02"``, ``true``); an int is accepted for a float. Strict mode
would refuse a JSON/TOML list for a tuple, so the vector types take lists explicitly.

The limits below are generous but physical: a scene beyond them is a typo or a unit
mistake, never a liquid animation. Each field's description states its limit.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import AfterValidator, BeforeValidator, Field

#: config of the schema's base model: strict numbers (no str/bool coercion), finite floats
NUMBER_RULES: dict[str, Any] = {"strict": True, "allow_inf_nan": False}

#: largest coordinate magnitude in metres (10 km): domain, shapes, pivots
MAX_COORDINATE = 1e4
#: largest length in metres (sphere radius)
MAX_LENGTH = 1e4
#: largest mesh scale factor
MAX_SCALE = 1e4
#: largest speed in m/s (three times the speed of sound in air)
MAX_SPEED = 1e3
#: largest angular speed in rad/s (about 10 000 turns per minute)
MAX_ANGULAR_SPEED = 1e3
#: largest gravity magnitude in m/s^2 (about 100 g)
MAX_GRAVITY = 1e3
#: rest density range in kg/m^3 (a gas at 1; mercury is 13 534)
MIN_DENSITY, MAX_DENSITY = 1.0, 1e5
#: largest kinematic viscosity in m^2/s (pitch is about 1e5)
MAX_VISCOSITY = 1e6
#: largest surface tension (and adhesion) coefficient of Akinci et al. 2013. The pull at a
#: liquid cube's corner is about 80 gamma m/s^2 at rest density 1000 (at any particle size):
#: 100 is some 800 g there
MAX_SURFACE_TENSION = 100.0
#: longest time in s (end time, stop times: about 28 hours)
MAX_TIME = 1e5


def _list_as_tuple(value: Any) -> Any:
    """A JSON/TOML array (or a NumPy array) for a fixed-length vector (strict mode takes
    only tuples)."""
    if hasattr(value, "tolist") and not isinstance(value, str | bytes):
        value = value.tolist()
    return tuple(value) if isinstance(value, list) else value


def _norm_at_most(limit: float, unit: str):
    def check(v: tuple[float, float, float]) -> tuple[float, float, float]:
        norm = math.sqrt(sum(float(c) * float(c) for c in v))
        if norm > limit:
            raise ValueError(f"magnitude {norm:.6g} {unit} exceeds the limit of {limit:g} {unit}")
        return v

    return AfterValidator(check)


def _vector(limit: float, unit: str, what: str):
    """A 3-vector type in ``unit`` whose magnitude is at most ``limit``."""
    return Annotated[tuple[float, float, float], BeforeValidator(_list_as_tuple), _norm_at_most(limit, unit),
                     Field(description=f"{what} in {unit}, magnitude at most {limit:g}")]


Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
Point = Annotated[tuple[Coordinate, Coordinate, Coordinate], BeforeValidator(_list_as_tuple),
                  Field(description=f"a point in m, each coordinate within +-{MAX_COORDINATE:g}")]
Velocity = _vector(MAX_SPEED, "m/s", "velocity")
AngularVelocity = _vector(MAX_ANGULAR_SPEED, "rad/s", "angular velocity")
Gravity = _vector(MAX_GRAVITY, "m/s^2", "gravity")
Length = Annotated[float, Field(gt=0, le=MAX_LENGTH, description=f"a length in m, at most {MAX_LENGTH:g}")]
Scale = Annotated[float, Field(gt=0, le=MAX_SCALE, description=f"a scale factor, at most {MAX_SCALE:g}")]
Density = Annotated[float, Field(ge=MIN_DENSITY, le=MAX_DENSITY,
                                 description=f"a density in kg/m^3, {MIN_DENSITY:g} to {MAX_DENSITY:g}")]
Viscosity = Annotated[float, Field(ge=0, le=MAX_VISCOSITY,
                                   description=f"a kinematic viscosity in m^2/s, 0 to {MAX_VISCOSITY:g}")]
Duration = Annotated[float, Field(gt=0, le=MAX_TIME, description=f"a time in s, at most {MAX_TIME:g}")]
SurfaceTensionCoefficient = Annotated[float, Field(
    ge=0, le=MAX_SURFACE_TENSION,
    description="surface tension coefficient gamma of Akinci et al. 2013 (cohesion and curvature forces; a model "
                "coefficient, not N/m: the pull at a liquid cube's corner is about 80 gamma m/s^2 at rest density "
                f"1000), 0 (off) to {MAX_SURFACE_TENSION:g}")]
AdhesionCoefficient = Annotated[float, Field(
    ge=0, le=MAX_SURFACE_TENSION,
    description="adhesion coefficient beta of Akinci et al. 2013 (the liquid's pull towards solids within one "
                f"kernel support; a model coefficient), 0 (off) to {MAX_SURFACE_TENSION:g}")]
