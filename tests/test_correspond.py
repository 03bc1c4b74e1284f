"""The correspondence between two runs (embrun.upres): optical flow between SDFs, key-event
alignment in time, per-particle target displacements and `embrun interpolate`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from synthetic_sequences import ball_lattice
from typer.testing import CliRunner

from embrun.cli import app
from embrun.io.sequence import Frame, Sequence
from embrun.io.sequence_writer import SequenceMeta, SequenceWriter
from embrun.metrics import chamfer, nearest_distances
from embrun.upres import correspond, interpolate
from embrun.upres.align import align
from embrun.upres.correspondence import PairParams
from embrun.upres.flow import sdf_flow
from embrun.upres.grid import CellGrid3, common_grid, sample_field
from embrun.upres.measures import pair_measures
from embrun.upres.sdf import liquid_sdf, redistance

N = 40  # cells of the flow tests' grid along each side


def write_run(path: Path, frames: list[np.ndarray], radius: float, fps: float = 30.0,
              velocities: list[np.ndarray] | None = None, domain_max: float = 1.0) -> Sequence:
    meta = SequenceMeta(solver="synthetic", fps=fps, particle_radius=radius,
                        domain={"min": [0.0, 0.0, 0.0], "max": [domain_max] * 3}, up_axis="y",
                        attributes=["position", "velocity"], scene={"name": "synthetic"})
    w = SequenceWriter.create(path, meta)
    for i, p in enumerate(frames):
        v = np.zeros_like(p) if velocities is None else velocities[i]
        w.write_frame(Frame(index=i, time=i / fps, attributes={"position": p.astype(np.float32),
                                                               "velocity": v.astype(np.float32)}))
    w.close()
    return w.sequence()


def sphere_sdf(grid: CellGrid3, centre, radius: float, scale=(1.0, 1.0, 1.0)) -> np.ndarray:
    q = (grid.centres() - np.asarray(centre)) / np.asarray(scale)
    return redistance((np.linalg.norm(q, axis=-1) - radius) * min(scale), grid)


@pytest.fixture(scope="module")
def grid() -> CellGrid3:
    return CellGrid3((0.0, 0.0, 0.0), 1.0 / N, (N, N, N))


def test_flow_recovers_a_rigid_shift(grid):
    """A sphere (radius 8 cells) moved by (2.5, -1, 0.5) cells: near its interface the forward
    flow is that shift within half a cell, and forward and backward flows agree (their
    consistency error, reported, is below a quarter of a cell)."""
    shift = np.array([2.5, -1.0, 0.5]) * grid.h
    a = sphere_sdf(grid, [0.5] * 3, 8 * grid.h)
    b = sphere_sdf(grid, 0.5 + shift, 8 * grid.h)
    flow = sdf_flow(a, b, grid)
    near = np.abs(a) < grid.h
    err = np.linalg.norm(flow.forward - shift, axis=-1)[near] / grid.h
    back = np.linalg.norm(flow.backward + shift, axis=-1)[np.abs(b) < grid.h] / grid.h
    print(f"rigid shift: error mean {err.mean():.3f} max {err.max():.3f} cells, backward {back.mean():.3f}, "
          f"consistency {flow.mean_consistency:.3f} cells")
    assert err.max() < 0.5 and back.max() < 0.5
    assert flow.mean_consistency < 0.25


def test_flow_recovers_a_smooth_deformation(grid):
    """A sphere (radius 10 cells) stretched into an ellipsoid (x 1.2, z 1/1.1): near A's
    interface the flow's component along the normal (the one an SDF shows) matches the
    stretch within half a cell and A's interface is carried onto B's within half a cell
    (95 % of the cells next to it). The whole displacement is reported and held within 0.6
    cells on average: along its interface a sphere looks the same, so that part of the
    displacement is not in the data, only the smoothness sets it."""
    scale = np.array([1.2, 1.0, 1.0 / 1.1])
    a = sphere_sdf(grid, [0.5] * 3, 10 * grid.h)
    b = sphere_sdf(grid, [0.5] * 3, 10 * grid.h, scale)
    flow = sdf_flow(a, b, grid)
    c = grid.centres()
    near = np.abs(a) < grid.h
    true = (c - 0.5) * (scale - 1.0)
    normal = (c - 0.5) / np.linalg.norm(c - 0.5, axis=-1, keepdims=True)
    err_n = np.abs(np.einsum("...i,...i", flow.forward - true, normal))[near] / grid.h
    err = np.linalg.norm(flow.forward - true, axis=-1)[near] / grid.h
    # phi_B(x + u) - phi_A(x) at the carried points near A's interface (trilinear)
    landed = c[near] + flow.forward[near]
    phi_b = (sample_field(b, grid, landed) - a[near]) / grid.h
    print(f"stretch: normal error mean {err_n.mean():.3f} p95 {np.percentile(err_n, 95):.3f}, landing p95 "
          f"{np.percentile(np.abs(phi_b), 95):.3f}, full error mean {err.mean():.3f} cells, consistency "
          f"{flow.mean_consistency:.3f} cells")
    assert np.percentile(err_n, 95) < 0.5
    assert np.percentile(np.abs(phi_b), 95) < 0.5
    assert err.mean() < 0.6
    assert flow.mean_consistency < 0.25


def test_flow_is_deterministic(grid):
    """The same SDFs give bitwise the same flows."""
    a = sphere_sdf(grid, [0.5] * 3, 8 * grid.h)
    b = sphere_sdf(grid, [0.52, 0.5, 0.49], 8 * grid.h)
    f1, f2 = sdf_flow(a, b, grid), sdf_flow(a, b, grid)
    assert np.array_equal(f1.forward, f2.forward) and np.array_equal(f1.backward, f2.backward)


def test_sdf_of_a_particle_ball_is_a_distance(grid):
    """The SDF of a lattice ball is within one cell of the distance to its surface over a
    band of 4 cells around it, and |grad phi| is about 1 away from the interface."""
    r = 0.25 * grid.h
    pts = ball_lattice([0.5] * 3, 10 * grid.h, 2 * r)
    phi = liquid_sdf(pts, r, grid)
    exact = np.linalg.norm(grid.centres() - 0.5, axis=-1) - 10 * grid.h - r
    band = np.abs(exact) < 4 * grid.h
    assert np.abs(phi - exact)[band].max() < grid.h
    g = np.linalg.norm(np.stack(np.gradient(phi, grid.h)), axis=0)
    ring = (np.abs(exact) > 2 * grid.h) & (np.abs(exact) < 6 * grid.h)
    assert abs(np.median(g[ring]) - 1.0) < 0.1


def falling_ball_frames(delay: int, frames: int, spacing: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A ball held for ``delay`` frames, then falling onto the floor (y = 0) and spreading out
    along x as a sheet that slows down."""
    ball = ball_lattice([0.3, 0.0, 0.5], 0.08, spacing).astype(np.float64)
    rel = ball - ball.mean(0)
    fps, g, h0 = 30.0, 9.81, 0.5
    t_hit = np.sqrt(2 * (h0 - 0.08) / g)
    pos, vel = [], []
    for i in range(frames):
        t = max(i - delay, 0) / fps
        if t < t_hit:
            y = h0 - 0.5 * g * t * t
            p = rel + [0.3, y, 0.5]
            v = np.tile([0.0, -g * t, 0.0], (len(rel), 1))
        else:
            s = t - t_hit
            spread = 1.0 + 3.0 * (1.0 - np.exp(-4.0 * s))   # stretched along x, flattened in y
            p = rel * [spread, 1.0 / spread, 1.0] + [0.3 + 0.2 * (spread - 1.0), 0.08 / spread, 0.5]
            v = np.tile([0.6 * 4.0 * np.exp(-4.0 * s), 0.0, 0.0], (len(rel), 1)) * (rel[:, :1] / 0.08 + 1.0)
        pos.append(p)
        vel.append(v)
    return pos, vel


