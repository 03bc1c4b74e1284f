"""The solver registry (embrun.solvers) is the one place that names solvers: the scene's
solver section, the Solver classes, the moving-obstacle capability and the resolution
come from it; and the error types and their messages (parameters named for Python
callers, options for the CLI)."""

from __future__ import annotations

import typing

import pytest

import embrun
from embrun import errors, solvers
from embrun.cli.common import message_of
from embrun.scene import Scene, SceneError, scene_from_dict
from embrun.solver import Solver, solver_class

FLUID = [{"shape": "box", "min": [0.1, 0.0, 0.1], "max": [0.4, 0.3, 0.4]}]
PADDLE = {"shape": "box", "min": [0.6, 0.0, 0.1], "max": [0.7, 0.5, 0.9], "velocity": [0.5, 0, 0]}


def test_scene_solver_section_is_the_registry():
    """The scene's solver union lists the registered config models, in registry order."""
    union = typing.get_args(Scene.model_fields["solver"].annotation)
    assert union == tuple(r.config for r in solvers.SOLVERS)
    assert isinstance(Scene.model_fields["solver"].default, solvers.DEFAULT_CONFIG)


@pytest.mark.parametrize("name", solvers.names())
def test_every_registered_solver_resolves(name):
    """Each registry line names a Solver class that builds from its own section."""
    cls = solver_class(name)
    assert issubclass(cls, Solver)
    assert solvers.registered(name).config.solver_type() == name


def test_unknown_solver_names_the_registered_ones():
    """A solver.type that no registry line gives is refused naming the ones that exist."""
    with pytest.raises(errors.SolverError, match=f"available: {', '.join(sorted(solvers.names()))}"):
        solver_class("iisph")


@pytest.mark.parametrize("name", solvers.names())
def test_moving_obstacles_follow_the_capability(name):
    """A moving obstacle is accepted by the solvers that move their solids, and refused by
    the others with a message naming the ones that do."""
    section = {"type": name, **({"resolution": 16} if name == "flip" else {})}
    spec = {"fluids": FLUID, "obstacles": [PADDLE], "solver": section}
    if solvers.registered(name).config.moving_obstacles:
        assert scene_from_dict(spec, check_geometry=False).obstacles[0].moving
    else:
        movers = solvers.moving_obstacle_solvers()
        with pytest.raises(SceneError, match=f"solver.type = {movers[0]!r}"):
            scene_from_dict(spec, check_geometry=False)


def test_resolution_and_radius_come_from_the_section():
    """Particle diameter / cell size (the run's resolution) and the output radius, as each
    section reports them: SPH radius r -> 2r and r; FLIP cell h with 8 per cell -> h and h/4."""
    sph = scene_from_dict({"fluids": FLUID, "solver": {"type": "dfsph", "particle_radius": 0.02}},
                          check_geometry=False)
    assert sph.solver.spacing(sph.domain) == 0.04 and sph.solver.output_radius(sph.domain) == 0.02
    flip = scene_from_dict({"fluids": FLUID, "solver": {"type": "flip", "resolution": 20}}, check_geometry=False)
    assert flip.solver.spacing(flip.domain) == 0.05
    assert flip.solver.output_radius(flip.domain) == pytest.approx(0.0125, rel=1e-12)


def test_errors_are_one_set_importable_from_where_users_import_them():
    """embrun.X, embrun.errors.X and the modules users import them from give the same class."""
    from embrun import backend, simulation
    from embrun.geometry import mesh
    from embrun.io import sequence
    from embrun.io.owned_outputs import OutputCollisionError

    assert embrun.SceneError is errors.SceneError is SceneError is simulation.SceneError
    assert sequence.SequenceError is embrun.SequenceError and backend.DeviceError is embrun.DeviceError
    assert simulation.OutputExistsError is embrun.OutputExistsError and simulation.BlowUpError is embrun.BlowUpError
    assert mesh.GeometryError is embrun.GeometryError and issubclass(OutputCollisionError, embrun.SequenceError)
    assert all(issubclass(e, errors.EmbrunError) for e in (SceneError, errors.SolverError, errors.DeviceError))


def test_messages_name_parameters_and_the_cli_names_options():
    """The library writes a parameter as a Python caller does; the CLI as its option."""
    e = errors.OutputExistsError("output 'x' already exists", switches={"force": "replace it", "resume": "continue it"})
    assert str(e) == "output 'x' already exists; pass force=True to replace it or resume=True to continue it"
    assert message_of(e) == "output 'x' already exists; pass --force to replace it or --resume to continue it"
    e = SceneError("must be > 0, got -1.0", param="end_time")
    assert (str(e), message_of(e)) == ("end_time: must be > 0, got -1.0", "--end-time: must be > 0, got -1.0")
    e = SceneError("'a.b': expected key=value", param="overrides")
    assert message_of(e) == "--set: 'a.b': expected key=value"
