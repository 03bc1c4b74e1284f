"""The simulation driver: the one time loop for every solver.

It owns the CFL time step, frame boundaries, output, checkpoints and resume, the
progress bar, timing statistics, and the NaN and blow-up guards. Solvers only
advance their state (see :mod:`embrun.solver`).
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from embrun.backend import resolve_device
from embrun.errors import (  # noqa: F401  (importable from here, as before)
    BlowUpError,
    DeviceError,
    OutputCollisionError,
    OutputError,
    OutputExistsError,
    SceneError,
    SequenceError,
    SolverError,
    instance_argument,
    path_argument,
    positive_argument,
    switch_argument,
)
from embrun.io.atomic import write_json_atomic
from embrun.io.clear import check_output, clear_previous_sequence
from embrun.io.frame_check import check_frames
from embrun.io.lock import run_lock
from embrun.io.owned_outputs import claim_outputs
from embrun.io.sequence import (
    META_FILE,
    Frame,
    Sequence,
)
from embrun.io.sequence_writer import SequenceMeta, SequenceWriter, settings_difference
from embrun.scene import Scene, scene_from_dict
from embrun.solver import PhaseTimer, Solver, make_solver

_DRIVER_KEYS = ("__time", "__step", "__frame")
#: in every checkpoint: the ``all`` hash of the run's settings record (sequence_writer.settings_record)
_SETTINGS_KEY = "__settings"


@dataclass
class RunSummary:
    """What a run did: counts, times per phase and solver statistics."""

    output: str
    solver: str
    device: str
    particles: int
    frames_written: int
    steps: int
    simulated_time: float
    wall_time: float
    mean_dt: float
    phase_times: dict[str, float] = field(default_factory=dict)
    step_means: dict[str, float] = field(default_factory=dict)
    resumed_from_frame: int | None = None
    #: files ``force`` left in the folder: not written by embrun, or changed since it wrote them
    kept: list[str] = field(default_factory=list)

    @property
    def wall_per_simulated_second(self) -> float:
        return self.wall_time / self.simulated_time if self.simulated_time > 0 else math.nan

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["wall_per_simulated_second"] = self.wall_per_simulated_second
        return d


def _kinetic_energy(state: dict[str, np.ndarray]) -> float | None:
    if "velocity" not in state or "mass" not in state:
        return None
    v = state["velocity"].astype(np.float64)
    return 0.5 * float(np.sum(state["mass"].astype(np.float64) * np.einsum("ij,ij->i", v, v)))


def frame_dt_split(t: float, t_next: float, dt: float) -> float:
    """Clamp dt to land exactly on the next frame time without a sliver of a last step."""
    remaining = t_next - t
    if dt >= remaining:
        return remaining
    if 2.0 * dt > remaining:
        return 0.5 * remaining
    return dt


def time_after(t: float, t_next: float, dt: float) -> float:
    """The time after a step of dt from t (a step that reaches t_next lands on it exactly)."""
    return t_next if t + dt >= t_next - 1e-12 else t + dt


def _scene_for_resume(stored: dict[str, Any], scene: Scene | None) -> Scene:
    """The scene a resumed run continues: the stored one, with a new end time if given."""
    stored_scene = scene_from_dict(stored, source="stored scene", check_geometry=False)
    if scene is None:
        return stored_scene
    a = scene.model_dump(mode="json")
    b = stored_scene.model_dump(mode="json")
    a["output"].pop("end_time")
    b["output"].pop("end_time")
    if a != b:
        diff = sorted(k for k in a if a[k] != b.get(k))
        raise SceneError(
            "the scene differs from the one this run was started with "
            f"(sections: {', '.join(diff)}); only output.end_time may change",
            param="resume",
        )
    return scene


def _checkpoint_problem(data: dict[str, np.ndarray], index: int, fps: float, settings: str) -> str | None:
    """Why checkpoint ``index`` cannot continue the run (None: it can): its settings hash is
    not the run's, or its frame or time is not its own (an edited or copied checkpoint)."""
    if _SETTINGS_KEY not in data:
        return "holds no record of the settings it was made with"
    if str(data[_SETTINGS_KEY]) != settings:
        return f"was made with other settings than '{META_FILE}' records"
    if int(data["__frame"]) != index:
        return f"holds frame {int(data['__frame'])}, not frame {index}"
    if float(data["__time"]) != index / fps:
        return f"holds the time {float(data['__time'])!r} s, not frame {index}'s time {index / fps!r} s"
    return None


