"""FLIP/PIC/APIC liquid: hydrostatics, volume, Martin & Moyce surge front, transfers'
conservation, mesh obstacles, checkpoints, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from embrun import backend
from embrun.scene import SceneError, scene_from_dict
from embrun.solver import make_solver

REFERENCE = Path("/work/shared/reference/dam_break_front.csv")


def _solver(spec: dict):
    backend.init()
    return make_solver(scene_from_dict(spec, check_geometry=False), "cpu")


def _run(s, end_time: float, every=None):
    t = 0.0
    while t < end_time - 1e-9:
        dt = min(s.max_stable_dt(), end_time - t)
        s.step(dt)
        t += dt
        if every is not None:
            every(s, t)
    return t


def _dam(a: float, cells_per_a: int, **solver) -> dict:
    return {
        "domain": {"min": [0, 0, 0], "max": [4 * a, 2.5 * a, a]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [a, 2 * a, a]}],
        "solver": {"type": "flip", "cell_size": a / cells_per_a, **solver},
    }


def test_hydrostatic_tank_comes_to_rest_and_keeps_volume():
    s = _solver({
        "domain": {"min": [0, 0, 0], "max": [0.2, 0.2, 0.1]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.2, 0.1, 0.1]}],
        "solver": {"type": "flip", "resolution": 16},
    })
    s.step(1e-3)
    v0 = s.liquid_volume()
    assert v0 == pytest.approx(0.2 * 0.1 * 0.1, rel=0.02)
    _run(s, 0.3)
    early = s.max_speed()
    _run(s, 0.7)
    # one step of free fall gives g*dt ~ 0.1 m/s; the start-up sloshing decays towards 0
    # (measured: max speed 0.03 m/s at 0.2 s, 0.009 m/s at 1 s; rms 0.0008 m/s)
    assert s.max_speed() < 0.5 * early
    assert s.max_speed() < 0.015
    v = s.state()["velocity"]
    assert np.sqrt(np.mean(np.sum(v * v, axis=1))) < 0.002
    assert s.liquid_volume() == pytest.approx(v0, rel=0.01)
    y = s.state()["position"][:, 1]
    assert y.max() < 0.1 + 0.5 * s.h


def _reference_front() -> np.ndarray:
    """All (T, Z) rows of the Martin & Moyce file (comment and header lines skipped)."""
    rows = [line.split(",") for line in REFERENCE.read_text().splitlines() if line[:1].isdigit()]
    return np.asarray(rows, dtype=np.float64)


def _cell_counts(s) -> np.ndarray:
    nx, ny, nz = s.grid.dims
    c = np.clip(np.floor(s.state()["position"] / s.h).astype(np.int64), 0, np.array([nx, ny, nz]) - 1)
    return np.bincount(c[:, 0] + nx * (c[:, 1] + ny * c[:, 2]), minlength=nx * ny * nz)


@pytest.fixture(scope="module")
def dam_break_3s():
    """The coarse dam break (6 cells per column width) over 3 s, default solver settings."""
    s = _solver(_dam(0.1, 6))
    s.step(1e-3)
    v0, n0 = s.liquid_volume(), s.num_particles()
    rec = {"vol": [], "max_count": [], "removed": 0.0, "air_with_particles": 0}

    def record(s, t):
        rec["vol"].append(s.liquid_volume() / v0)
        rec["removed"] += s.step_stats["particles_removed"]
        if len(rec["vol"]) % 10 == 0:
            rec["max_count"].append(int(_cell_counts(s).max()))

    _run(s, 3.0, every=record)
    rec["vol"] = np.asarray(rec["vol"])
    print(f"dam break 3 s: volume {rec['vol'].min():.4f}..{rec['vol'].max():.4f}, max per cell "
          f"{max(rec['max_count'])}, removed {rec['removed'] / n0:.4f}")
    return s, n0, rec


def test_cells_holding_particles_are_liquid():
    """The pile-up's root cause: cells holding particles were marked AIR by the level set."""
    s = _solver(_dam(0.1, 6, reseed=False))
    bad = []

    def check(s, t):
        # the flags of a step come from the particles at its start: bin them the same way
        s.cells.build(s.particles.x, s.particles.n)
        held = (s.cells.cell_end.numpy() - s.cells.cell_start.numpy()) > 0
        from embrun.grid import levelset

        levelset.build_liquid(s.grid, s.particles.x, s.cells, s.spacing)
        flags = s.grid.flags.numpy()
        bad.append(int(np.count_nonzero(held & (flags != 1))))

    _run(s, 0.4, every=check)
    # before the fix: up to 266 such cells per step (of ~500 liquid cells)
    assert max(bad) == 0, bad


