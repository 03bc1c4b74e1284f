"""The driver's contracts, with a small ballistic solver standing in for the physics:
frame timing, atomic frames, checkpoints and bitwise resume, refusals, NaN/blow-up guards."""

from __future__ import annotations

import numpy as np
import pytest

from embrun import simulation
from embrun.io.sequence import read_sequence
from embrun.scene import scene_from_dict
from embrun.solver import Solver


class Ballistic(Solver):
    """Particles under gravity bouncing on the floor; dt from a CFL on speed."""

    name = "ballistic-test"

    def __init__(self, scene, device, timer=None):
        super().__init__(scene, device, timer)
        rng = np.random.default_rng(1)
        self.x = rng.uniform(0.2, 0.8, size=(50, 3)).astype(np.float32)
        self.v = np.zeros_like(self.x)
        self.g = np.asarray(scene.gravity, dtype=np.float32)
        self.poison_at: float | None = None
        self.t = 0.0

    def step(self, dt):
        with self.timer.phase("integration"):
            self.v += np.float32(dt) * self.g
            self.x += np.float32(dt) * self.v
            low = self.x[:, 1] < 0
            self.x[low, 1] *= -1
            self.v[low, 1] *= -0.9
        self.t += dt
        if self.poison_at is not None and self.t >= self.poison_at:
            self.v[0] = np.nan
        self.step_stats = {"pressure_iterations": 1.0}

    def max_stable_dt(self):
        vmax = float(np.max(np.linalg.norm(self.v, axis=1)))
        return min(0.01, 0.4 * 0.02 / vmax) if vmax > 0 else 0.01

    @property
    def blowup_distance(self):
        return 0.1

    @property
    def particle_radius(self):
        return 0.01

    def num_particles(self):
        return len(self.x)

    def max_speed(self):
        return float(np.max(np.linalg.norm(self.v, axis=1)))

    def state(self):
        return {"position": self.x.copy(), "velocity": self.v.copy(),
                "id": np.arange(len(self.x), dtype=np.int32),
                "density": np.full(len(self.x), 1000.0, dtype=np.float32)}

    def checkpoint(self):
        return {"x": self.x.copy(), "v": self.v.copy(), "t": np.float64(self.t)}

    def restore(self, data):
        self.x, self.v, self.t = data["x"].copy(), data["v"].copy(), float(data["t"])


@pytest.fixture
def ballistic(monkeypatch):
    made = []

    def make(scene, device, timer=None):
        s = Ballistic(scene, device, timer)
        made.append(s)
        return s

    monkeypatch.setattr(simulation, "make_solver", make)
    return made


def small_scene(end_time=0.5, fps=20, every=3):
    return scene_from_dict({
        "fluids": [{"shape": "box", "min": [0.2, 0.2, 0.2], "max": [0.8, 0.8, 0.8]}],
        "output": {"fps": fps, "end_time": end_time, "checkpoint_every": every},
    }, check_geometry=False)


def test_frames_land_on_frame_times(tmp_path, ballistic):
    summary = simulation.simulate(small_scene(), tmp_path / "run", device="cpu")
    seq = read_sequence(tmp_path / "run")
    assert len(seq) == 11  # frame 0 plus 0.5 s at 20 fps
    np.testing.assert_allclose(seq.times(), np.arange(11) / 20, atol=1e-12)
    assert summary.frames_written == 10 and summary.steps >= 10
    diag = seq.diagnostics()
    assert len(diag["dt"]) == summary.steps
    assert np.all(diag["dt"] <= 0.01 + 1e-12)
    # per-frame steps add up to the frame interval
    for i in range(1, len(seq)):
        assert seq[i].steps["dt"].sum() == pytest.approx(0.05, abs=1e-12)
    assert not list((tmp_path / "run").rglob(".tmp-*"))


def test_resume_equals_uninterrupted(tmp_path, ballistic):
    full = tmp_path / "full"
    simulation.simulate(small_scene(end_time=0.5), full, device="cpu")
    part = tmp_path / "part"
    simulation.simulate(small_scene(end_time=0.35), part, device="cpu")  # stops at frame 7
    # simulate a crash after frame 7: drop the frames after the last checkpoint (6)
    s = simulation.simulate(small_scene(end_time=0.5), part, device="cpu", resume=True)
    assert s.resumed_from_frame == 6
    a, b = read_sequence(full), read_sequence(part)
    assert len(a) == len(b)
    for i in range(len(a)):
        assert a[i].time == b[i].time
        np.testing.assert_array_equal(a[i].position, b[i].position)
        np.testing.assert_array_equal(a[i].velocity, b[i].velocity)


def test_existing_output_refused_without_force(tmp_path, ballistic):
    out = tmp_path / "run"
    simulation.simulate(small_scene(end_time=0.1), out, device="cpu")
    before = {p: p.read_bytes() for p in out.rglob("*.npz")}
    with pytest.raises(simulation.OutputExistsError, match="force=True"):
        simulation.simulate(small_scene(end_time=0.2), out, device="cpu")
    assert {p: p.read_bytes() for p in out.rglob("*.npz")} == before
    simulation.simulate(small_scene(end_time=0.2), out, device="cpu", force=True)
    assert len(read_sequence(out)) == 5


def test_force_refuses_folder_that_is_not_a_run(tmp_path, ballistic):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    with pytest.raises(simulation.OutputExistsError, match="not an embrun run"):
        simulation.simulate(small_scene(), out, device="cpu", force=True)
    assert (out / "precious.txt").read_text() == "keep me"


def test_resume_refuses_a_changed_scene(tmp_path, ballistic):
    out = tmp_path / "run"
    simulation.simulate(small_scene(end_time=0.1), out, device="cpu")
    other = small_scene(end_time=0.2).model_copy(update={"gravity": (0.0, -1.0, 0.0)})
    with pytest.raises(simulation.SceneError, match="gravity"):
        simulation.simulate(other, out, device="cpu", resume=True)


def test_nan_guard_stops_and_keeps_frames(tmp_path, ballistic, monkeypatch):
    out = tmp_path / "run"
    sim = simulation.Simulation(small_scene(end_time=0.5), out, device="cpu")
    sim.solver.poison_at = 0.22
    with pytest.raises(simulation.BlowUpError, match=r"NaN at t = 0\.2\d+ s \(step \d+"):
        sim.run()
    seq = read_sequence(out)
    assert len(seq) == 5  # frames 0..4 (t = 0.2) are complete and kept
    assert np.isfinite(seq[4].position).all()


def test_blowup_guard_names_the_fix(tmp_path, ballistic):
    sim = simulation.Simulation(small_scene(end_time=0.2), tmp_path / "r", device="cpu")
    sim.solver.v[:] = 100.0  # 100 m/s with dt capped at 0.01 moves 1.7 m per step
    sim.solver.max_stable_dt = lambda: 0.01
    with pytest.raises(simulation.BlowUpError, match="reduce solver.cfl"):
        sim.run()


def test_bad_end_time_writes_nothing(tmp_path, ballistic):
    out = tmp_path / "run"
    with pytest.raises(simulation.SceneError, match="end_time"):
        simulation.simulate(small_scene(), out, device="cpu", end_time=-1.0)
    assert not out.exists()


def test_resuming_a_complete_run_changes_nothing(tmp_path, ballistic):
    out = tmp_path / "run"
    simulation.simulate(small_scene(end_time=0.3), out, device="cpu")
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    s = simulation.simulate(small_scene(end_time=0.3), out, device="cpu", resume=True)
    assert s.steps == 0
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
