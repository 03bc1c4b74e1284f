"""FLIP/PIC/APIC liquid: hydrostatics, volume, Martin & Moyce surge front, transfers'
conservation, mesh obstacles, checkpoints, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from embrun import backend
from embrun.scene import SceneError, scene_from_dict
from embrun.solver import make_solver
from embrun.validation import martin_moyce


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
    # (measured with the ghost-fluid interface fraction clamped at 0.5: max speed 2e-5 m/s at
    # 0.3 s and at 1 s; clamped at 0.01 the surface cells kept it stirred: 0.03 m/s at 0.2 s,
    # 0.009 m/s at 1 s)
    assert s.max_speed() < max(0.5 * early, 1e-3)
    assert s.max_speed() < 1e-3  # 0.009 m/s with the interface fraction clamped at 0.01
    v = s.state()["velocity"]
    assert np.sqrt(np.mean(np.sum(v * v, axis=1))) < 0.002
    assert s.liquid_volume() == pytest.approx(v0, rel=0.01)
    y = s.state()["position"][:, 1]
    assert y.max() < 0.1 + 0.5 * s.h


def _cell_counts(s) -> np.ndarray:
    nx, ny, nz = s.grid.dims
    c = np.clip(np.floor(s.state()["position"] / s.h).astype(np.int64), 0, np.array([nx, ny, nz]) - 1)
    return np.bincount(c[:, 0] + nx * (c[:, 1] + ny * c[:, 2]), minlength=nx * ny * nz)


def _interior_density(s) -> float:
    """Mean particle count of the interior liquid cells (fluid, six fluid neighbours, off the
    walls) over the seeding count: above 1 the liquid is compressed, below 1 thinned."""
    nx, ny, nz = s.grid.dims
    fluid = (s.grid.flags.numpy() == 1).reshape(nz, ny, nx)
    inner = np.zeros_like(fluid)
    core = fluid[1:-1, 1:-1, 1:-1]
    for axis in range(3):
        for shift in (-1, 1):
            core = core & np.roll(fluid, shift, axis)[1:-1, 1:-1, 1:-1]
    inner[1:-1, 1:-1, 1:-1] = core
    return float(_cell_counts(s)[inner.ravel()].mean() / s.cfg.particles_per_cell)


@pytest.fixture(scope="module")
def dam_break_3s():
    """The coarse dam break (6 cells per column width) over 3 s, default solver settings."""
    s = _solver(_dam(0.1, 6))
    s.step(1e-3)
    v0, n0 = s.liquid_volume(), s.num_particles()
    rec = {"vol": [], "particle_vol": [], "density": [], "max_count": [], "removed": 0.0}

    def record(s, t):
        rec["vol"].append(s.liquid_volume() / v0)
        rec["particle_vol"].append(s.particle_volume() / (n0 * s.h**3 / s.cfg.particles_per_cell))
        rec["removed"] += s.step_stats["particles_removed"]
        if len(rec["vol"]) % 10 == 0:
            rec["max_count"].append(int(_cell_counts(s).max()))
            rec["density"].append(_interior_density(s))

    _run(s, 3.0, every=record)
    for key in ("vol", "particle_vol", "density"):
        rec[key] = np.asarray(rec[key])
    print(f"dam break 3 s: level-set volume {rec['vol'].min():.4f}..{rec['vol'].max():.4f}, particle volume "
          f"{rec['particle_vol'].min():.4f}..{rec['particle_vol'].max():.4f}, interior density "
          f"{rec['density'].min():.4f}..{rec['density'].max():.4f}, max per cell {max(rec['max_count'])}, "
          f"removed {rec['removed'] / n0:.4f}")
    return s, n0, rec


def test_cells_holding_particles_are_liquid():
    """The pile-up's root cause: cells holding particles were marked AIR by the level set."""
    s = _solver(_dam(0.1, 6, reseed=False))
    bad = []

    def check(s, t):
        # the flags of a step come from the particles at its start: bin them the same way
        s.rasterize()
        held = (s.cells.cell_end.numpy() - s.cells.cell_start.numpy()) > 0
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
    # step), 7.9 % of the particles removed over 3 s, level-set volume 0.92..1.05 of the start;
    # with the density correction: at most 15 in a cell, none removed, 0.970..1.075
    assert max(rec["max_count"]) <= 3 * ppc, rec["max_count"]
    assert rec["removed"] <= 0.12 * n0, rec["removed"] / n0
    assert rec["vol"].min() > 0.9 and rec["vol"].max() < 1.1, (rec["vol"].min(), rec["vol"].max())


