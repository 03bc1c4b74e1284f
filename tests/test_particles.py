"""ParticleSet: sorting, compaction and growth keep every carried attribute with its particle,
checkpoints round-trip bitwise and bad ones are refused naming the field, frames are id-ordered."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from embrun import backend
from embrun.neighbors import CellGrid
from embrun.particles import ParticleKind, ParticleSet
from embrun.solver import SolverError

backend.init()

N = 300


def _set(double_buffered: bool, capacity: int = 400) -> tuple[ParticleSet, dict[str, np.ndarray]]:
    """A set of N particles with per-particle masses and kinds, a carried float and matrix
    attribute and a scratch one, all filled with distinct random values."""
    rng = np.random.default_rng(7)
    ps = ParticleSet(capacity, "cpu", radius=0.01, mass=0.5, per_particle_mass=True, per_particle_kind=True,
                     double_buffered=double_buffered)
    ps.register("kappa", float)
    ps.register("c", wp.mat33)
    ps.register("tmp", float, carried=False)
    values = {
        "x": rng.uniform(0.0, 1.0, (N, 3)).astype(np.float32),
        "v": rng.standard_normal((N, 3)).astype(np.float32),
        "mass": rng.uniform(0.1, 2.0, N).astype(np.float32),
        "kind": rng.integers(0, len(ParticleKind), N).astype(np.int32),
        "kappa": rng.standard_normal(N).astype(np.float32),
        "c": rng.standard_normal((N, 3, 3)).astype(np.float32),
    }
    ids = rng.permutation(1000)[:N].astype(np.int32)  # persistent ids need not be 0..n-1
    ps.load(values["x"], values["v"], ids=ids, mass=values["mass"], kind=values["kind"],
            kappa=values["kappa"], c=values["c"])
    values["id"] = ids
    return ps, values


def _assert_rows(ps: ParticleSet, values: dict[str, np.ndarray], rows: np.ndarray) -> None:
    """Slot k of every carried attribute holds row rows[k] of the loaded values, bitwise."""
    h = ps.host()
    assert sorted(h) == sorted(values)
    for name, a in values.items():
        np.testing.assert_array_equal(h[name], a[rows], err_msg=name)


@pytest.mark.parametrize("double_buffered", [False, True])
def test_permutation_round_trip_carries_every_attribute_and_id(double_buffered):
    """A random permutation moves every carried attribute and the id with its particle;
    sorting by id afterwards gives back the loaded order, bitwise."""
    ps, values = _set(double_buffered)
    perm = np.random.default_rng(1).permutation(N).astype(np.int32)
    ps.permute(perm)
    _assert_rows(ps, values, perm)
    ps.sort_by_key(ps.id)
    _assert_rows(ps, values, np.argsort(values["id"], kind="stable"))
    # the flat views alias the (current) front arrays
    np.testing.assert_array_equal(ps.xf.numpy()[: 3 * N], ps.x.numpy()[:N].ravel())
    np.testing.assert_array_equal(ps.vf.numpy()[: 3 * N], ps.v.numpy()[:N].ravel())


@pytest.mark.parametrize("double_buffered", [False, True])
def test_reorder_by_cell_grid_follows_its_order(double_buffered):
    """reorder(cells) puts every carried attribute in the grid's cell order; a single-buffered
    set keeps its arrays and views where they were (the invariant the list loops rely on)."""
    ps, values = _set(double_buffered)
    x_before, xf_before = ps.x, ps.xf
    cells = CellGrid((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0.1, ps.capacity, "cpu")
    cells.build(ps.x, ps.n)
    order = cells.order.numpy()[:N].copy()
    ps.reorder(cells)
    _assert_rows(ps, values, order)
    assert (ps.x is x_before and ps.xf is xf_before) != double_buffered


@pytest.mark.parametrize("double_buffered", [False, True])
@pytest.mark.parametrize("with_scan", [False, True])
def test_compaction_keeps_the_marked_particles_in_order(double_buffered, with_scan):
    """compact(keep) keeps exactly the marked particles, in their order, with their ids and
    attributes; the scan and count may come from the caller (FLIP's reseeder)."""
    ps, values = _set(double_buffered)
    mask = np.random.default_rng(2).uniform(size=N) < 0.6
    keep = wp.array(mask.astype(np.int32), dtype=wp.int32, device="cpu")
    if with_scan:
        scan = np.concatenate([[0], np.cumsum(mask)[:-1]]).astype(np.int32)
        kept = ps.compact(keep, wp.array(scan, dtype=wp.int32, device="cpu"), int(mask.sum()))
    else:
        kept = ps.compact(mask)
    assert kept == ps.n == mask.sum()
    _assert_rows(ps, values, np.flatnonzero(mask))
    assert ps.next_id == values["id"].max() + 1  # ids of removed particles are not given out again


def test_growth_keeps_contents_and_new_particles_get_new_ids():
    """reserve() keeps every particle and moves x, v and their views together; append() gives
    new ids from next_id and the uniform mass and kind; going past the capacity is refused."""
    ps, values = _set(False, capacity=N)
    with pytest.raises(SolverError, match="capacity 300"):
        ps.append(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32))
    ps.reserve(2 * N)
    assert ps.capacity == 2 * N and ps.x.shape[0] == 2 * N
    _assert_rows(ps, values, np.arange(N))
    np.testing.assert_array_equal(ps.xf.numpy()[: 3 * N], values["x"].ravel())
    first = ps.next_id
    ids = ps.append(np.ones((5, 3), np.float32), np.zeros((5, 3), np.float32))
    np.testing.assert_array_equal(ids, np.arange(first, first + 5))
    h = ps.host()
    np.testing.assert_array_equal(h["id"][N:], ids)
    np.testing.assert_array_equal(h["mass"][N:], np.float32(0.5))
    np.testing.assert_array_equal(h["kind"][N:], int(ParticleKind.FLUID))
    assert ps.n == N + 5 and ps.next_id == first + 5


