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


def test_dam_break_keeps_volume_over_three_seconds():
    s = _solver(_dam(0.1, 6))
    s.step(1e-3)
    v0 = s.liquid_volume()
    vols = []
    _run(s, 3.0, every=lambda s, t: vols.append(s.liquid_volume()))
    vols = np.asarray(vols)
    assert np.max(np.abs(vols / v0 - 1.0)) < 0.02, (vols.min() / v0, vols.max() / v0)
    assert s.step_stats["pressure_residual"] <= 1e-3


def test_dam_break_surge_front_against_martin_moyce():
    """Front = furthest zero crossing of the liquid level set, over the first T < 3.

    Measured: this inviscid, free-slip model leads Martin & Moyce by 9-11 % at 8 cells
    per column width (max-particle front: 14-18 %); their gate and the floor's friction
    slow the experiment. Asserted: ahead of the data, by at most 12 %.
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
    ref = np.loadtxt(REFERENCE, delimiter=",", comments="#", skiprows=9)
    ref = ref[ref[:, 0] < 3.0]
    assert len(ref) >= 3
    sim = np.interp(ref[:, 0], hist[:, 0], hist[:, 1])
    err = sim / ref[:, 1] - 1.0
    assert np.all(err > 0.0) and np.all(err < 0.12), np.round(err, 3)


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
    # measured (16 cells across the box, 20 steps): PIC keeps ~0.6 of L, APIC ~0.99
    assert apic_l > 0.95, apic_l
    assert 1.0 - apic_l < 0.2 * (1.0 - pic_l), (apic_l, pic_l)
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