def test_dam_break_keeps_volume_over_three_seconds(dam_break_3s):
    """Volume: the dam break keeps its liquid volume within 2 % over 3 s.

    The liquid volume is the particles' volume at the seeding density, N h^3 / ppc (as SPH
    counts mass / rest density), and it only means a volume while the particles stay at that
    density: the interior cells (fluid with six fluid neighbours, off the walls; 60 to 180 of
    them) must hold ppc particles on average, with no compression or thinning (the density
    correction of the FLIP solver acts on both: it keeps the count and spreads over-full
    cells). The mean over ~120 cells of counts near 8 moves by about 3 % from sample to
    sample, so each sample gets 8 % and their time mean 2 %.

    Measured (6 cells per column width, 301 steps, every 10th sampled for the density):
    particle volume 1.0000..1.0009, interior density 0.977..1.030 of ppc, time mean 0.998.
    Without the density correction: particle volume down to 0.919 (8.7 % removed from
    over-full cells, up to 18 in a cell), interior density 0.943..1.036, time mean 0.992.

    The level-set volume (cells of phi < 0, the surface the pressure solve sees) is a noisy
    measure at this resolution, +-1.5 % from step to step and 8 % low for randomly placed
    particles: measured 0.970..1.075 (0.937..1.084 without the correction; at 12 cells per
    column width 0.968..1.015); the pile-up test bounds it.
    """
    s, _, rec = dam_break_3s
    vol, dens = rec["particle_vol"], rec["density"]
    assert np.max(np.abs(vol - 1.0)) < 0.02, (vol.min(), vol.max())
    assert np.max(np.abs(dens - 1.0)) < 0.08, (dens.min(), dens.max())
    assert abs(dens.mean() - 1.0) < 0.02, dens.mean()
    assert s.step_stats["pressure_residual"] <= 1e-3


def test_dam_break_surge_front_against_martin_moyce():
    """Front = furthest zero crossing of the liquid level set, Z = x / a against T = t sqrt(2g/a).

    Requirement: |Z_sim - Z_ref| / Z_ref <= 0.10 at every reference point with T < 3. All of
    them are compared, from the first (T = 0.83) on; none is dropped, although the gate
    removal of the experiment slows its early front.

    Their tank was no-slip; the scene's walls get friction through material.boundary_viscosity
    (the no-slip viscous term at the solid faces, see MACGrid.apply_forces). Measured errors at
    the four points, 8 cells per column width: free slip +8.8, +14.6, +12.7, +11.1 %;
    boundary_viscosity 0.0002 m^2/s (the SPH dam-break scene's value) +8.1, +12.9, +9.9,
    +4.3 %; 0.0003: +7.9, +12.7, +6.7, +2.4 %; 0.0005 m^2/s (tested) +7.0, +8.3, +4.6, -1.9 %, and
    +6.9, +6.4, +1.9, -1.9 % with the ghost-fluid interface fraction clamped at 0.5, not 0.01.
    At 16 cells per column width with 0.0005: +9.7, +9.1, +2.1, -1.9 % (not tested: 3 s).
    The front at T = 1.2 barely moves with friction up to 0.0003 m^2/s, nor (measured before
    the density correction) with a bulk grid viscosity of 0.001 m^2/s. Other front measures,
    8 cells, 0.0005: 99th percentile x of the particles within h of the floor +7.8, +10.9,
    +3.9, -2.6 %; furthest particle +9.2, +13.0, +6.1, -0.7 %.
    """
    a = 0.1
    spec = _dam(a, 8, max_dt=0.004)
    spec["material"] = {"boundary_viscosity": 0.0005}
    s = _solver(spec)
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
    ref = martin_moyce()
    ref = ref[ref[:, 0] < 3.0]
    assert len(ref) == 4
    sim = np.interp(ref[:, 0], hist[:, 0], hist[:, 1])
    err = sim / ref[:, 1] - 1.0
    assert np.all(np.abs(err) <= 0.10), np.round(err, 3)


