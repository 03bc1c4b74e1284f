"""Splash upsampling (embrun.splash): volume at spawn, ballistic flight, solids, determinism,
classification with hysteresis, and bad input through the CLI.

The input is synthetic: a pool at rest (a lattice of spacing 2 r on the floor) and a few
particles thrown over it on exact parabolas, which land on the pool and rest there.
"""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from embrun.cli.common import app
from embrun.geometry.sdf import combined_solid_distance
from embrun.io.sequence import Frame, read_sequence
from embrun.io.sequence_writer import SequenceMeta, SequenceWriter
from embrun.particles import ParticleKind
from embrun.scene import Scene
from embrun.splash import SplashParams, upsample
from embrun.splash.ballistic import AirDrag, Solids, fly
from embrun.splash.classify import Classifier, ClassifyParams
from embrun.splash.process import FINE_ID_BASE
from embrun.splash.upsample import neighbour_motion, particle_volume

R = 0.02          # particle radius
FPS = 30.0
G = np.array([0.0, -9.81, 0.0])
DOMAIN = {"min": [0.0, 0.0, 0.0], "max": [0.6, 0.6, 0.6]}
OBSTACLE = {"shape": "box", "min": [0.5, 0.0, 0.0], "max": [0.6, 0.35, 0.6]}
POOL_TOP = 0.10
DROPS = 3


def pool_and_droplets(path, frames: int = 14, ids: bool = True, skip: int | None = None):
    """The synthetic Sequence: a pool at rest, and DROPS particles thrown from x = 0.05 that
    land on the pool's surface (then rest there)."""
    k = np.arange(R, 0.5, 2 * R)
    pool = np.stack(np.meshgrid(k, np.arange(R, POOL_TOP, 2 * R), k, indexing="ij"), -1).reshape(-1, 3)
    x0 = np.array([[0.05, 0.30, 0.20 + 0.1 * d] for d in range(DROPS)])
    v0 = np.array([[1.0, 1.0, 0.0]] * DROPS)
    rest = POOL_TOP + R
    meta = SequenceMeta(scene={"name": "pool", "obstacles": [OBSTACLE], "gravity": list(G)},
                        solver="synthetic", fps=FPS, particle_radius=R, domain=DOMAIN, up_axis="y",
                        attributes=["position", "velocity", "id"])
    writer = SequenceWriter.create(path, meta)
    for i in range(frames):
        t = i / FPS
        x = x0 + v0 * t + 0.5 * G * t * t
        v = v0 + G * t
        landed = x[:, 1] < rest
        x[landed, 1], v[landed] = rest, 0.0
        attrs = {"position": np.concatenate([pool, x]).astype(np.float32),
                 "velocity": np.concatenate([np.zeros_like(pool), v]).astype(np.float32)}
        if ids:
            attrs["id"] = np.arange(len(pool) + DROPS, dtype=np.int32)
        if i != skip:
            writer.write_frame(Frame(index=i, time=t, attributes=attrs, steps={"dt": np.array([1 / FPS])}))
    return writer.sequence(), len(pool)


def walled_scene(obstacles, domain) -> Scene:
    """A scene with these obstacles in this walled domain (to measure distances to its solids)."""
    fluid = {"shape": "box", "min": domain["min"], "max": [0.01] * 3}
    return Scene.model_validate({"name": "check", "domain": {**domain, "walls": True},
                                 "obstacles": obstacles, "fluids": [fluid]})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("splash")
    seq, n_pool = pool_and_droplets(root / "in")
    upsample(seq, root / "out", SplashParams(factor=8, seed=3))
    return seq, read_sequence(root / "out"), n_pool, root