def check_run_arguments(scene: Any, out_dir: Any, device: Any, end_time: Any, **switches: Any) -> None:
    """Refuse arguments of the wrong type with the error type of their kind, naming them."""
    if scene is not None:
        instance_argument(scene, Scene, "scene", SceneError, "embrun.load_scene(path) gives one")
    path_argument(out_dir, "out_dir", SequenceError)
    instance_argument(device, str, "device", DeviceError, "'auto', 'cpu', 'cuda' or 'cuda:N'")
    if end_time is not None:
        positive_argument(end_time, "end_time", SceneError)
    for name, value in switches.items():
        switch_argument(value, name, SceneError)


class Simulation:
    """A run of one scene into one Sequence folder."""

    def __init__(
        self,
        scene: Scene | None,
        out_dir: str | Path,
        device: str = "auto",
        end_time: float | None = None,
        resume: bool = False,
        force: bool = False,
    ) -> None:
        check_run_arguments(scene, out_dir, device, end_time, resume=resume, force=force)
        self.out = Path(out_dir)
        self.device = resolve_device(device)
        self.resume_from: int | None = None
        self._checkpoint: dict[str, np.ndarray] | None = None
        exists = check_output(self.out, force, resume, what="run")
        if resume:
            seq = Sequence(self.out)
            if (why := settings_difference(seq.meta)) is not None:
                raise SequenceError(f"cannot resume '{self.out}': in '{seq.path / META_FILE}', {why}",
                                    param="resume", switches={"force": "start it again"})
            scene = _scene_for_resume(seq.meta["scene"], scene)
            self.resume_from, self._checkpoint = self._latest_checkpoint(seq, scene.output.fps)
        if scene is None:
            raise SceneError("no scene given")
        if end_time is not None:
            scene = scene.model_copy(update={"output": scene.output.model_copy(update={"end_time": end_time})})
        self.scene = scene
        self.force = force and exists and not resume
        self.kept: list[Path] = []  # what force left in the folder
        self.timer = PhaseTimer(self.device)
        # Building the solver validates what the schema cannot (sizes vs. memory, empty fluid).
        self.solver: Solver = make_solver(scene, self.device, self.timer)

    # ----------------------------------------------------------------- checkpoints
    @staticmethod
    def _latest_checkpoint(seq: Sequence, fps: float) -> tuple[int, dict[str, np.ndarray]]:
        """The last checkpoint before the first missing or damaged frame (the frames after it
        are written again), checked against the run's settings record; SequenceError when
        there is none or it was edited."""
        frames = check_frames(seq)
        first_bad = frames.first_bad
        usable = len(seq) if first_bad is None else first_bad
        for idx in reversed(seq.checkpoint_indices()):
            if idx >= usable:
                continue
            try:
                data = seq.read_checkpoint(idx)
            except SequenceError:
                continue  # a corrupt checkpoint: fall back to an earlier one
            if all(k in data for k in _DRIVER_KEYS):
                why = _checkpoint_problem(data, idx, fps, seq.meta["settings"]["all"])
                if why is not None:
                    raise SequenceError(f"checkpoint {idx} of '{seq.path}' {why}", param="resume",
                                        switches={"force": "start it again"})
                return idx, data
        gap = "" if first_bad is None else f" before frame {first_bad}, which is {frames.damaged[first_bad]}"
        raise SequenceError(f"'{seq.path}' has no usable checkpoint{gap}", param="resume",
                            switches={"force": "start it again"})

    def _save_checkpoint(self, frame: int, t: float, step: int) -> None:
        data = dict(self.solver.checkpoint())
        data["__time"] = np.float64(t)
        data["__step"] = np.int64(step)
        data["__frame"] = np.int64(frame)
        data[_SETTINGS_KEY] = np.str_(self._writer.meta["settings"]["all"])
        self._writer.write_checkpoint(frame, data)

    # ----------------------------------------------------------------- output
    _writer: SequenceWriter  # set by _prepare_output

    def _meta(self) -> SequenceMeta:
        s = self.scene
        return SequenceMeta(
            solver=s.solver.type,
            fps=s.output.fps,
            particle_radius=self.solver.particle_radius,
            domain={"min": list(s.domain.min), "max": list(s.domain.max)},
            up_axis=s.up_axis,
            attributes=self._attribute_names(),
            device=self.device,
            scene=s.model_dump(mode="json"),
        )

    def _attribute_names(self) -> list[str]:
        names = list(dict.fromkeys(["position", "id", *self.scene.output.attributes]))
        return names

    def _write_frame(self, index: int, t: float, step: int, steps: dict[str, list[float]]) -> None:
        state = self.solver.state()
        attrs = {k: state[k] for k in self._attribute_names() if k in state}
        step_arrays = {k: np.asarray(v, dtype=np.float64) for k, v in steps.items()}
        fields = self.solver.frame_fields()
        if clash := sorted(set(fields) & set(step_arrays)):
            raise SolverError(f"solver '{self.solver.name}' gives '{clash[0]}' both as a frame field "
                              "and as a step statistic")
        step_arrays.update(fields)
        self._writer.write_frame(Frame(index=index, time=t, attributes=attrs, steps=step_arrays, step=step,
                                       kinetic_energy=_kinetic_energy(state)))

    def _prepare_output(self, n_frames: int) -> None:
        """Remove stale temporaries and (force) the earlier run, claim the files this run
        writes (:mod:`embrun.io.owned_outputs`), then open the Sequence."""
        every = self.scene.output.checkpoint_every
        first = 0 if self.resume_from is None else self.resume_from + 1
        to_write = SequenceWriter.planned_files(
            self.out, range(first, n_frames + 1),
            range(-(-first // every) * every, n_frames + 1, every) if every else range(0))
        if self.resume_from is not None:  # the metadata stays; the summary too when nothing is left to do
            to_write = to_write[1:] if first <= n_frames else []
        SequenceWriter.remove_stale_temps(self.out)
        if self.force:
            self.kept = clear_previous_sequence(self.out, to_write)
        claim_outputs(self.out, to_write)
        if self.resume_from is None:
            self._writer = SequenceWriter.create(self.out, self._meta())
        else:
            self._writer = SequenceWriter.resume(self.out)

    # ----------------------------------------------------------------- guards
    def _check(self, t: float, step: int, dt: float) -> None:
        vmax = self.solver.max_speed()
        where = f"at t = {t:.5f} s (step {step}, dt = {dt:.3g} s)"
        if not math.isfinite(vmax):
            raise BlowUpError(
                f"the simulation produced NaN {where}; reduce solver.max_dt or solver.cfl, "
                "or check the scene for overlapping fluid and obstacles"
            )
        if vmax * dt > self.solver.blowup_distance:
            raise BlowUpError(
                f"particles moved {vmax * dt:.3g} m in one step {where}, more than the "
                f"{self.solver.blowup_distance:.3g} m the solver allows; reduce solver.cfl or "
                "solver.max_dt (WCSPH: raise solver.stiffness)"
            )

    # ----------------------------------------------------------------- the loop
    def run(self, progress: bool = False) -> RunSummary:
        scene, solver = self.scene, self.solver
        fps, end = scene.output.fps, scene.output.end_time
        n_frames = int(math.floor(end * fps + 1e-9))  # frames after frame 0
        every = scene.output.checkpoint_every
        self._prepare_output(n_frames)

        if self._checkpoint is not None:
            solver.restore({k: v for k, v in self._checkpoint.items()
                            if k not in _DRIVER_KEYS and k != _SETTINGS_KEY})
            t = float(self._checkpoint["__time"])
            step = int(self._checkpoint["__step"])
            frame = int(self._checkpoint["__frame"])
        else:
            t, step, frame = 0.0, 0, 0
            with self.timer.phase("output"):
                self._write_frame(0, 0.0, 0, {})
                if every:
                    self._save_checkpoint(0, 0.0, 0)

        steps_log: dict[str, list[float]] = {}
        total_dt, run_steps, written = 0.0, 0, 0
        means: dict[str, float] = {}
        t_start = t
        wall0 = time.perf_counter()
        bar = _ProgressBar(progress, end, n_frames, solver.num_particles(), t)
        try:
            while frame < n_frames:
                t_next = (frame + 1) / fps
                dt = frame_dt_split(t, t_next, solver.max_stable_dt())
                with self.timer.phase("step"):
                    solver.step(dt)
                self._check(t, step, dt)
                t = time_after(t, t_next, dt)
                step += 1
                run_steps += 1
                total_dt += dt
                steps_log.setdefault("time", []).append(t)
                steps_log.setdefault("dt", []).append(dt)
                for k, v in solver.step_stats.items():
                    steps_log.setdefault(k, []).append(float(v))
                    means[k] = means.get(k, 0.0) + float(v)
                if t >= t_next:
                    frame += 1
                    with self.timer.phase("output"):
                        self._write_frame(frame, t, step, steps_log)
                        if every and frame % every == 0:
                            self._save_checkpoint(frame, t, step)
                    written += 1
                    steps_log = {}
                bar.update(t, frame, solver.num_particles(), run_steps, time.perf_counter() - wall0)
        except BaseException:
            bar.close()
            # stamp what was written; if that fails too (a full disk), the first error is the one to report
            with contextlib.suppress(OutputError):
                self._writer.close()
            raise
        bar.close()
        self._writer.close()

        wall = time.perf_counter() - wall0
        if run_steps == 0 and self.resume_from is not None:
            # a complete run resumed: nothing was simulated, keep its summary.json as it is
            return RunSummary(output=str(self.out), solver=scene.solver.type, device=self.device,
                              particles=solver.num_particles(), frames_written=0, steps=0,
                              simulated_time=0.0, wall_time=wall, mean_dt=math.nan,
                              resumed_from_frame=self.resume_from, kept=[str(p) for p in self.kept])
        summary = RunSummary(
            output=str(self.out),
            solver=scene.solver.type,
            device=self.device,
            particles=solver.num_particles(),
            frames_written=written,
            steps=run_steps,
            simulated_time=t - t_start,
            wall_time=wall,
            mean_dt=total_dt / run_steps if run_steps else math.nan,
            phase_times=dict(self.timer.totals),
            step_means={k: v / run_steps for k, v in means.items()} if run_steps else {},
            resumed_from_frame=self.resume_from,
            kept=[str(p) for p in self.kept],
        )
        write_json_atomic(self.out / "summary.json", summary.to_dict())
        self._writer.close(self.out / "summary.json")
        return summary


class _ProgressBar:
    """Rich progress: simulated time, frames, particles, steps per second, ETA."""

    def __init__(self, enabled: bool, end: float, n_frames: int, particles: int, t0: float) -> None:
        self.enabled = enabled
        if not enabled:
            return
        from rich.progress import (
            BarColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn("[bold]simulating"),
            BarColumn(),
            TextColumn("t {task.completed:.3f}/{task.total:.3f} s"),
            TextColumn("frame {task.fields[frame]}/{task.fields[frames]}"),
            TextColumn("{task.fields[particles]:,} particles"),
            TextColumn("{task.fields[sps]:.1f} steps/s"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            transient=False,
        )
        self.task = self.progress.add_task("run", total=end, completed=t0, frame=0, frames=n_frames,
                                           particles=particles, sps=0.0)
        self.progress.start()
        self.last = 0.0

    def update(self, t: float, frame: int, particles: int, steps: int, wall: float) -> None:
        if not self.enabled or (wall - self.last < 0.2 and frame == 0):
            return
        self.last = wall
        self.progress.update(self.task, completed=t, frame=frame, particles=particles,
                             sps=steps / wall if wall > 0 else 0.0)

    def close(self) -> None:
        if self.enabled:
            self.progress.stop()


def simulate(
    scene: Scene | None,
    out_dir: str | Path,
    device: str = "auto",
    end_time: float | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = False,
) -> RunSummary:
    """Run ``scene`` into the Sequence folder ``out_dir`` and return its summary.

    With ``resume`` the run continues from the last checkpoint of ``out_dir``
    (``scene`` may be None: the stored scene is used). It holds the folder's run lock
    (:mod:`embrun.io.lock`): another writer of ``out_dir`` raises RunLockedError.
    """
    check_run_arguments(scene, out_dir, device, end_time, resume=resume, force=force, progress=progress)
    with run_lock(out_dir, "embrun.simulate"):
        return Simulation(scene, out_dir, device=device, end_time=end_time, resume=resume,
                          force=force).run(progress=progress)