def test_wall_friction_is_the_no_slip_viscous_term():
    """u /= 1 + 2 nu dt / h^2 per wall beside a tangential face; normal solid faces get 0."""
    from embrun.grid.mac import FLUID, MACGrid

    backend.init()
    n, h, nu, dt = 8, 0.1, 0.1, 0.01
    g = MACGrid((0.0, 0.0, 0.0), h, (n, n, n), True, "cpu")
    g.flags.fill_(FLUID)
    g.vel[0].fill_(1.0)
    g.apply_forces((0.0, 0.0, 0.0), dt, nu)
    u = g.vel[0].numpy().reshape(n, n, n + 1)  # [k, j, i]
    k = 2.0 * nu * dt / h**2
    assert np.all(u[:, :, 0] == 0) and np.all(u[:, :, n] == 0)  # the x walls: normal faces
    assert u[3, 3, 4] == pytest.approx(1.0)  # away from the walls
    assert u[3, 0, 4] == pytest.approx(1.0 / (1.0 + k))  # on the floor
    assert u[0, 0, 4] == pytest.approx(1.0 / (1.0 + 2.0 * k))  # floor and a z wall
    g.vel[0].fill_(1.0)
    g.apply_forces((0.0, 0.0, 0.0), dt, 0.0)  # boundary_viscosity 0: free slip
    assert g.vel[0].numpy().reshape(n, n, n + 1)[0, 0, 4] == pytest.approx(1.0)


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


def _p2g_reference(s, x, v, c):
    """P2G by its definition, in numpy: each face and cell sums the particles of the 3 x 3 x 3
    cells around it (trilinear weights with the APIC term; the Zhu-Bridson kernel sums)."""
    from embrun.grid.levelset import KERNEL_RADIUS, SURFACE_OFFSET

    g, h = s.grid, s.h
    dims, origin = np.array(g.dims), np.array(g.origin)
    x, v, c = (a.astype(np.float64) for a in (x, v, c))
    cell = np.clip(np.floor((x - origin) / h).astype(np.int64), 0, dims - 1)

    def nodes(shape, offset):
        idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)
        near = np.all(np.abs(idx[:, None, :] - cell[None, :, :]) <= 1, axis=-1)  # [node, particle]
        return idx, origin + h * (idx + offset), near

    vel = []
    for a in range(3):
        shape = dims + np.eye(3, dtype=np.int64)[a]
        off = np.full(3, 0.5)
        off[a] = 0.0
        idx, xf, near = nodes(shape, off)
        r = xf[:, None, :] - x[None, :, :]
        w = np.prod(np.maximum(1.0 - np.abs(r) / h, 0.0), axis=-1) * near
        val = v[None, :, a] + np.einsum("pk,fpk->fp", c[:, a, :], r)
        ws = w.sum(1)
        u = np.where(ws > 0, (w * val).sum(1) / np.where(ws > 0, ws, 1.0), 0.0)
        vel.append(u.reshape(shape).transpose(2, 1, 0).ravel())  # x fastest
    idx, xc, near = nodes(dims, np.full(3, 0.5))
    r2 = np.sum((xc[:, None, :] - x[None, :, :]) ** 2, -1) / (KERNEL_RADIUS * s.spacing) ** 2
    k = np.maximum(1.0 - r2, 0.0) ** 3 * near
    ks = k.sum(1)
    mean = (k @ x) / np.where(ks > 0, ks, 1.0)[:, None]
    phi = np.where(ks > 0, np.minimum(np.linalg.norm(xc - mean, axis=1) - SURFACE_OFFSET * s.spacing, h), h)
    occupied = np.zeros(len(idx), dtype=bool)
    occupied[np.ravel_multi_index(cell.T, dims)] = True
    phi = np.where(occupied, np.minimum(phi, -0.01 * h), phi)
    return vel, phi.reshape(tuple(dims)).transpose(2, 1, 0).ravel()