def test_classifies_the_thrown_droplets_not_the_pool(run):
    """The thrown particles become splash after `enter` frames of free flight (their parent
    ids leave the output, their fine particles appear); no pool particle ever does; the
    droplets return to the bulk after they have rested for `leave` frames."""
    seq, out, n_pool, _ = run
    drops = set(range(n_pool, n_pool + DROPS))
    flagged = []
    for f in out:
        ids = set(f["id"][f["kind"] == ParticleKind.FLUID].tolist())
        assert set(range(n_pool)) <= ids                     # the pool stays bulk
        flagged.append(not (drops & ids))
        assert int(f.steps["splash_particles"][0]) == (DROPS if flagged[-1] else 0)
    # history needs frames 0, 1; two candidate frames (2, 3): splash from frame 3
    assert flagged[:3] == [False] * 3 and flagged[3]
    first_bulk_again = flagged.index(False, 3)
    assert all(flagged[3:first_bulk_again]) and not any(flagged[first_bulk_again:])   # no flicker


def test_hysteresis_enters_and_leaves_after_streaks():
    """A particle whose candidate flag flickers never becomes splash; a splash particle
    stays splash until its `leave`-th other frame in a row."""
    c = Classifier(ClassifyParams(enter=2, leave=3), G, FPS)
    ids = np.array([0, 1])
    j = np.array([-1, -1])
    got = []
    flags = [(1, 1), (0, 1), (1, 1), (0, 0), (1, 0), (0, 0), (0, 0), (0, 0)]
    for k, (a, b) in enumerate(flags):
        splash, _ = c.update(ids, np.zeros((2, 3)), np.array([a, b], bool), j if k == 0 else np.array([0, 1]))
        got.append(tuple(splash.tolist()))
    assert [s[0] for s in got] == [False] * 8
    assert [s[1] for s in got] == [False, True, True, True, True, False, False, False]


def test_fine_particles_hold_the_parents_volume_and_momentum(run):
    """At spawn (frame 3) each parent's `factor` fine particles hold its volume (2 r)^3
    (to float32 rounding of the radius) and its momentum, and lie inside its sphere."""
    seq, out, n_pool, _ = run
    f, parent = out[3], seq[3]
    fine = f["kind"] == ParticleKind.SPLASH
    assert fine.sum() == 8 * DROPS and np.all(f["id"][fine] >= FINE_ID_BASE)
    for d in range(DROPS):
        sel = slice(8 * d, 8 * d + 8)
        rad = f["radius"][fine][sel].astype(np.float64)
        assert particle_volume(rad).sum() == pytest.approx(particle_volume(R), rel=1e-6)
        pv = parent.velocity[n_pool + d].astype(np.float64)
        assert np.allclose(f.velocity[fine][sel].astype(np.float64).mean(0), pv, atol=1e-6)
        off = np.linalg.norm(f.position[fine][sel] - parent.position[n_pool + d], axis=1)
        assert np.all(off + rad <= R * (1 + 1e-5))


def test_a_lone_splash_particle_takes_the_velocity_spread_of_farther_neighbours():
    """A new splash particle with no splash neighbour within 4 r but 6 at 6-9 r, all moving in
    a linear field v = v0 + G0 x plus a random part: with the widest reach 4 r it gets no
    gradient and no spread (G = C = 0); with a wider reach the search widens until it finds
    them and recovers G0 (to the random part's accuracy) and a spread of about that part."""
    rng = np.random.default_rng(1)
    g0 = np.array([[2.0, 0.5, 0.0], [0.0, -1.0, 0.0], [0.3, 0.0, 1.5]])
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])
    others = dirs * R * rng.uniform(6.0, 9.0, size=(6, 1))
    noise = 0.01 * rng.normal(size=(6, 3))
    v0 = np.array([1.0, 2.0, 0.0])
    ov = v0 + others @ g0.T + noise
    here, vhere = np.zeros((1, 3)), v0[None, :]
    g, c = neighbour_motion(here, vhere, others, ov, 4.0 * R)
    assert np.all(g == 0) and np.all(c == 0)
    g, c = neighbour_motion(here, vhere, others, ov, 4.0 * R, 32.0 * R)
    assert np.allclose(g[0], g0, atol=0.2)
    assert 0.0 < np.sqrt(np.trace(c[0])) < 0.05


