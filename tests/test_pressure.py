"""Pressure projection: divergence after the solve, MGPCG scaling, MGPCG vs Jacobi-PCG."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from embrun import backend
from embrun.grid.mac import FLUID, SOLID, Grid, MACGrid, cell_at, divisor, make_grid, node_at
from embrun.grid.pressure import PressureSolver


def _random_problem(n: int, preconditioner: str, tol: float, seed: int = 0):
    """A wavy free surface at y = 0.6, a solid sphere in the liquid, random face velocities."""
    backend.init()
    g = MACGrid((0.0, 0.0, 0.0), 1.0 / n, (n, n, n), True, "cpu")
    rng = np.random.default_rng(seed)
    c = (np.arange(n) + 0.5) / n
    z, y, x = np.meshgrid(c, c, c, indexing="ij")  # flat index x fastest
    phi = (y - 0.6 - 0.05 * np.sin(6.0 * x) * np.cos(4.0 * z)).astype(np.float32)
    flags = np.where(phi < 0, FLUID, 0)
    flags[(x - 0.5) ** 2 + (y - 0.3) ** 2 + (z - 0.5) ** 2 < 0.15**2] = SOLID
    g.flags.assign(flags.ravel().astype(np.int32))
    g.phi.assign(phi.ravel())
    for a in range(3):
        g.vel[a].assign(rng.standard_normal(g.face_counts[a]).astype(np.float32))
    g.enforce_solid()
    return g, PressureSolver(g, preconditioner, tol, 1000), flags.ravel() == FLUID


def _divergence(g: MACGrid) -> np.ndarray:
    out = wp.zeros(g.num_cells, dtype=float, device="cpu")
    g.divergence(out)
    return out.numpy()


@pytest.mark.parametrize("preconditioner", ["multigrid", "jacobi"])
def test_projection_removes_divergence(preconditioner):
    tol = 1e-4
    g, ps, fluid = _random_problem(32, preconditioner, tol)
    d0 = np.linalg.norm(_divergence(g)[fluid])
    iterations, residual = ps.project(g)
    d1 = np.linalg.norm(_divergence(g)[fluid])
    assert residual <= tol
    # ||div|| / ||div0|| equals the relative residual (b = -h^2 div); float32 round-off aside
    assert d1 / d0 <= 1.05 * tol
    assert 1 < iterations < 1000


def test_mgpcg_iterations_independent_of_resolution_and_beat_jacobi():
    tol = 1e-3
    counts = {}
    for n in (32, 64):
        for pre in ("multigrid", "jacobi"):
            g, ps, _ = _random_problem(n, pre, tol)
            counts[n, pre] = ps.project(g)[0]
    mg32, mg64 = counts[32, "multigrid"], counts[64, "multigrid"]
    assert mg64 <= 1.5 * mg32, counts
    # Jacobi-PCG grows like n; multigrid stays flat
    assert counts[32, "jacobi"] >= 5 * mg32, counts
    assert counts[64, "jacobi"] >= 8 * mg64, counts


def test_jacobi_and_multigrid_give_the_same_pressure():
    tol = 1e-6
    pressures = []
    for pre in ("multigrid", "jacobi"):
        g, ps, fluid = _random_problem(32, pre, tol, seed=3)
        ps.project(g)
        pressures.append(ps.pressure.numpy()[fluid].astype(np.float64))
    mg, jac = pressures
    rel = np.linalg.norm(mg - jac) / np.linalg.norm(jac)
    assert rel < 1e-4, rel


def test_projection_with_a_moving_solid_keeps_its_velocity_on_its_faces():
    """A solid sphere moving at v in the liquid: after the solve the liquid is divergence-free
    and every face of the sphere carries v's normal component (the moving-wall flux)."""
    tol = 1e-4
    g, ps, fluid = _random_problem(32, "multigrid", tol)
    v = np.array([0.3, -0.2, 0.5], dtype=np.float32)
    solid = g.flags.numpy() == SOLID
    g.solid_vel.assign(np.where(solid[:, None], v[None, :], 0.0).astype(np.float32))
    g.enforce_solid()
    d0 = np.linalg.norm(_divergence(g)[fluid])
    _, residual = ps.project(g)
    assert residual <= tol
    assert np.linalg.norm(_divergence(g)[fluid]) / d0 <= 1.05 * tol
    n = 32
    sol = solid.reshape(n, n, n)  # [z, y, x]
    for a in range(3):
        u = g.vel[a].numpy().reshape([n + (a == 2), n + (a == 1), n + (a == 0)])
        # faces with the sphere on exactly one side
        pad = [(0, 0)] * 3
        pad[2 - a] = (1, 1)
        s = np.pad(sol, pad)
        lo = np.take(s, range(0, n + 1), axis=2 - a)
        hi = np.take(s, range(1, n + 2), axis=2 - a)
        faces = lo ^ hi
        assert faces.sum() > 50
        np.testing.assert_allclose(u[faces], v[a], rtol=0, atol=1e-6)