@pytest.mark.parametrize(("transfer", "ppc"), [("apic", 8), ("blend", 1)])
def test_particle_to_grid_is_the_gather_over_the_cells_around(transfer, ppc):
    """The P2G scatter (8 colours of cell blocks, no atomics) gives the sums of its
    definition on every face and cell, next to walls too; at 1 particle per cell the
    level set's kernel (radius 2 h) is cut at the 3 x 3 x 3 cells, as a gather cuts it."""
    s = _solver({
        "domain": {"min": [0, 0, 0], "max": [0.3, 0.2, 0.15]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.1, 0.1, 0.1]}],
        "solver": {"type": "flip", "resolution": 12, "transfer": transfer, "particles_per_cell": ppc},
    })
    rng = np.random.default_rng(1)
    n = 700
    x = rng.uniform([0.001, 0.001, 0.001], [0.299, 0.199, 0.149], (n, 3)).astype(np.float32)
    x[:200] = x[:200] * np.float32(0.3)  # some crowded cells in the corner
    v = rng.standard_normal((n, 3)).astype(np.float32)
    c = rng.standard_normal((n, 3, 3)).astype(np.float32)
    s.particles.load(x, v, c=c)
    s.rasterize()
    h = s.particles.host(["x", "v", "c"])  # sorted by cell now (c only with APIC)
    vel, phi = _p2g_reference(s, h["x"], h["v"], h["c"] if transfer == "apic" else 0.0 * h["c"])
    for a in range(3):
        np.testing.assert_allclose(s.grid.vel[a].numpy(), vel[a], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(s.grid.phi.numpy(), phi, rtol=1e-4, atol=1e-6)


def _held_within(held: np.ndarray, r: int) -> np.ndarray:
    """Cells of a (z, y, x) grid whose cells within r (Chebyshev) all hold particles, the
    cells off the grid counting as held."""
    out = held.copy()
    for axis in range(3):
        pad = [(0, 0)] * 3
        pad[axis] = (r, r)
        p = np.pad(out, pad, constant_values=True)
        out = np.logical_and.reduce([p.take(range(k, k + held.shape[axis]), axis) for k in range(2 * r + 1)])
    return out


def test_deep_cells_leave_the_level_set_sums_and_nothing_else_changes():
    """P2G leaves the particles of blocks deep in the liquid (every cell within two cells of
    the block holding particles) out of the level set's kernel sums. The pressure solve, the
    flags, reseeding and the liquid volume read the level set only on cells that are empty
    or next to an empty one, where it must stay exact: the run is bitwise that of full sums."""
    runs = []
    for skip in (False, True):
        s = _solver(_dam(0.1, 8))
        s.p2g.skip_interior = skip
        _run(s, 0.25)
        s.rasterize()
        nx, ny, nz = s.grid.dims
        cs, ce = s.cells.cell_start.numpy()[: nx * ny * nz], s.cells.cell_end.numpy()[: nx * ny * nz]
        runs.append((s.checkpoint(), s.grid.phi.numpy().reshape(nz, ny, nx).copy(), s.liquid_volume(),
                     (ce > cs).reshape(nz, ny, nx), s.h))
    (full, phi_full, vol_full, held, h), (skip, phi_skip, vol_skip, _, _) = runs
    for key in ("x", "v", "id"):
        np.testing.assert_array_equal(skip[key], full[key])
    assert vol_skip == vol_full
    near_air = ~_held_within(held, 1)
    assert 0.2 < np.count_nonzero(_held_within(held, 2)) / np.count_nonzero(held) < 0.9  # some deep, some not
    np.testing.assert_array_equal(phi_skip[near_air], phi_full[near_air])
    assert np.all(phi_skip[~near_air] <= -0.01 * h)
    assert np.any(phi_skip[~near_air] != phi_full[~near_air])  # the sums were cut there


def test_apic_keeps_angular_momentum_and_flip_keeps_energy():
    pic_l, pic_e = _rotating_blob("pic")
    apic_l, _ = _rotating_blob("apic")
    _, flip_e = _rotating_blob("flip")
    # measured (16 cells across the box, 20 steps of 0.01 s): L kept PIC 0.52, APIC 0.94;
    # kinetic energy kept PIC 0.28, FLIP 0.96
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


def _paddle_tank(velocity, stop_time=0.2):
    """A shallow tank, liquid at rest 8 cm deep from x = 0.1 on, and a paddle (a box through
    the whole depth) behind it that moves at ``velocity`` until ``stop_time``."""
    return {
        "domain": {"min": [0, 0, 0], "max": [0.4, 0.2, 0.1]},
        "fluids": [{"shape": "box", "min": [0.1, 0, 0], "max": [0.4, 0.08, 0.1]}],
        "obstacles": [{"shape": "box", "min": [0.03, 0.0, 0.0], "max": [0.07, 0.16, 0.1],
                       "velocity": list(velocity), "stop_time": stop_time}],
        "solver": {"type": "flip", "cell_size": 0.01},
    }


def test_moving_paddle_pushes_the_liquid_and_the_liquid_never_enters_it():
    """The paddle's front face sweeps from x = 0.07 to 0.17 m in 0.2 s (0.5 m/s): no particle
    is ever inside the paddle where it is at the end of that step, all the liquid ends up ahead
    of it, and, incompressible, the liquid (0.3 x 0.08 x 0.1 m^3) fills the 0.23 m of tank left
    to a depth of 0.104 m, so its particles' mean height is 0.052 m (measured at 0.3 s: 0.0523;
    with the paddle at rest the liquid spreads into the gap behind it instead: 0.0366)."""
    from embrun.geometry.sdf import signed_distance
    from embrun.scene import BoxShape

    s = _solver(_paddle_tank((0.5, 0.0, 0.0)))
    n0 = s.num_particles()
    worst, fronts = [], []

    def check(s, t):
        d = np.asarray(s.scene.obstacles[0].displacement(s.time))
        paddle = BoxShape(min=tuple(np.array([0.03, 0.0, 0.0]) + d), max=tuple(np.array([0.07, 0.16, 0.1]) + d))
        worst.append(float(signed_distance(paddle, s.state()["position"]).min()))
        fronts.append(float(paddle.max[0]))

    _run(s, 0.3, every=check)
    x = s.state()["position"]
    assert fronts[-1] == pytest.approx(0.17)  # it stopped at 0.2 s
    # particles reach the paddle's face (pushed by it), never inside (measured: 0.125 h away,
    # the push-out margin)
    assert 0.0 < min(worst) < 0.5 * s.h, min(worst) / s.h
    assert x[:, 0].min() > 0.17
    # density control may drop a few from cells the paddle over-fills (measured 0 to 4)
    assert abs(s.num_particles() / n0 - 1.0) < 1e-3
    depth = 0.3 * 0.08 / (0.4 - 0.17)
    assert x[:, 1].mean() == pytest.approx(0.5 * depth, rel=0.08)


def test_shipped_paddle_scene_keeps_the_liquid_in_front_of_the_paddle():
    """scenes/paddle_flip.toml: the liquid runs back into the gap behind its start and meets
    the paddle in the corners with the floor and the side walls; none of it ever gets inside
    or behind the paddle (before the box was extended through the walls it touches, the
    push-out sent corner particles into the floor, inside the paddle, from the 4th step on)."""
    from pathlib import Path

    from embrun.scene import load_scene

    scene = load_scene(Path(__file__).parents[1] / "scenes" / "paddle_flip.toml")
    s = make_solver(scene, "cpu")
    ob = scene.obstacles[0]
    worst = []

    def check(s, t):
        back = ob.max[0] + ob.displacement(s.time)[0]
        worst.append(float((s.state()["position"][:, 0] - back).min()))

    _run(s, 0.25, every=check)
    assert min(worst) > 0.0, min(worst)


def _ball_in_pool(tmp_path, shape: str, speed: float):
    """A solid ball (analytic sphere or its triangle mesh) above a pool, driven down at
    ``speed`` for 0.15 s; returns the solver after 0.35 s and the ball's deepest intrusion
    (least signed distance of the particles to the ball where it is, over the run)."""
    from embrun.geometry.mesh import save_mesh, sphere_mesh
    from embrun.geometry.sdf import signed_distance
    from embrun.scene import SphereShape

    centre, radius = (0.1, 0.16, 0.1), 0.04
    ball = {"shape": "sphere", "center": list(centre), "radius": radius}
    if shape == "mesh":
        path = tmp_path / "ball.obj"
        save_mesh(sphere_mesh(centre, radius, subdivisions=3), path)
        ball = {"shape": "mesh", "path": str(path)}
    ball.update(velocity=[0.0, -speed, 0.0], stop_time=0.15)
    s = _solver({
        "domain": {"min": [0, 0, 0], "max": [0.2, 0.25, 0.2]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.2, 0.1, 0.2]}],
        "obstacles": [ball],
        "solver": {"type": "flip", "cell_size": 0.01},
    })
    worst = []

    def check(s, t):
        c = np.asarray(centre) + np.asarray(s.scene.obstacles[0].displacement(s.time))
        worst.append(float(signed_distance(SphereShape(center=tuple(c), radius=radius), s.state()["position"]).min()))

    _run(s, 0.35, every=check)
    return s, min(worst)