def test_fine_particles_fall_back_into_the_pool(run):
    """The fine particles fly on and re-enter the pool: every one is removed by the end, each
    re-entry recorded with its momentum and raising waves (no wave energy before the first,
    some after); none is ever in the obstacle or out of the domain."""
    seq, out, _, _ = run
    scene = walled_scene([OBSTACLE], DOMAIN)
    total = 0
    for f in out:
        energy = float(f.steps["splash_wave_energy"][0])
        assert (energy > 0.0) == (total + int(f.steps["splash_reentries"][0]) > 0)
        fine = f["kind"] == ParticleKind.SPLASH
        if fine.any():
            assert combined_solid_distance(scene, f.position[fine]).min() >= 0.0
        total += int(f.steps["splash_reentries"][0])
        assert f.steps["splash_reentry_momentum"].shape == (int(f.steps["splash_reentries"][0]), 3)
    assert total == 8 * DROPS and int(out[len(out) - 1].steps["splash_fine"][0]) == 0


def test_output_never_holds_a_volume_twice(run):
    """Every frame's output volume (bulk (2r)^3 each, fine particles (2 r_f)^3 each) is at most
    the input's: a parent written again once it is bulk has no fine particles left in flight;
    at the end (every droplet back in the pool) it is the input's."""
    seq, out, _, _ = run
    for f, g in zip(out, seq, strict=True):
        total = particle_volume(f["radius"].astype(np.float64)).sum()
        assert total <= particle_volume(R) * len(g) * (1 + 1e-6)
    assert total == pytest.approx(particle_volume(R) * len(g), rel=1e-6)
    assert not np.any(f["kind"] == ParticleKind.SPLASH)


def test_same_input_and_seed_give_bitwise_the_same_output(run, tmp_path):
    """A second run with the same seed writes bitwise the same frames; another seed differs."""
    seq, out, _, _ = run
    upsample(seq, tmp_path / "again", SplashParams(factor=8, seed=3))
    upsample(seq, tmp_path / "other", SplashParams(factor=8, seed=4))
    again, other = read_sequence(tmp_path / "again"), read_sequence(tmp_path / "other")
    for a, b in zip(out, again, strict=True):
        for k in a.attributes:
            assert np.array_equal(a[k], b[k])
    assert not np.array_equal(out[5].position, other[5].position)


def _path(x, v, radius, drag, h, steps, solids):
    xs, vs = [x], [v]
    for _ in range(steps):
        x, v = fly(x, v, radius, drag, G, h, 1, solids)
        xs.append(x)
        vs.append(v)
    return np.array(xs), np.array(vs)


def test_flight_is_gravity_plus_quadratic_drag():
    """Away from solids the sub-step states follow dv/dt = g - k |v| v: the five-point
    derivative of the velocities matches it within 1e-6 relative; without drag the path is
    the exact parabola."""
    solids = Solids({}, {"min": [-10.0] * 3, "max": [10.0] * 3}, "cpu")
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.1, 0.1, (20, 3))
    v = rng.normal(0.0, 3.0, (20, 3))
    radius = np.full(20, 0.5e-3)
    drag = AirDrag()
    h = 1e-3
    xs, vs = _path(x, v, radius, drag, h, 40, solids)
    dvdt = (vs[:-4] - 8 * vs[1:-3] + 8 * vs[3:-1] - vs[4:]) / (12 * h)
    k = drag.coefficient(radius)[None, :, None]
    vk = vs[2:-2]
    want = G - k * np.linalg.norm(vk, axis=2, keepdims=True) * vk
    assert np.abs(dvdt - want).max() <= 1e-6 * np.linalg.norm(want, axis=2).min()
    xs0, _ = _path(x, v, radius, AirDrag(rho_air=0.0), 1.0 / 30, 5, solids)
    t = np.arange(6)[:, None, None] / 30
    assert np.allclose(xs0, x + v * t + 0.5 * G * t * t, rtol=0, atol=1e-12)


