"""The simulation driver: the one time loop for every solver.

It owns the CFL time step, frame boundaries, output, checkpoints and resume, the
progress bar, timing statistics, and the NaN and blow-up guards. Solvers only
advance their state (see :mod:`embrun.solver`).
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from embrun.backend import resolve_device
from embrun.errors import (
    BlowUpError,
    DeviceError,
    OutputExistsError,
    SceneError,
    SequenceError,
    instance_argument,
    path_argument,
    positive_argument,
    switch_argument,
)
from embrun.io.atomic import write_json_atomic
from embrun.io.lock import LOCK_FILE, run_lock
from embrun.io.owned_outputs import owned_folders
from embrun.io.sequence import (
    CHECKPOINTS_DIR,
    FRAMES_DIR,
    META_FILE,
    Frame,
    Sequence,
    is_sequence,
)
from embrun.io.sequence_writer import SequenceMeta, SequenceWriter
from embrun.scene import Scene, scene_from_dict
from embrun.solver import PhaseTimer, Solver, make_solver

_DRIVER_KEYS = ("__time", "__step", "__frame")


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


def clear_previous_run(out: Path) -> None:
    """Remove what an earlier run into ``out`` wrote (for ``force``): its Sequence, its
    summary, and the folders that renders, exports and post-processes of it claimed (each
    holds an :mod:`embrun.io.owned_outputs` manifest)."""
    for folder in owned_folders(out):
        shutil.rmtree(folder, ignore_errors=True)
        for parent in folder.parents:  # e.g. export/ once export/ply/ is gone
            if parent == out or not parent.is_relative_to(out) or any(parent.iterdir()):
                break
            parent.rmdir()
    for sub in (FRAMES_DIR, CHECKPOINTS_DIR):
        shutil.rmtree(out / sub, ignore_errors=True)
    for f in (META_FILE, "summary.json"):
        (out / f).unlink(missing_ok=True)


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
        exists = self.out.exists() and any(p.name != LOCK_FILE for p in self.out.iterdir())
        if resume:
            if not is_sequence(self.out):
                raise SequenceError(f"'{self.out}' holds no embrun run to resume", param="resume")
            seq = Sequence(self.out)
            scene = _scene_for_resume(seq.meta["scene"], scene)
            self.resume_from, self._checkpoint = self._latest_checkpoint(seq)
        elif exists and not force:
            raise OutputExistsError(
                f"output '{self.out}' already exists and is not empty",
                switches={"force": "replace it", "resume": "continue it"},
            )
        elif exists and force and not is_sequence(self.out):
            raise OutputExistsError(
                f"output '{self.out}' is not an embrun run; only embrun runs are replaced", param="force"
            )
        if scene is None:
            raise SceneError("no scene given")
        if end_time is not None:
            scene = scene.model_copy(update={"output": scene.output.model_copy(update={"end_time": end_time})})
        self.scene = scene
        self.force = force and exists and not resume
        self.timer = PhaseTimer(self.device)
        # Building the solver validates what the schema cannot (sizes vs. memory, empty fluid).
        self.solver: Solver = make_solver(scene, self.device, self.timer)

    # ----------------------------------------------------------------- checkpoints
    @staticmethod
    def _latest_checkpoint(seq: Sequence) -> tuple[int, dict[str, np.ndarray]]:
        n_frames = len(seq)
        for idx in reversed(seq.checkpoint_indices()):
            if idx >= n_frames:
                continue
            try:
                data = seq.read_checkpoint(idx)
            except SequenceError:
                continue  # a corrupt checkpoint: fall back to an earlier one
            if all(k in data for k in _DRIVER_KEYS):
                return idx, data
        raise SequenceError(f"'{seq.path}' has no usable checkpoint", param="resume",
                            switches={"force": "start it again"})

    def _save_checkpoint(self, frame: int, t: float, step: int) -> None:
        data = dict(self.solver.checkpoint())
        data["__time"] = np.float64(t)
        data["__step"] = np.int64(step)
        data["__frame"] = np.int64(frame)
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
        self._writer.write_frame(Frame(index=index, time=t, attributes=attrs, steps=step_arrays, step=step,
                                       kinetic_energy=_kinetic_energy(state)))

    def _prepare_output(self) -> None:
        if self.force:
            clear_previous_run(self.out)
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
        self._prepare_output()

        if self._checkpoint is not None:
            solver.restore({k: v for k, v in self._checkpoint.items() if k not in _DRIVER_KEYS})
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
        finally:
            bar.close()

        wall = time.perf_counter() - wall0
        if run_steps == 0 and self.resume_from is not None:
            # a complete run resumed: nothing was simulated, keep its summary.json as it is
            return RunSummary(output=str(self.out), solver=scene.solver.type, device=self.device,
                              particles=solver.num_particles(), frames_written=0, steps=0,
                              simulated_time=0.0, wall_time=wall, mean_dt=math.nan,
                              resumed_from_frame=self.resume_from)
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
        )
        write_json_atomic(self.out / "summary.json", summary.to_dict())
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