@pytest.mark.parametrize("shape", ["sphere", "mesh"])
def test_ball_pushed_down_into_a_pool_displaces_its_volume(tmp_path, shape):
    """Driven 6 cm down (0.4 m/s for 0.15 s), the ball's bottom ends at y = 0.06 m, its cap
    of depth d = 0.04 m (up to the surface at 0.1 m) under water: the pool rises by
    pi d^2 (3 r - d) / 3 / area = 3.35 mm (measured with the 99th percentile of the particle
    heights against the same pool with the ball at rest above it: 3.36 mm sphere, 3.29 mm
    mesh), and no particle is ever inside the ball."""
    moved, intrusion = _ball_in_pool(tmp_path, shape, 0.4)
    rest, _ = _ball_in_pool(tmp_path, shape, 0.0)
    # the mesh's faces lie up to 0.4 % inside the sphere (a subdivided icosahedron)
    assert intrusion > -0.01 * 0.04, intrusion
    rise = np.percentile(moved.state()["position"][:, 1], 99.0) - np.percentile(rest.state()["position"][:, 1], 99.0)
    r, d = 0.04, 0.04
    expected = np.pi * d * d * (3 * r - d) / 3 / 0.04
    assert rise == pytest.approx(expected, rel=0.1)


@pytest.mark.parametrize("omega", [3.0, -3.0])
def test_rotating_paddle_moves_the_liquid_at_its_face_and_keeps_it_out(omega):
    """A blade (2 x 16 cm, the whole depth) turning at omega rad/s about its centre at the
    surface of a pool: after 0.1 s the liquid just ahead of the submerged half's leading face
    moves with the blade's rigid velocity there (measured: 0.73 of it projected on it, for
    either sense, the x velocity mirrored: +-0.134 m/s against the blade's +-0.144), and no
    particle gets further into the blade than 0.22 h (its signed distance is trilinear on a
    grid of h, 2 cells across the blade)."""
    from embrun.geometry.sdf import signed_distance
    from embrun.scene import BoxShape

    blade = {"shape": "box", "min": [0.14, 0.02, 0.0], "max": [0.16, 0.18, 0.1]}
    s = _solver({
        "domain": {"min": [0, 0, 0], "max": [0.3, 0.2, 0.1]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.3, 0.1, 0.1]}],
        "obstacles": [dict(blade, angular_velocity=[0.0, 0.0, omega], stop_time=0.25)],
        "solver": {"type": "flip", "cell_size": 0.01},
    })
    motion = s.solids.moving[0].motion
    box = BoxShape(min=blade["min"], max=blade["max"])
    worst = []

    def check(s, t):
        worst.append(float(signed_distance(box, motion.to_body(s.state()["position"], s.time)).min()))

    _run(s, 0.1, every=check)
    assert min(worst) > -0.3 * s.h, min(worst) / s.h
    st = s.state()
    body = motion.to_body(st["position"], s.time)
    side = np.sign(omega)  # the submerged half moves towards +x for omega > 0
    gap = side * (body[:, 0] - (0.16 if omega > 0 else 0.14))
    ahead = (body[:, 1] > 0.02) & (body[:, 1] < 0.07) & (gap > 0.0) & (gap < 1.5 * s.h)
    assert ahead.sum() > 300
    _, centre = motion.pose(s.time)
    rigid = np.cross([0.0, 0.0, omega], st["position"][ahead] - centre)
    v = st["velocity"][ahead]
    follow = (v * rigid).sum(axis=1).mean() / (rigid * rigid).sum(axis=1).mean()
    assert 0.5 < follow < 1.1, follow
    assert side * v[:, 0].mean() > 0.5 * np.abs(rigid[:, 0]).mean()


