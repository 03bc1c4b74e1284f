"""FLIP grid passes against NumPy references: the velocity extrapolation (its per-node
skip changes nothing), the advection's sub-steps (the one-step path and the sub-stepped
one), and reseeding's removal from over-full cells."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from embrun import backend
from embrun.grid import advect
from embrun.grid.extrapolate import Extrapolator
from embrun.grid.mac import FLUID, SOLID, MACGrid
from embrun.grid.transfer import MODE_BLEND
from embrun.launch import launch
from embrun.scene import scene_from_dict
from embrun.solver import make_solver

DIMS = (9, 7, 8)  # x, y, z cells


def _cell_flags(rng) -> np.ndarray:
    """Flags (z, y, x): a random liquid blob, a few solid cells."""
    nx, ny, nz = DIMS
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    flags = np.zeros((nz, ny, nx), dtype=np.int32)
    flags[(x - 3.0) ** 2 + (y - 2.5) ** 2 + (z - 4.0) ** 2 < 5.0] = FLUID
    flags[(rng.random(flags.shape) < 0.04) & (flags == 0)] = SOLID
    return flags


def _flag(flags: np.ndarray, c) -> int:
    """As mac.cell_flag with walls: SOLID beyond the grid."""
    x, y, z = c
    if 0 <= x < DIMS[0] and 0 <= y < DIMS[1] and 0 <= z < DIMS[2]:
        return int(flags[z, y, x])
    return SOLID


def _reference_extrapolation(flags, vel, layers):
    """The layered mean (extrapolate.py) written plainly: faces not solid and next to
    fluid are valid; each layer gives an invalid face the mean of its same-axis neighbours
    valid before the layer."""
    nx, ny, nz = DIMS
    out, valid = [], []
    for a in range(3):
        d = [nx, ny, nz]
        d[a] += 1
        u = vel[a].reshape(d[2], d[1], d[0]).astype(np.float32).copy()
        val = np.zeros(u.shape, dtype=np.int8)
        e = np.eye(3, dtype=int)[a]
        for z in range(d[2]):
            for y in range(d[1]):
                for x in range(d[0]):
                    c = np.array([x, y, z])
                    lo, hi = _flag(flags, c - e), _flag(flags, c)
                    val[z, y, x] = lo != SOLID and hi != SOLID and FLUID in (lo, hi)
        for layer in range(1, layers + 1):
            new_u, new_val = u.copy(), val.copy()
            for z, y, x in zip(*np.nonzero(val == 0), strict=True):
                s, n = np.float32(0.0), 0
                for b in range(3):
                    for side in (-1, 1):
                        q = [x, y, z]
                        q[b] += side
                        if 0 <= q[b] < d[b] and 0 < val[q[2], q[1], q[0]] <= layer:
                            s = np.float32(s + u[q[2], q[1], q[0]])
                            n += 1
                if n:
                    new_u[z, y, x] = s / np.float32(n)
                    new_val[z, y, x] = layer + 1
            u, val = new_u, new_val
        out.append(u.ravel())
        valid.append(val.ravel())
    return out, valid


def test_extrapolation_equals_the_layered_reference():
    """Every face the layers reach gets the reference's mean and flag (the nodes whose
    neighbours hold no valid face are skipped, which must not change any face)."""
    backend.init()
    rng = np.random.default_rng(4)
    g = MACGrid((0.0, 0.0, 0.0), 0.1, DIMS, True, "cpu")
    flags = _cell_flags(rng)
    g.flags.assign(flags.ravel())
    vel = [rng.standard_normal(n).astype(np.float32) for n in g.face_counts]
    for a in range(3):
        g.vel[a].assign(vel[a])
    ex = Extrapolator(g, 3)
    ex.run(g, from_flags=True)
    ref_u, ref_valid = _reference_extrapolation(flags, vel, 3)
    for a in range(3):
        np.testing.assert_array_equal(ex.valid[a].numpy(), ref_valid[a])
        np.testing.assert_allclose(g.vel[a].numpy(), ref_u[a], rtol=1e-6, atol=1e-7)
    # the layers reached beyond the first (the test is not vacuous) but not everywhere
    reached = np.concatenate([ex.valid[a].numpy() for a in range(3)])
    assert (reached == 4).any() and (reached == 0).any()
    # per node: the smallest nonzero flag of its faces (none: 0)
    none = 99
    nx, ny, nz = g.node_dims
    nodes = np.full((nz, ny, nx), none, dtype=np.int64)
    for a in range(3):
        d = list(DIMS)
        d[a] += 1
        v = ex.valid[a].numpy().reshape(d[2], d[1], d[0]).astype(np.int64)
        nodes[: d[2], : d[1], : d[0]] = np.minimum(nodes[: d[2], : d[1], : d[0]], np.where(v == 0, none, v))
    np.testing.assert_array_equal(ex.node_valid.numpy(), np.where(nodes == none, 0, nodes).ravel())


def _rotation_grid(omega: float):
    """A MAC grid holding the linear rotation u = omega (-(y - c), x - c, 0) about the
    centre c (trilinear interpolation reproduces it exactly inside the grid)."""
    backend.init()
    n, h = 16, 1.0 / 16
    g = MACGrid((0.0, 0.0, 0.0), h, (n, n, n), True, "cpu")
    for a, f in ((0, lambda x, y: -(y - 0.5)), (1, lambda x, y: x - 0.5)):
        d = [n, n, n]
        d[a] += 1
        z, y, x = np.meshgrid(*(np.arange(d[k]) + (0.0 if k == a else 0.5) for k in (2, 1, 0)), indexing="ij")
        g.vel[a].assign((omega * f(x * h, y * h)).ravel().astype(np.float32))
    return g


def _rk2(p, omega, dt, n):
    p = p.astype(np.float64).copy()
    ds = dt / n

    def u(q):
        return omega * np.stack([-(q[:, 1] - 0.5), q[:, 0] - 0.5, np.zeros(len(q))], axis=1)

    for _ in range(n):
        p = p + ds * u(p + 0.5 * ds * u(p))
    return p


@pytest.mark.parametrize("dt", [0.02, 0.45])
def test_advection_is_rk2_with_cfl_sub_steps(dt):
    """transfer_and_advect moves particles by RK2 through the grid velocity, in
    ceil(|u| dt / (cfl h)) sub-steps: one for the short step (the path that does not wait
    for the count), several for the long one (where a single RK2 step is measurably off)."""
    omega, cfl = 2.0, 1.5
    g = _rotation_grid(omega)
    x0 = np.array([[0.7, 0.5, 0.5], [0.5, 0.75, 0.4], [0.36, 0.42, 0.6], [0.3, 0.5, 0.5]], dtype=np.float32)
    n = len(x0)
    x = wp.array(x0, dtype=wp.vec3)
    v = wp.zeros(n, dtype=wp.vec3)
    c = wp.zeros(n, dtype=wp.mat33)
    zeros = [wp.zeros(k, dtype=float) for k in g.face_counts]
    lo, hi = wp.vec3(0.0, 0.0, 0.0), wp.vec3(1.0, 1.0, 1.0)
    inputs = [x, v, c, *g.vel, *g.vel, MODE_BLEND, 0.0, *zeros, 0.0, 0, g.solid_phi, g.info, dt, cfl, 0.0, lo, hi]
    launch(advect.transfer_and_advect, n, inputs, "cpu", gather=True)
    speed = omega * np.linalg.norm(x0[:, :2] - 0.5, axis=1)
    steps = np.clip(np.ceil(speed * dt / (cfl * g.h)), 1, advect.MAX_SUBSTEPS).astype(int)
    assert (steps == 1).all() if dt < 0.1 else (steps > 1).all() and len(set(steps)) > 1
    want = np.array([_rk2(x0[i : i + 1], omega, dt, steps[i])[0] for i in range(n)])
    np.testing.assert_allclose(x.numpy(), want, atol=2e-6)
    if dt > 0.1:  # one RK2 step would be off by more than the tolerance
        one = np.array([_rk2(x0[i : i + 1], omega, dt, 1)[0] for i in range(n)])
        assert np.abs(one - want).max() > 1e-4


def test_over_full_cells_keep_their_first_particles():
    """Reseeding removes the particles of a cell after its first max_count (in the sorted
    order) and keeps every other particle, in order."""
    backend.init()
    spec = {
        "domain": {"min": [0, 0, 0], "max": [0.8, 0.8, 0.8]},
        "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.8, 0.4, 0.8]}],
        "solver": {"type": "flip", "resolution": 8},
    }
    s = make_solver(scene_from_dict(spec, check_geometry=False), "cpu")
    p = s.particles
    # 30 more particles packed into the cell (3, 1, 4), well inside the liquid (the CPU
    # arrays' NumPy views write through)
    rng = np.random.default_rng(2)
    n0 = p.n
    p.x.numpy()[n0 : n0 + 30] = (np.array([3, 1, 4]) + 0.2 + 0.6 * rng.random((30, 3))) * s.h
    p.v.numpy()[n0 : n0 + 30] = 0.0
    p.id.numpy()[n0 : n0 + 30] = np.arange(p.next_id, p.next_id + 30)
    p.n, p.next_id = n0 + 30, p.next_id + 30
    s.rasterize()
    xs = p.x.numpy()[: p.n].copy()
    ids = p.id.numpy()[: p.n].copy()
    start = s.cells.cell_start.numpy().copy()
    end = s.cells.cell_end.numpy().copy()
    counts = end - start
    max_count = s.reseeder.max_count
    over = np.nonzero(counts > max_count)[0]
    assert len(over) >= 1
    removed, added = s.reseeder.run(p, s.cells, s.grid, s.band.nodes, s.margin, False, 1)
    keep = np.ones(len(xs), dtype=bool)
    for cell in over:
        keep[start[cell] + max_count : end[cell]] = False
    assert removed == (~keep).sum() > 0
    n_keep = keep.sum()
    np.testing.assert_array_equal(p.x.numpy()[:n_keep], xs[keep])
    np.testing.assert_array_equal(p.id.numpy()[:n_keep], ids[keep])
    assert p.n == n_keep + added