def test_alignment_recovers_a_time_shift(tmp_path):
    """Run B is run A delayed by 4 frames: from A's first event on, the time warp pairs
    each A frame i with B frame i + 4 within one frame."""
    pa, va = falling_ball_frames(0, 24, 0.02)
    pb, vb = falling_ball_frames(4, 28, 0.02)
    a = write_run(tmp_path / "a", pa, 0.01, velocities=va)
    b = write_run(tmp_path / "b", pb, 0.01, velocities=vb)
    warp, pairs = align(a, b)
    assert warp.pairs, "no events matched"
    first = int(np.ceil(warp.pairs[0][1] * a.fps))
    shift = np.array(pairs[first:]) - np.arange(first, len(a))
    print("events", warp.pairs, "shifts", shift)
    assert np.all(np.abs(shift - 4) <= 1)


def test_interpolate_blends_two_runs(tmp_path):
    """alpha 0 reproduces A bitwise; alpha 1 carries A onto the shape of B (a ball moved and
    stretched): its Chamfer distance to B is under a third of A's."""
    r = 0.01
    a_pts = ball_lattice([0.45, 0.5, 0.5], 0.15, 2 * r)
    b_pts = (a_pts - [0.45, 0.5, 0.5]) * [1.3, 1.0, 0.85] + [0.53, 0.47, 0.5]
    a = write_run(tmp_path / "a", [a_pts, a_pts], r)
    b = write_run(tmp_path / "b", [b_pts, b_pts], r)
    params = PairParams(cells=32)
    same = interpolate(a, b, 0.0, tmp_path / "zero", params)
    for i in range(len(a)):
        fa, f0 = a[i], same[i]
        assert fa.time == f0.time and set(fa.attributes) == set(f0.attributes)
        assert all(np.array_equal(fa[k], f0[k]) for k in fa.attributes)
    full = interpolate(a, b, 1.0, tmp_path / "one", params)
    before, after = chamfer(a_pts, b_pts), chamfer(full[0].position, b_pts)
    print(f"interpolate alpha 1: Chamfer to B {after:.4f} m, A's {before:.4f} m")
    assert after < before / 3
    assert full.derived_from["params"]["other"] == str(b.path)