def test_paddle_at_rest_is_a_static_obstacle():
    """velocity 0: the same run, bitwise, as the obstacle without a motion."""
    a = _solver(_paddle_tank((0.0, 0.0, 0.0)))
    spec = _paddle_tank((0.0, 0.0, 0.0))
    del spec["obstacles"][0]["velocity"], spec["obstacles"][0]["stop_time"]
    b = _solver(spec)
    for s in (a, b):
        _run(s, 0.05)
    np.testing.assert_array_equal(a.state()["position"], b.state()["position"])


def test_moving_obstacles_need_the_flip_solver():
    spec = _paddle_tank((0.5, 0.0, 0.0))
    spec["solver"] = {"type": "dfsph", "particle_radius": 0.01}
    with pytest.raises(SceneError, match="obstacles.0.velocity: moving obstacles need solver.type = 'flip'"):
        scene_from_dict(spec, check_geometry=False)


@pytest.mark.parametrize("scene", ["dam break", "moving paddle"])
def test_checkpoint_restore_is_bitwise(scene):
    s = _solver(_dam(0.1, 6) if scene == "dam break" else _paddle_tank((0.5, 0.0, 0.0)))
    for _ in range(3):
        s.step(s.max_stable_dt())
    ck = s.checkpoint()
    dts = []
    for _ in range(4):
        dts.append(s.max_stable_dt())
        s.step(dts[-1])
    a = s.state()
    s.restore(ck)
    # the time step comes from the grid velocity of the step before the checkpoint
    assert s.max_stable_dt() == dts[0]
    for dt in dts:
        s.step(dt)
    b = s.state()
    for key in ("position", "velocity", "id"):
        assert np.array_equal(a[key], b[key]), key
    assert np.all(np.diff(a["id"]) > 0)