def test_multigrid_preconditioner_is_symmetric_positive_definite():
    """CG needs a symmetric positive definite preconditioner: <M a, b> = <a, M b> and
    <M a, a> > 0 for the V-cycle (which leaves out the residual of the cells its last
    pre-smoothing half-sweep solved and the coarse correction of the cells its first
    post-smoothing half-sweep overwrites). (That its coarse correction works shows in the
    iteration counts above.)"""
    g, ps, _ = _random_problem(32, "multigrid", 1e-3, seed=5)
    ps.build(g)
    lv = ps.levels[0]
    ids = lv.active.indices.numpy()[: lv.active.count]
    rng = np.random.default_rng(7)

    def vec():
        v = np.zeros(lv.n, dtype=np.float32)
        v[ids] = rng.standard_normal(len(ids))
        return v

    def precondition(v):
        return ps._precondition(wp.array(v, dtype=float, device="cpu")).numpy().astype(np.float64)

    a, b = vec(), vec()
    ma, mb = precondition(a), precondition(b)
    assert abs(ma @ b - a @ mb) <= 1e-4 * np.sqrt((ma @ ma) * (b @ b)), (ma @ b, a @ mb)
    assert ma @ a > 0.0 and mb @ b > 0.0



@wp.kernel
def _coords(g: Grid, nodes: int, out: wp.array(dtype=wp.vec3i)):
    t = wp.tid()
    if nodes != 0:
        out[t] = node_at(g, t)
    else:
        out[t] = cell_at(g, t)


def test_multiply_shift_unflat_equals_division():
    """node_at / cell_at (multiply-shift divisions) equal the divisions on every index of
    odd-sized grids; the divisor is exact up to the largest dividend it accepts and refused
    (0: the kernels divide) beyond."""
    for dims in [(7, 5, 3), (61, 1, 33), (127, 126, 125)]:
        g = make_grid((0, 0, 0), 1.0, dims, 1)
        assert g.node_mz != 0 and g.cell_my != 0
        for nodes, d in ((1, [n + 1 for n in dims]), (0, list(dims))):
            n = d[0] * d[1] * d[2]
            out = wp.zeros(n, dtype=wp.vec3i)
            wp.launch(_coords, n, [g, nodes, out])
            t = np.arange(n)
            want = np.stack([t % d[0], (t // d[0]) % d[1], t // (d[0] * d[1])], axis=1)
            np.testing.assert_array_equal(out.numpy(), want)
    rng = np.random.default_rng(1)
    for d in [3, 127, 4097, 16641, 66049, 262143]:
        largest = min(2**31 - 1, 2**48 // d - 2, d * (2**16 - 1) - 1)  # exact, and t m within 64 bits
        m = divisor(d, largest)
        assert m != 0
        t = np.concatenate([rng.integers(0, largest, 100000), np.arange(largest - 5000, largest + 1)]).astype(np.uint64)
        np.testing.assert_array_equal((t * np.uint64(m)) >> np.uint64(48), t // np.uint64(d))
        assert divisor(d, largest + max(2**48 // d, d * 2**16)) == 0
    g = make_grid((0, 0, 0), 1.0, (4000, 4000, 200), 1)  # 3.2e9 nodes: past int32, divides
    assert g.node_mz == 0 and g.cell_mz == 0