def test_correspondence_moves_lr_particles_onto_hr(tmp_path):
    """A synthetic LR/HR pair (HR: half the radius, its ball moved and deformed by a smooth
    field): the LR particles displaced by target_displacement have a Chamfer distance to the
    HR particles at least 40 % lower than the LR particles' own, so are their mean distance
    outside the HR liquid (its SDF) and their level mismatch, and the displacement is
    smooth (neighbouring LR particles' displacements differ by less than their spacing, and on
    average by no more than half as much again as the deformation's own)."""
    r = 0.01
    lr_pts = ball_lattice([0.5, 0.45, 0.5], 0.16, 2 * r)
    hr_base = ball_lattice([0.5, 0.45, 0.5], 0.16, r)

    def deform(p):
        q = p - [0.5, 0.45, 0.5]
        return p + np.stack([0.06 + 0.3 * q[:, 0], 0.03 * np.sin(np.pi * q[:, 0] / 0.16), -0.15 * q[:, 2]], 1)

    lr = write_run(tmp_path / "lr", [lr_pts], r)
    hr = write_run(tmp_path / "hr", [deform(hr_base)], r / 2)
    out = correspond(lr, hr, params=PairParams(cells=40))
    assert out.path == lr.path / "correspondence"
    f = out[0]
    d = f["target_displacement"]
    assert d.shape == lr_pts.shape and np.isfinite(d).all()
    before = chamfer(lr_pts, hr[0].position)
    after = chamfer(lr_pts + d, hr[0].position)
    print(f"correspondence: Chamfer LR->HR {before:.4f} m, displaced {after:.4f} m "
          f"({100 * (1 - after / before):.0f} % lower), consistency mean {f['target_consistency'].mean():.4f} m")
    assert after <= 0.6 * before
    m = pair_measures(lr, hr, common_grid(lr, hr, 80), lr_pts, d, hr[0].position)
    print("SDF measures: outside {outside_before:.4f} -> {outside_after:.4f} m, "
          "level {level_before:.4f} -> {level_after:.4f} m".format(**m))
    assert m["outside_after"] <= 0.6 * m["outside_before"] and m["level_after"] <= 0.6 * m["level_before"]
    # neighbours on the lattice: one spacing apart
    dist = np.linalg.norm(lr_pts[:, None] - lr_pts[None], axis=-1)
    i, j = np.nonzero((dist > 0) & (dist < 1.01 * 2 * r))
    diff = np.linalg.norm(d[i] - d[j], axis=-1)
    true = deform(lr_pts) - lr_pts
    true_diff = np.linalg.norm(true[i] - true[j], axis=-1)
    print(f"neighbour differences: max {diff.max():.4f} m, mean {diff.mean():.4f} m "
          f"(the deformation's own: {true_diff.max():.4f}, {true_diff.mean():.4f} m)")
    # neighbours never cross (differences under one spacing) and vary no more than the field
    assert diff.max() < 2 * r
    assert diff.mean() < 1.5 * true_diff.mean()
    assert out.derived_from["params"]["other"] == str(hr.path)
    assert "target_displacement" in out.meta["attributes"]