def _liquid_face_speed(s) -> float:
    """max over grid nodes of |(u, v, w)| on the node's faces next to a fluid cell (numpy)."""
    g = s.grid
    nx, ny, nz = g.dims
    fluid = g.flags.numpy().reshape(nz, ny, nx) == 1
    comps = []
    for a in range(3):
        shape = [nz + (a == 2), ny + (a == 1), nx + (a == 0)]
        u = np.abs(g.vel[a].numpy().reshape(shape))
        pad = [(1, 1) if k == 2 - a else (0, 0) for k in range(3)]
        f = np.pad(fluid, pad)
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[2 - a], hi[2 - a] = slice(0, -1), slice(1, None)
        wet = f[tuple(lo)] | f[tuple(hi)]
        full = np.zeros((nz + 1, ny + 1, nx + 1))
        full[: shape[0], : shape[1], : shape[2]] = np.where(wet, u, 0.0)
        comps.append(full)
    return float(np.sqrt(sum(c * c for c in comps)).max())


def test_time_step_follows_the_liquid_faces_and_bounds_particle_motion():
    from embrun.grid.flip import PARTICLE_CELLS

    s = _solver(_dam(0.1, 6, max_dt=0.05))
    assert s.grid_speed() is None
    _run(s, 0.15)
    vg = s.grid_speed()
    assert vg == pytest.approx(_liquid_face_speed(s), rel=1e-5)
    # the dam has broken: a fast grid, so a CFL bound (not max_dt) sets dt
    assert vg > 0.5
    dt = s.max_stable_dt()
    assert dt <= s.cfg.cfl * s.h / vg * (1 + 1e-6)
    assert dt == pytest.approx(min(s.cfg.cfl * s.h / vg, PARTICLE_CELLS * s.h / s.max_speed()), rel=1e-6)
    # the driver's blow-up guard never fires on a healthy step
    assert s.max_speed() * dt <= 0.5 * s.blowup_distance * (1 + 1e-6)
    # the particle speed (one reduction a step, kept for the guard and the next time step)
    # is that of the particles' velocities, and a restore makes it be measured again
    v = s.state()["velocity"].astype(np.float64)
    assert s.max_speed() == pytest.approx(np.sqrt(np.max(np.sum(v * v, axis=1))), rel=1e-6)
    ck = s.checkpoint()
    ck["v"] = 2.0 * ck["v"]
    s.restore(ck)
    assert s.max_speed() == pytest.approx(2.0 * np.sqrt(np.max(np.sum(v * v, axis=1))), rel=1e-6)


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


def test_memory_estimate_bounds_what_the_solver_holds():
    """The estimate that refuses too large grids is an upper bound of the Warp memory a FLIP
    solver holds after a step, and close to it (within 15 %), so the refusal means something."""
    from embrun.grid.flip import estimate_bytes
    from embrun.memory import device_bytes

    s = _solver(_dam(0.25, 6))
    s.step(1e-3)
    held = device_bytes(s)
    estimate = estimate_bytes(s.grid.num_cells, s.particles.capacity, apic=s.cfg.transfer == "apic")
    assert 0.85 * estimate <= held <= estimate, (held, estimate)