def test_checkpoint_restore_round_trip_is_bitwise():
    """A checkpoint under a prefix restores every carried attribute, the count and next_id
    bitwise into a fresh set; scratch attributes are not part of it."""
    ps, _ = _set(True)
    ps.permute(np.random.default_rng(3).permutation(N).astype(np.int32))
    ps.next_id = 5000
    data = ps.checkpoint("band_")
    assert sorted(data) == sorted(f"band_{k}" for k in ("x", "v", "mass", "kind", "id", "kappa", "c", "next_id"))
    fresh, _ = _set(True)
    fresh.compact(np.zeros(N, dtype=np.int32))  # a different state before the restore
    fresh.restore(data, prefix="band_")
    assert fresh.n == ps.n and fresh.next_id == 5000
    a, b = ps.host(), fresh.host()
    for name in a:
        assert a[name].dtype == b[name].dtype and np.array_equal(a[name], b[name]), name


def test_restore_refuses_missing_fields_and_wrong_counts():
    """restore names the missing field, the field of the wrong length, the count the owner
    requires and the capacity, each with a SolverError."""
    ps, _ = _set(False)
    data = ps.checkpoint("band_")
    missing = {k: v for k, v in data.items() if k != "band_kappa"}
    with pytest.raises(SolverError, match="lacks 'band_kappa'"):
        ps.restore(missing, prefix="band_")
    with pytest.raises(SolverError, match="lacks 'x'"):
        ps.restore(data)  # written under another prefix
    short = dict(data, band_v=data["band_v"][:-1])
    with pytest.raises(SolverError, match="'band_v' has shape"):
        ps.restore(short, prefix="band_")
    with pytest.raises(SolverError, match="holds 300 particles, the scene has 301"):
        ps.restore(data, prefix="band_", count=N + 1)
    small = ParticleSet(N - 1, "cpu", radius=0.01, mass=0.5, per_particle_mass=True, per_particle_kind=True)
    small.register("kappa", float)
    small.register("c", wp.mat33)
    with pytest.raises(SolverError, match="more than the capacity 299"):
        small.restore(data, prefix="band_")


def test_frame_attributes_are_id_ordered():
    """frame_attributes gives one row per particle by increasing id: position, velocity, id,
    mass, kind, the extras asked for and the caller's internal-order arrays, all reordered
    alike; uniform masses and kinds are written out in full."""
    ps, values = _set(False)
    ps.permute(np.random.default_rng(4).permutation(N).astype(np.int32))
    internal = ps.host()["kappa"] * 2.0  # an array the caller holds in internal order
    f = ps.frame_attributes(extras=["c"], arrays={"density": internal})
    by_id = np.argsort(values["id"])
    assert np.all(np.diff(f["id"]) > 0)
    for frame_name, name in [("position", "x"), ("velocity", "v"), ("id", "id"), ("mass", "mass"),
                             ("kind", "kind"), ("c", "c")]:
        np.testing.assert_array_equal(f[frame_name], values[name][by_id], err_msg=name)
    np.testing.assert_array_equal(f["density"], values["kappa"][by_id] * 2.0)
    assert f["id"].dtype == f["kind"].dtype == np.int32 and f["position"].dtype == np.float32

    plain = ParticleSet(4, "cpu", radius=0.01, mass=0.25, kind=ParticleKind.SPLASH)
    plain.load(np.zeros((4, 3), np.float32), np.zeros((4, 3), np.float32))
    g = plain.frame_attributes()
    np.testing.assert_array_equal(g["mass"], np.float32(0.25))
    np.testing.assert_array_equal(g["kind"], int(ParticleKind.SPLASH))
    assert "mass" not in ParticleSet(4, "cpu", radius=0.01).frame_attributes()


def test_kinds_keep_their_values_and_attribute_names_are_checked():
    """The kind values are what frames on disk hold; a registered name may not shadow the
    set's own attributes."""
    assert [int(k) for k in (ParticleKind.FLUID, ParticleKind.FICTITIOUS, ParticleKind.SPLASH)] == [0, 1, 2]
    ps = ParticleSet(4, "cpu", radius=0.01)
    for bad in ("x", "id", "mass", "n", "compact", "not a name"):
        with pytest.raises(ValueError, match="cannot name"):
            ps.register(bad, float)
