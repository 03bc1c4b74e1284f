"""The base of every scene model: frozen pydantic models that refuse unknown fields, the
field types they share, and :class:`SolverSettings`, the base of each solver's section.

This module imports pydantic only, so that the models built on it (the shapes, each
solver's config) can be read by the scene at class-definition time without importing
the solvers (see :mod:`embrun.solvers`).
"""

from __future__ import annotations

from typing import Annotated, ClassVar

from pydantic import BaseModel, ConfigDict, Field

from embrun.scene_fields import NUMBER_RULES

Vec3 = tuple[float, float, float]
PositiveFloat = Annotated[float, Field(gt=0)]


class SchemaModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, **NUMBER_RULES)


class SolverSettings(SchemaModel):
    """The ``solver`` section of a scene, one subclass per solver (registered in
    :mod:`embrun.solvers`). Its ``type`` field, a Literal with the solver's name as
    default, tells the sections apart. (Subclasses carry no docstring: a model's docstring
    would become its JSON Schema description.)"""

    #: whether the solver moves its solids with the obstacles (else the scene refuses
    #: moving obstacles at load time)
    moving_obstacles: ClassVar[bool] = False
    #: whether the solver applies material.surface_tension and material.adhesion (else the
    #: scene refuses a non-zero one at load time)
    has_surface_tension: ClassVar[bool] = False

    @classmethod
    def solver_type(cls) -> str:
        """The registered name: the default of the ``type`` field."""
        return cls.model_fields["type"].default

    def spacing(self, domain) -> float:
        """The resolution of the run in metres (particle diameter or cell size) in ``domain``."""
        raise NotImplementedError

    def output_radius(self, domain) -> float:
        """Radius of one output particle (m) in ``domain``, as written to the Sequence."""
        raise NotImplementedError


def longest_axis(domain) -> float:
    """Length of the longest axis of a box with ``min`` and ``max`` corners."""
    return max(hi - lo for lo, hi in zip(domain.min, domain.max, strict=True))