def test_dam_break_particles_do_not_pile_up(dam_break_3s):
    """Pressure holes inside the liquid sucked particles into piles (up to 516 in one cell,
    2 x 1000 against the walls, 35 % removed by reseeding, volume down to 48 %)."""
    s, n0, rec = dam_break_3s
    ppc = s.cfg.particles_per_cell
    # measured after the fix: at most 18 particles in a cell (reseeding caps 2 ppc = 16 per
    # step), 7.9 % of the particles removed over 3 s, level-set volume 0.92..1.05 of the start
    assert max(rec["max_count"]) <= 3 * ppc, rec["max_count"]
    assert rec["removed"] <= 0.12 * n0, rec["removed"] / n0
    assert rec["vol"].min() > 0.9 and rec["vol"].max() < 1.1, (rec["vol"].min(), rec["vol"].max())


@pytest.mark.xfail(strict=True, reason=(
    "open: after the pile-up fix the level-set volume of the 6-cell dam break stays within "
    "0.92..1.05 of the start (was 0.48), not within 2 %; the level-set measure itself moves "
    "by +-1.5 % from step to step at this resolution and reads 8 % low for randomly placed "
    "particles of the same count (see the FLIP report)"))
def test_dam_break_keeps_volume_over_three_seconds(dam_break_3s):
    s, _, rec = dam_break_3s
    vols = rec["vol"]
    assert np.max(np.abs(vols - 1.0)) < 0.02, (vols.min(), vols.max())
    assert s.step_stats["pressure_residual"] <= 1e-3


@pytest.mark.xfail(strict=True, reason=(
    "open: the inviscid, free-slip front leads Martin & Moyce by 12-13 % at 8 cells per "
    "column width (16 cells: 12-17 %) at the reference points with T < 3"))
def test_dam_break_surge_front_against_martin_moyce():
    """Front = furthest zero crossing of the liquid level set, Z = x / a against T = t sqrt(2g/a).

    Requirement: |Z_sim - Z_ref| / Z_ref <= 0.10 at every reference point with T < 3. All of
    them are compared, from the first (T = 0.83) on; none is dropped, although the gate
    removal of the experiment slows its early front.
    """
    a = 0.1
    s = _solver(_dam(a, 8, max_dt=0.004))
    scale = np.sqrt(2 * 9.81 / a)
    hist = []

    def record(s, t):
        nx, ny, nz = s.grid.dims
        phi = s.grid.phi.numpy().reshape(nz, ny, nx).min(axis=(0, 1))
        i = int(np.nonzero(phi < 0)[0].max())
        x = (i + 1) * s.h if i + 1 >= nx else (i + 0.5 + phi[i] / (phi[i] - phi[i + 1])) * s.h
        hist.append((t * scale, x / a))

    _run(s, 3.0 / scale, every=record)
    hist = np.asarray(hist)
    ref = _reference_front()
    ref = ref[ref[:, 0] < 3.0]
    assert len(ref) == 4
    sim = np.interp(ref[:, 0], hist[:, 0], hist[:, 1])
    err = sim / ref[:, 1] - 1.0
    assert np.all(np.abs(err) <= 0.10), np.round(err, 3)


def test_simulate_writes_a_flip_sequence(tmp_path):
    """End to end through the driver: frames with positions, velocities and stable ids."""
    from embrun.io.sequence import read_sequence
    from embrun.simulation import simulate

    scene = scene_from_dict({
        "domain": {"min": [0, 0, 0], "max": [0.16, 0.12, 0.08]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.06, 0.08, 0.08]}],
        "solver": {"type": "flip", "resolution": 16},
        "output": {"fps": 30, "end_time": 0.1, "attributes": ["position", "velocity", "id"]},
    }, check_geometry=False)
    backend.init()
    summary = simulate(scene, tmp_path / "run", device="cpu")
    seq = read_sequence(tmp_path / "run")
    # frame 0 is the initial state; 0.1 s at 30 fps adds 3 frames
    assert summary.solver == "flip" and len(seq) == 4 and summary.frames_written >= 3
    first, last = seq[0], seq[len(seq) - 1]
    assert last.time == pytest.approx(0.1, abs=1e-6)
    for f in (first, last):
        n = len(f)
        assert f.position.shape == (n, 3) and f.position.dtype == np.float32
        assert f.velocity.shape == (n, 3) and np.all(np.isfinite(f.velocity))
        assert f["id"].shape == (n,) and np.all(np.diff(f["id"]) > 0)
    # the column collapses: it falls and spreads along x, and stays in the domain
    assert last.velocity[:, 1].mean() < -0.1
    assert last.position[:, 0].max() > first.position[:, 0].max() + 0.005
    assert np.all(last.position >= 0.0) and np.all(last.position <= np.array([0.16, 0.12, 0.08]))