def test_particles_never_enter_an_obstacle_or_leave_the_domain():
    """Particles shot in every direction at a box and a sphere inside a walled domain stay
    outside both and inside the walls after every frame."""
    scene = {"obstacles": [{"shape": "box", "min": [0.3, 0.0, 0.3], "max": [0.7, 0.4, 0.7]},
                           {"shape": "sphere", "center": [0.5, 0.7, 0.5], "radius": 0.12}]}
    domain = {"min": [0.0] * 3, "max": [1.0] * 3}
    solids = Solids(scene, domain, "cpu")
    check = walled_scene(scene["obstacles"], domain)
    rng = np.random.default_rng(2)
    x = np.column_stack([rng.uniform(0.05, 0.25, 300), rng.uniform(0.5, 0.95, 300), rng.uniform(0.05, 0.95, 300)])
    v = rng.normal(0.0, 4.0, (300, 3)) + [3.0, 0.0, 0.0]
    radius = np.full(300, 0.005)
    for _ in range(30):
        x, v = fly(x, v, radius, AirDrag(), G, 1.0 / 30, 4, solids)
        assert combined_solid_distance(check, x).min() >= 0.0


@pytest.mark.parametrize("case", ["no_ids", "factor", "missing", "damping"])
def test_bad_input_exits_2(tmp_path, case):
    """Input without ids, a factor below 2, a missing frame and a negative wave damping are
    refused (exit 2) with a message naming the field, option or file, and nothing is written."""
    seq, _ = pool_and_droplets(tmp_path / "in", frames=4, ids=case != "no_ids",
                               skip=2 if case == "missing" else None)
    args = ["splash", str(tmp_path / "in"), "-o", str(tmp_path / "out")]
    if case == "factor":
        args += ["--factor", "1"]
    if case == "damping":
        args += ["--damping", "-1"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    text = " ".join(res.output.split())
    want = {"no_ids": "has no 'id'", "factor": "factor", "missing": "frame_00002.npz", "damping": "damping"}
    assert want[case] in text
    assert not (tmp_path / "out" / "frames").exists() or not any((tmp_path / "out" / "frames").iterdir())


def test_cli_output_is_a_sequence_that_export_and_render_read(tmp_path):
    """`embrun splash` writes a Sequence derived from its input, which `embrun export` and
    `embrun render` (fine particles drawn at their own radius) read."""
    import embrun.cli  # noqa: F401  (registers the commands)

    pool_and_droplets(tmp_path / "in", frames=6)
    runner = CliRunner()
    res = runner.invoke(app, ["splash", str(tmp_path / "in"), "--factor", "4", "--seed", "1"])
    assert res.exit_code == 0, res.output
    out = read_sequence(tmp_path / "in" / "splash")
    assert out.derived_from["process"] == "splash" and out.derived_from["params"]["factor"] == 4
    assert out.meta["attributes"] == ["position", "velocity", "id", "kind", "radius"]
    for args in (["export", str(out.path), "-f", "ply"],
                 ["render", str(out.path), "--width", "64", "--height", "48", "--frames", "3:5"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output


def test_stateful_post_process_refuses_a_selection(run, tmp_path):
    """Splash upsampling carries state from frame to frame: a selection of frames is refused
    naming the parameter, before anything is written."""
    from embrun.errors import SequenceError
    from embrun.splash import SplashUpsampling

    seq = run[0]
    with pytest.raises(SequenceError, match="frames"):
        SplashUpsampling().run(seq, tmp_path / "b", frames=[2, 3])
    assert not (tmp_path / "b").exists()


class _Stop(Exception):
    pass


def _stop_after(frame: int):
    def progress(done, total, index):
        if index == frame:
            raise _Stop
    return progress


def _same_frames(a, b) -> None:
    assert len(a) == len(b)
    for fa, fb in zip(a, b, strict=True):
        assert fa.time == fb.time and set(fa.attributes) == set(fb.attributes) and set(fa.steps) == set(fb.steps)
        for k in fa.attributes:
            assert np.array_equal(fa[k], fb[k]), (fa.index, k)
        for k in fa.steps:
            assert np.array_equal(fa.steps[k], fb.steps[k]), (fa.index, k)


@pytest.mark.parametrize("stop", [4, 8])
def test_resume_goes_on_bitwise_like_an_uninterrupted_run(run, tmp_path, stop):
    """A run stopped after frame `stop` (fine particles in flight at 4, re-entries and waves
    at 8) and resumed writes bitwise the frames of the uninterrupted run (positions,
    velocities, ids, kinds, radii and every step diagnostic), computing only the frames after
    the last checkpoint; resuming with another seed is refused naming it."""
    from embrun.errors import SequenceError

    seq, out, _, _ = run
    params = SplashParams(factor=8, seed=3)
    with pytest.raises(_Stop):
        upsample(seq, tmp_path / "r", params, progress=_stop_after(stop))
    assert len(read_sequence(tmp_path / "r")) == stop + 1
    with pytest.raises(SequenceError, match="seed"):
        upsample(seq, tmp_path / "r", SplashParams(factor=8, seed=4), resume=True)
    done = upsample(seq, tmp_path / "r", params, resume=True)
    assert done == list(range(stop + 1, len(seq)))
    _same_frames(out, read_sequence(tmp_path / "r"))


def test_resume_without_a_usable_last_checkpoint_starts_from_an_earlier_one(run, tmp_path):
    """A missing or corrupt last checkpoint (killed while writing it) and a checkpoint left by
    a run with other parameters are not taken back: the resume goes on from the last good
    one (or the first frame) and still writes the uninterrupted run's frames bitwise."""
    seq, out, _, _ = run
    params = SplashParams(factor=8, seed=3)
    folder = tmp_path / "r"
    with pytest.raises(_Stop):
        upsample(seq, folder, params, progress=_stop_after(6))
    (folder / "checkpoints" / "state_00006.npz").write_bytes(b"not a zip")
    (folder / "checkpoints" / "state_00005.npz").unlink()
    assert upsample(seq, folder, params, resume=True) == list(range(5, len(seq)))
    _same_frames(out, read_sequence(folder))
    # a finished run with seed 4 over it, stopped at frame 2: its frames 3.. are still the
    # seed-3 ones, with their seed-3 checkpoints, which a seed-4 resume must not take
    other = SplashParams(factor=8, seed=4)
    with pytest.raises(_Stop):
        upsample(seq, folder, other, progress=_stop_after(2))
    assert upsample(seq, folder, other, resume=True) == list(range(3, len(seq)))
    upsample(seq, tmp_path / "o", other)
    _same_frames(read_sequence(tmp_path / "o"), read_sequence(folder))


def test_cli_resume_continues_the_output(tmp_path):
    """`embrun splash --resume` continues an interrupted output and ends as the full run."""
    import embrun.cli  # noqa: F401  (registers the commands)

    seq, _ = pool_and_droplets(tmp_path / "in", frames=8)
    with pytest.raises(_Stop):
        upsample(seq, tmp_path / "out", SplashParams(factor=4, seed=1), progress=_stop_after(4))
    runner = CliRunner()
    res = runner.invoke(app, ["splash", str(tmp_path / "in"), "-o", str(tmp_path / "out"), "--factor", "4",
                              "--seed", "1", "--resume"])
    assert res.exit_code == 0, res.output
    upsample(seq, tmp_path / "full", SplashParams(factor=4, seed=1))
    _same_frames(read_sequence(tmp_path / "full"), read_sequence(tmp_path / "out"))


@pytest.mark.parametrize("follow", [True, False])
def test_fine_particles_fly_ballistically_and_follow_their_parent_at_frame_boundaries(tmp_path, follow):
    """A droplet pushed off its parabola by a steady sideways acceleration of 0.2 g (still
    splash: within the classifier's tolerance), without air drag. Between two output frames
    every fine particle moves as free flight from its state at the first (x + v dt + g dt^2/2,
    velocity v + g dt) plus, with ``follow``, one shift at the frame boundary shared by all its
    siblings: its parent's deviation from free flight over the frame (0.2 g dt^2 / 2 sideways,
    1.1 mm), within 1e-5 m and 1e-4 m/s (float32 frames). So with ``follow`` the fine
    particles' centroid keeps its place relative to the parent (within 1e-5 m); without, it
    drifts from it as 0.2 g t^2 / 2 (within 0.1 %)."""
    k = np.arange(R, 0.5, 2 * R)
    pool = np.stack(np.meshgrid(k, np.arange(R, POOL_TOP, 2 * R), k, indexing="ij"), -1).reshape(-1, 3)
    x0, v0, push = np.array([0.1, 0.3, 0.3]), np.array([0.5, 1.0, 0.0]), np.array([0.2 * 9.81, 0.0, 0.0])
    meta = SequenceMeta(scene={"name": "pushed", "gravity": list(G)}, solver="synthetic", fps=FPS, particle_radius=R,
                        domain=DOMAIN, up_axis="y", attributes=["position", "velocity", "id"])
    writer = SequenceWriter.create(tmp_path / "in", meta)
    frames = 12
    for i in range(frames):
        t = i / FPS
        x, v = x0 + v0 * t + 0.5 * (G + push) * t * t, v0 + (G + push) * t
        writer.write_frame(Frame(index=i, time=t, attributes={
            "position": np.vstack([pool, x]).astype(np.float32),
            "velocity": np.vstack([np.zeros_like(pool), v]).astype(np.float32),
            "id": np.arange(len(pool) + 1, dtype=np.int32)}, steps={}))
    upsample(writer.sequence(), tmp_path / "out", SplashParams(factor=8, seed=1, follow=follow,
                                                               drag=AirDrag(rho_air=0.0)))
    out, dt = read_sequence(tmp_path / "out"), 1.0 / FPS
    shift = 0.5 * push * dt * dt if follow else np.zeros(3)
    checked = 0
    for a, b in zip(list(out)[:-1], list(out)[1:], strict=True):
        fa, fb = a["kind"] == ParticleKind.SPLASH, b["kind"] == ParticleKind.SPLASH
        common, ia, ib = np.intersect1d(a["id"][fa], b["id"][fb], return_indices=True)
        if len(common) == 0:
            continue
        xa, va = a.position[fa][ia].astype(np.float64), a.velocity[fa][ia].astype(np.float64)
        xb, vb = b.position[fb][ib].astype(np.float64), b.velocity[fb][ib].astype(np.float64)
        free_x, free_v = xa + va * dt + 0.5 * G * dt * dt, va + G * dt
        assert np.abs(xb - free_x - shift).max() <= 1e-5
        assert np.abs(vb - free_v - (push * dt if follow else 0.0)).max() <= 1e-4
        checked += 1
    assert checked >= 5
    # the same fine particles at their spawn and at their last frame: how far their centroid
    # moved from the parent's path (the blue-noise offsets' mean is not zero at spawn)
    flying = [f for f in out if np.any(f["kind"] == ParticleKind.SPLASH)]
    first, last = flying[0], flying[-1]
    assert last.time - first.time >= 5 * dt

    def off_parent(f, ids):
        sel = np.isin(f["id"], ids)
        t = f.time
        return f.position[sel].astype(np.float64).mean(0) - (x0 + v0 * t + 0.5 * (G + push) * t * t)

    ids = last["id"][last["kind"] == ParticleKind.SPLASH]
    drift = np.linalg.norm(off_parent(last, ids) - off_parent(first, ids))
    free = 0.5 * np.linalg.norm(push) * (last.time - first.time) ** 2
    assert drift <= 1e-5 if follow else drift == pytest.approx(free, rel=1e-3)