def test_nearest_distances_match_brute_force():
    """The grid-hash nearest neighbours are the brute-force ones."""
    rng = np.random.default_rng(1)
    a, b = rng.random((500, 3)), rng.random((300, 3)) * [1.0, 0.3, 2.0]
    ref = np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min(1)
    assert np.allclose(nearest_distances(a, b), ref, atol=1e-6)


@pytest.fixture
def two_runs(tmp_path):
    r = 0.02
    pts = ball_lattice([0.5] * 3, 0.15, 2 * r)
    return write_run(tmp_path / "a", [pts], r), write_run(tmp_path / "b", [pts + 0.02], r), tmp_path


@pytest.mark.parametrize("alpha", ["1.5", "-0.1", "nan", "inf"])
def test_interpolate_refuses_bad_alpha(two_runs, alpha):
    """An alpha outside [0, 1] or not finite: exit 2 naming --alpha, nothing written."""
    a, b, tmp = two_runs
    res = CliRunner().invoke(app, ["interpolate", str(a.path), str(b.path), "--alpha", alpha, "-o", str(tmp / "o")])
    assert res.exit_code == 2 and "--alpha" in res.output, res.output
    assert not (tmp / "o" / "sequence.json").exists()


def test_interpolate_refuses_a_negative_projection(two_runs):
    """--project-steps below 0: exit 2 naming --project-steps, nothing written."""
    a, b, tmp = two_runs
    res = CliRunner().invoke(app, ["interpolate", str(a.path), str(b.path), "--project-steps", "-1",
                                   "-o", str(tmp / "o")])
    assert res.exit_code == 2 and "--project-steps" in res.output, res.output
    assert not (tmp / "o" / "sequence.json").exists()


def test_interpolate_refuses_missing_and_mismatched_runs(two_runs):
    """A missing Sequence, or runs of different domains: exit 2 naming it."""
    a, b, tmp = two_runs
    res = CliRunner().invoke(app, ["interpolate", str(a.path), str(tmp / "nope"), "-o", str(tmp / "o")])
    assert res.exit_code == 2 and "nope" in res.output, res.output
    c = write_run(tmp / "c", [a[0].position], a.particle_radius, domain_max=2.0)
    res = CliRunner().invoke(app, ["interpolate", str(a.path), str(c.path), "-o", str(tmp / "o")])
    assert res.exit_code == 2 and "different domains" in res.output, res.output


def test_interpolate_command_writes_a_run(two_runs):
    """`embrun interpolate A B --alpha 0.5` writes a Sequence of A's frames."""
    a, b, tmp = two_runs
    res = CliRunner().invoke(app, ["interpolate", str(a.path), str(b.path), "--alpha", "0.5", "--cells", "16",
                                   "-o", str(tmp / "half")])
    assert res.exit_code == 0, res.output
    half = Sequence(tmp / "half")
    assert len(half) == len(a)
    shift = (half[0].position - a[0].position).mean(0)
    assert np.allclose(shift, 0.01, atol=0.004)


def test_correspondence_resume_refuses_another_hr_run(two_runs):
    """The correspondence records the HR run it was made with: resuming it with another HR
    run is refused naming the difference."""
    from embrun.errors import SequenceError

    a, b, tmp = two_runs
    params = PairParams(cells=16)
    correspond(a, b, params=params)
    c = write_run(tmp / "c", [b[0].position + 0.01], b.particle_radius)
    with pytest.raises(SequenceError, match="other"):
        correspond(a, c, params=params, resume=True)


def test_sdf_sees_no_surface_where_liquid_meets_a_wall():
    """A slab of sparse particles (spacing 1.6 cells) filling the bottom of its domain, wall
    to wall: with the walls mirrored every cell below the slab's top is liquid and phi there
    is the distance to the top within a quarter of a cell (the walls are no surface; without
    the mirroring the kernel cut off at the walls makes it half a cell off)."""
    g = CellGrid3((0.0, 0.0, 0.0), 0.025, (16, 16, 16))
    r = 0.02
    k = np.arange(r, 0.4, 2 * r)
    x, y, z = np.meshgrid(k, k[k < 0.2], k, indexing="ij")
    slab = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    phi = liquid_sdf(slab, r, g, walls=(np.zeros(3), np.full(3, 0.4)))
    top = slab[:, 1].max() + r
    below = g.centres()[..., 1] < top - g.h
    assert (phi[below] < 0).all()
    exact = g.centres()[..., 1] - top
    assert np.abs(phi - exact)[below].max() < 0.25 * g.h
