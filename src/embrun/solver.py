"""The Solver interface every method plugs into, the phase timer, and solver lookup.

A solver owns the state arrays of one method and advances them. It never prints
and never writes files: the driver (:mod:`embrun.simulation`) does the time loop,
output, checkpoints and guards.

Particle state: every particle solver reports its particles through
:meth:`Solver.state` as a dict of NumPy arrays, one row per particle, ordered by
the stable particle ``id``. Solvers that mix particles of different masses
(e.g. the hybrid band's light band particles and heavy fictitious particles)
report per-particle ``mass`` and ``kind`` (see :class:`embrun.particles.ParticleKind`); the
particle solvers keep their particles in an :class:`embrun.particles.ParticleSet`.

Solvers are registered in :mod:`embrun.solvers` (one line each, with their scene
section); :func:`make_solver` builds the one a scene's ``solver.type`` names.
"""

from __future__ import annotations

import importlib
import time
from abc import ABC, abstractmethod
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import warp as wp

from embrun import solvers
from embrun.errors import SolverError
from embrun.scene import Scene


class PhaseTimer:
    """Wall time per named phase. On CUDA it synchronises at phase ends so times are real."""

    def __init__(self, device: str = "cpu", synchronize: bool = True) -> None:
        self.device = device
        self.sync = synchronize and device != "cpu"
        self.totals: dict[str, float] = defaultdict(float)
        self.counts: dict[str, int] = defaultdict(int)

    @contextmanager
    def phase(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            if self.sync:
                wp.synchronize_device(self.device)
            self.totals[name] += time.perf_counter() - t0
            self.counts[name] += 1

    def reset(self) -> None:
        self.totals.clear()
        self.counts.clear()


class Solver(ABC):
    """One simulation method. Construct with the scene, a Warp device and a PhaseTimer."""

    def __init__(self, scene: Scene, device: str, timer: PhaseTimer | None = None) -> None:
        self.scene = scene
        self.device = device
        self.timer = timer or PhaseTimer(device)
        #: statistics of the last step, e.g. {"pressure_iterations": 4, "density_error": 3e-4}
        self.step_stats: dict[str, float] = {}

    @property
    def name(self) -> str:
        """The registered name, as in ``solver.type`` of the scene."""
        return self.scene.solver.type

    # -- time stepping ---------------------------------------------------------
    @abstractmethod
    def step(self, dt: float) -> None:
        """Advance the state by ``dt`` seconds and fill :attr:`step_stats`."""

    @abstractmethod
    def max_stable_dt(self) -> float:
        """The largest time step the method allows now (CFL and max_dt)."""

    @property
    @abstractmethod
    def blowup_distance(self) -> float:
        """Displacement in one step (m) above which the step is taken as broken."""

    @property
    def particle_radius(self) -> float:
        """Radius of one output particle (m), written to the Sequence metadata (as the
        scene's solver section gives it)."""
        return self.scene.solver.output_radius(self.scene.domain)

    # -- state -----------------------------------------------------------------
    @abstractmethod
    def num_particles(self) -> int: ...

    @abstractmethod
    def max_speed(self) -> float:
        """Largest particle speed (m/s); NaN if the state holds NaN."""

    @abstractmethod
    def state(self) -> dict[str, np.ndarray]:
        """Output attributes (at least position, velocity, id), ordered by id."""

    def frame_fields(self) -> dict[str, np.ndarray]:
        """Arrays of the state that are not per-particle, written into every frame beside the
        step diagnostics (``Frame.steps``): e.g. the grid level set of a solver that keeps part
        of its liquid on a grid (:func:`embrun.io.grid_levelset.encode_levelset`). None by
        default."""
        return {}

    @abstractmethod
    def checkpoint(self) -> dict[str, np.ndarray]:
        """The full solver state (internal order included), enough to resume bitwise."""

    @abstractmethod
    def restore(self, data: dict[str, np.ndarray]) -> None:
        """Load a state written by :meth:`checkpoint`."""


def solver_class(name: str) -> type[Solver]:
    """The Solver class registered as ``name`` (imported on first use)."""
    entry = solvers.registered(name)
    if entry is None:
        raise SolverError(f"unknown solver '{name}'; available: {', '.join(sorted(solvers.names()))}")
    module, _, cls = entry.solver.partition(":")
    return getattr(importlib.import_module(module), cls)


def make_solver(scene: Scene, device: str, timer: PhaseTimer | None = None) -> Solver:
    return solver_class(scene.solver.type)(scene, device, timer)