def _rotating_blob(transfer: str):
    s = _solver({
        "domain": {"min": [0, 0, 0], "max": [0.5, 0.5, 0.5]},
        "gravity": [0, 0, 0],
        "fluids": [{"shape": "sphere", "center": [0.25, 0.25, 0.25], "radius": 0.15}],
        "solver": {"type": "flip", "resolution": 16, "transfer": transfer, "reseed": False},
    })
    st = s.state()
    r = st["position"] - np.float32(0.25)
    v = np.cross(np.array([0.0, 0.0, 4.0], dtype=np.float32), r).astype(np.float32)  # omega = 4 rad/s
    s.particles.load(st["position"], v, ids=st["id"])

    def measures():
        st = s.state()
        x, v = st["position"].astype(np.float64), st["velocity"].astype(np.float64)
        lz = np.sum(np.cross(x - x.mean(axis=0), v)[:, 2])
        return lz, 0.5 * np.sum(v * v)

    l0, e0 = measures()
    for _ in range(20):
        s.step(0.01)
    l1, e1 = measures()
    return l1 / l0, e1 / e0


def test_apic_keeps_angular_momentum_and_flip_keeps_energy():
    pic_l, pic_e = _rotating_blob("pic")
    apic_l, _ = _rotating_blob("apic")
    _, flip_e = _rotating_blob("flip")
    # measured (16 cells across the box, 20 steps of 0.01 s): L kept PIC 0.51, APIC 0.93;
    # kinetic energy kept PIC 0.27, FLIP 0.92
    assert apic_l > 0.9, apic_l
    assert 1.0 - apic_l < 0.25 * (1.0 - pic_l), (apic_l, pic_l)
    assert flip_e > pic_e + 0.2, (flip_e, pic_e)


def test_liquid_never_enters_a_mesh_obstacle(tmp_path):
    from embrun.geometry.mesh import save_mesh, sphere_mesh
    from embrun.geometry.sdf import signed_distance
    from embrun.scene import MeshShape

    path = tmp_path / "ball.obj"
    save_mesh(sphere_mesh((0.15, 0.08, 0.1), 0.06, subdivisions=2), path)
    obstacle = {"shape": "mesh", "path": str(path)}
    s = _solver({
        "domain": {"min": [0, 0, 0], "max": [0.3, 0.3, 0.2]},
        "fluids": [{"shape": "box", "min": [0.08, 0.17, 0.05], "max": [0.22, 0.27, 0.15]}],
        "obstacles": [obstacle],
        "solver": {"type": "flip", "resolution": 24},
    })
    shape = MeshShape(**obstacle)
    worst = []

    def check(s, t):
        worst.append(float(signed_distance(shape, s.state()["position"]).min()))

    _run(s, 0.3, every=check)
    # particles reach the ball (the falling block is directly above it)...
    assert min(worst) < 0.5 * s.h
    # ...and never go inside it (the particle radius is h/4)
    assert min(worst) > -0.05 * s.h, min(worst) / s.h


def test_checkpoint_restore_is_bitwise():
    s = _solver(_dam(0.1, 6))
    for _ in range(3):
        s.step(s.max_stable_dt())
    ck = s.checkpoint()
    dts = []
    for _ in range(4):
        dts.append(s.max_stable_dt())
        s.step(dts[-1])
    a = s.state()
    s.restore(ck)
    for dt in dts:
        s.step(dt)
    b = s.state()
    for key in ("position", "velocity", "id"):
        assert np.array_equal(a[key], b[key]), key
    assert np.all(np.diff(a["id"]) > 0)


@pytest.mark.parametrize(
    ("solver", "match"),
    [
        ({"resolution": 4}, "at least 8 cells"),
        ({"cell_size": 0.2}, "at least 8 cells"),
        ({"resolution": 1024}, "GiB"),
    ],
)
def test_bad_grids_are_refused(solver, match):
    with pytest.raises(SceneError, match=match):
        _solver({
            "domain": {"min": [0, 0, 0], "max": [1, 1, 1]},
            "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [1, 0.5, 1]}],
            "solver": {"type": "flip", **solver},
        })


def test_zero_cell_size_is_refused_by_the_schema():
    with pytest.raises(SceneError, match="cell_size"):
        scene_from_dict({"fluids": [{"shape": "box", "min": [0, 0, 0], "max": [1, 1, 1]}],
                         "solver": {"type": "flip", "cell_size": 0.0}}, check_geometry=False)
