"""The solver registry: one line per solver in :data:`SOLVERS`.

Each line pairs the solver's scene section (its config model, a :class:`SolverSettings`
subclass in a light module: pydantic and :mod:`embrun.schema` only) with its Solver
class, named ``"module:Class"`` and imported on first use. So the scene builds its
``solver`` field from this list (:func:`config_union`) without importing Warp or any
solver module; :func:`embrun.solver.solver_class` imports the one a run needs.
"""

from __future__ import annotations

import functools
import operator
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import Field

from embrun.grid.config import FLIPSolver
from embrun.hybrid.config import HybridSolver
from embrun.schema import SolverSettings
from embrun.sph.config import DFSPHSolver, WCSPHSolver


@dataclass(frozen=True)
class Registered:
    """A solver: its scene section and where its Solver class lives."""

    config: type[SolverSettings]
    #: ``"module:Class"`` of the :class:`embrun.solver.Solver` subclass
    solver: str

    @property
    def name(self) -> str:
        """The name a scene's ``solver.type`` gives."""
        return self.config.solver_type()


#: every solver, in the order the schema lists them
SOLVERS: tuple[Registered, ...] = (
    Registered(WCSPHSolver, "embrun.sph.wcsph:WCSPH"),
    Registered(DFSPHSolver, "embrun.sph.dfsph:DFSPH"),
    Registered(FLIPSolver, "embrun.grid.flip:FLIPLiquid"),
    Registered(HybridSolver, "embrun.hybrid.solver:HybridLiquid"),
)

#: the section of a scene that names no solver
DEFAULT_CONFIG: type[SolverSettings] = DFSPHSolver


def names() -> list[str]:
    return [r.name for r in SOLVERS]


def registered(name: str) -> Registered | None:
    """The registry line of solver ``name`` (None: no such solver)."""
    return next((r for r in SOLVERS if r.name == name), None)


def config_union() -> Any:
    """The type of a scene's ``solver`` field: the config models, told apart by ``type``."""
    return Annotated[functools.reduce(operator.or_, (r.config for r in SOLVERS)), Field(discriminator="type")]


def moving_obstacle_solvers() -> list[str]:
    """The names of the solvers that move their solids with the obstacles."""
    return [r.name for r in SOLVERS if r.config.moving_obstacles]
