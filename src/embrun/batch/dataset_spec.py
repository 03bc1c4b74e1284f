"""The SPEC of a paired dataset (TOML): base scenes, the parameter ranges sampled with a
seed, the resolution pair, the time span and the held-out split.

    name = "small"
    seed = 7
    samples = 8
    end_time = 1.0                 # optional: output.end_time of every run
    held_out = 0.25                # the fraction of samples in the "test" split
    # test_samples = ["s0003"]     # or name them (then held_out is not given)

    [resolution]
    radius = 0.01                  # HR particle radius r; LR is factor * r
    factor = 2.0

    [vary]                         # every scene's ranges, by dotted scene key
    "material.viscosity" = { choice = [0.001, 0.01] }

    [[scenes]]
    path = "scenes/dam.json"       # relative to the SPEC file
    [scenes.vary]                  # this scene's own ranges (a key here wins over [vary])
    "fluids.0.max.1" = { uniform = [0.2, 0.4] }

Validated like a scene (pydantic, unknown fields refused): a bad field is a SceneError
naming the SPEC file and the field. Sampling is deterministic: sample i draws from a
generator seeded by ``(seed, i)``, so a spec with more samples keeps the first ones.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import Discriminator, Field, Tag, ValidationError, field_validator, model_validator

from embrun.errors import SceneError
from embrun.scene import format_validation_error
from embrun.scene_limits import check_file_size
from embrun.schema import SchemaModel

#: most samples in one dataset
MAX_SAMPLES = 100_000
#: significant digits a sampled number keeps (readable parameters, exact to reproduce)
DIGITS = 6

Finite = Annotated[float, Field(allow_inf_nan=False)]


class Uniform(SchemaModel):
    """A number drawn uniformly from ``[low, high]``."""

    uniform: Annotated[list[Finite], Field(min_length=2, max_length=2)]

    @field_validator("uniform")
    @classmethod
    def _ordered(cls, value: list[float]) -> list[float]:
        if value[0] > value[1]:
            raise ValueError(f"[low, high] needs low <= high, got {value}")
        return value

    def draw(self, rng: np.random.Generator) -> float:
        return float(f"{rng.uniform(*self.uniform):.{DIGITS}g}")


class Choice(SchemaModel):
    """One of the listed values (any scene value: a number, a list, a string)."""

    choice: Annotated[list[Any], Field(min_length=1)]

    def draw(self, rng: np.random.Generator) -> Any:
        return self.choice[int(rng.integers(len(self.choice)))]


def _range_kind(value: Any) -> str | None:
    """Which range a table is: by its one key (``uniform`` or ``choice``)."""
    if isinstance(value, dict):
        return next((k for k in ("uniform", "choice") if k in value), None)
    return next((k for k in ("uniform", "choice") if hasattr(value, k)), None)


Range = Annotated[Annotated[Uniform, Tag("uniform")] | Annotated[Choice, Tag("choice")],
                  Discriminator(_range_kind, custom_error_type="range",
                                custom_error_message="expected { uniform = [low, high] } or { choice = [...] }")]
Ranges = dict[Annotated[str, Field(pattern=r"^[A-Za-z0-9_]+(\.[A-Za-z0-9_]+)*$")], Range]


class SceneEntry(SchemaModel):
    path: Annotated[str, Field(min_length=1)]
    vary: Ranges = {}


class Resolution(SchemaModel):
    #: the HR particle radius r (m); the LR one is factor * r
    radius: Annotated[float, Field(gt=0, le=10)]
    factor: Annotated[float, Field(gt=1, le=8)] = 2.0
    #: the scene key both radii set
    key: str = "solver.particle_radius"

    @property
    def lr_radius(self) -> float:
        return float(f"{self.factor * self.radius:.{DIGITS + 3}g}")


class PairSpec(SchemaModel):
    #: cells of the correspondence grid along the domain's longest side
    cells: Annotated[int, Field(ge=4, le=1024)] = 64
    #: pair frames through key events
    align: bool = True
    #: Newton steps of the projection onto the HR liquid's levels after the flow
    #: (:class:`embrun.upres.level_projection.ProjectionParams`; 0: the flow's displacement alone)
    projection_steps: Annotated[int, Field(ge=0, le=10)] = 3


class DatasetSpec(SchemaModel):
    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._-]+$")]
    seed: Annotated[int, Field(ge=0, lt=2**63)]
    samples: Annotated[int, Field(ge=1, le=MAX_SAMPLES)]
    scenes: Annotated[list[SceneEntry], Field(min_length=1, max_length=64)]
    resolution: Resolution
    vary: Ranges = {}
    end_time: Annotated[float, Field(gt=0, le=3600)] | None = None
    fps: Annotated[int, Field(ge=1, le=1000)] | None = None
    held_out: Annotated[float, Field(ge=0, lt=1)] | None = None
    test_samples: list[str] | None = None
    correspondence: PairSpec = PairSpec()

    @model_validator(mode="after")
    def _one_split_rule(self) -> DatasetSpec:
        if self.held_out is not None and self.test_samples is not None:
            raise ValueError("give held_out (a fraction) or test_samples (names), not both")
        for n in self.test_samples or []:
            if n not in sample_names(self.samples):
                raise ValueError(f"test_samples: '{n}' is not a sample (s0000 to {sample_names(self.samples)[-1]})")
        return self

    def ranges(self, scene: int) -> dict[str, Range]:
        """The ranges of samples of base scene ``scene``: [vary], then the scene's own."""
        return {**self.vary, **self.scenes[scene].vary}

    def hash(self) -> str:
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def sample_names(n: int) -> list[str]:
    return [f"s{i:04d}" for i in range(n)]


def read_spec(path: str | Path) -> DatasetSpec:
    """Read and validate a dataset SPEC file; SceneError naming the file and the field."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"dataset spec '{p}' does not exist")
    try:
        check_file_size(p.stat().st_size)
        data = tomllib.loads(p.read_text(encoding="utf-8", errors="replace"))
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"dataset spec '{p}': malformed TOML: {e}") from None
    except ValueError as e:  # too large, or a number too long to read
        raise SceneError(f"dataset spec '{p}': {e}") from None
    try:
        return DatasetSpec.model_validate(data)
    except ValidationError as e:
        raise SceneError(format_validation_error(e, f"dataset spec '{p}'").replace("invalid scene", "invalid spec")) \
            from None


def draw_params(spec: DatasetSpec, index: int) -> tuple[int, dict[str, Any]]:
    """Sample ``index``'s base scene (the scenes in turn) and its drawn values, by key."""
    scene = index % len(spec.scenes)
    rng = np.random.default_rng([spec.seed, index])
    return scene, {key: r.draw(rng) for key, r in spec.ranges(scene).items()}


def held_out_names(spec: DatasetSpec) -> set[str]:
    """The held-out samples: those named, or a seeded draw of round(held_out * samples)
    (at least one and not every sample when held_out > 0 and there are two or more)."""
    names = sample_names(spec.samples)
    if spec.test_samples is not None:
        return set(spec.test_samples)
    fraction = spec.held_out or 0.0
    n = round(fraction * spec.samples)
    if fraction > 0 and spec.samples >= 2:
        n = min(max(n, 1), spec.samples - 1)
    picked = np.random.default_rng([spec.seed, 2**32 - 1]).permutation(spec.samples)[:n]
    return {names[i] for i in sorted(picked)}

