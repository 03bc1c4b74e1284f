"""A solver's frame fields (Solver.frame_fields) and the grid level set codec
(embrun.io.grid_levelset): the round trip through a frame file, the driver writing a solver's
fields into every frame, deflated grids, and damaged grid fields refused naming the frame."""

from __future__ import annotations

import zipfile
import zlib

import numpy as np
import pytest
from synthetic_sequences import hybrid_slab
from test_driver import Ballistic, small_scene

from embrun import simulation
from embrun.errors import SequenceError, SolverError
from embrun.io.frame_check import check_frames
from embrun.io.grid_levelset import GRID_DX, GRID_ORIGIN, GRID_PHI, decode_levelset, encode_levelset
from embrun.io.sequence import STEP_PREFIX, Frame, read_sequence
from embrun.io.sequence_writer import save_npz_atomic


def sphere_phi(shape=(12, 10, 14), dx=0.05, origin=(0.1, -0.2, 0.3), centre=(0.4, 0.05, 0.6), r=0.2):
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    x = np.asarray(origin) + dx * idx
    return np.linalg.norm(x - np.asarray(centre), axis=-1) - r, np.asarray(origin), dx


def test_round_trip_through_a_frame_file(tmp_path):
    """encode -> frame file -> decode gives phi to float16's precision (3 digits), origin
    and dx exactly; sampling at the cell centres gives the cells' values and, for a linear
    field, sampling anywhere in the grid's cells (the outer half cells too) is exact."""
    phi, origin, dx = sphere_phi()
    fields = encode_levelset(phi, origin, dx, narrow_band=100)
    assert fields[GRID_PHI].dtype == np.float16 and fields[GRID_ORIGIN].dtype == np.float64
    path = save_npz_atomic(tmp_path / "f.npz", {"time": np.float64(0), "position": np.zeros((1, 3), np.float32),
                                                **{STEP_PREFIX + k: v for k, v in fields.items()}})
    with np.load(path) as data:
        frame = Frame(0, 0.0, {"position": data["position"]},
                      {k[len(STEP_PREFIX):]: data[k] for k in data.files if k.startswith(STEP_PREFIX)})
    ls = decode_levelset(frame)
    np.testing.assert_allclose(ls.phi, phi, rtol=1e-3, atol=1e-4)
    np.testing.assert_array_equal(ls.origin, origin)
    assert ls.dx == dx
    centres = origin + dx * np.array([[0, 0, 0], [3, 4, 5], [11, 9, 13]])
    np.testing.assert_allclose(ls.sample(centres), ls.phi[(0, 3, 11), (0, 4, 9), (0, 5, 13)], rtol=1e-6)
    plane = np.einsum("ijkl,l->ijk", np.stack(np.meshgrid(*[np.arange(n) * dx for n in phi.shape],
                                                         indexing="ij"), -1), [0.5, -0.25, 1.0])
    linear = decode_levelset(Frame(0, 0.0, {}, encode_levelset(plane, origin, dx, narrow_band=100)))
    rng = np.random.default_rng(0)
    n = np.asarray(phi.shape)
    p = origin + dx * (0.5 * (n - 1) + rng.uniform(-0.5, 0.5, (200, 3)) * n)  # the cells, outer halves too
    expect = (p - origin) @ np.array([0.5, -0.25, 1.0])
    np.testing.assert_allclose(linear.sample(p), expect, atol=2e-3)  # float16 of values up to ~1.2
    # between the outer centres and the grid's side the outer gradient continues; beyond the
    # side the distance to it is added
    side = np.array([[ls.lower[0] + 0.2 * dx, centres[1, 1], centres[1, 2]],
                     [ls.lower[0] - 0.1, centres[1, 1], centres[1, 2]]])
    slope = (ls.phi[1, 4, 5] - ls.phi[0, 4, 5]) / dx
    edge = ls.phi[0, 4, 5] - slope * np.array([0.3 * dx, 0.5 * dx])
    np.testing.assert_allclose(ls.sample(side), edge + np.array([0.0, 0.1]), rtol=1e-5)
    assert decode_levelset(Frame(0, 0.0, {}, {"dt": np.ones(2)})) is None


def test_far_field_keeps_only_its_sign():
    """Within the narrow band (4 cells) the distances are kept; beyond it each value is 4 cells
    with its sign, so inside and outside stay apart while the far field deflates to little."""
    phi, origin, dx = sphere_phi(shape=(40, 40, 40), dx=0.02, centre=(0.5, 0.2, 0.7), r=0.25)
    stored = encode_levelset(phi, origin, dx)[GRID_PHI].astype(np.float64)
    near = np.abs(phi) < 4 * dx
    np.testing.assert_allclose(stored[near], phi[near], rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(np.abs(stored[~near]), 4 * dx, rtol=1e-3)
    assert np.array_equal(np.sign(stored), np.sign(phi))
    full = encode_levelset(phi, origin, dx, narrow_band=1000)[GRID_PHI]
    assert len(zlib.compress(stored.astype(np.float16).tobytes())) < 0.5 * len(zlib.compress(full.tobytes()))


def test_encode_refuses_what_is_no_level_set():
    """A 2-D phi, a NaN or a zero cell size is refused before it is written."""
    phi, origin, dx = sphere_phi()
    with pytest.raises(SolverError, match="grid_phi' has shape"):
        encode_levelset(phi[0], origin, dx)
    with pytest.raises(SolverError, match="NaN"):
        encode_levelset(np.where(phi > 0.1, np.nan, phi), origin, dx)
    with pytest.raises(SolverError, match="grid_phi_dx"):
        encode_levelset(phi, origin, 0.0)
    with pytest.raises(SolverError, match="narrow band"):
        encode_levelset(phi, origin, dx, narrow_band=0)


class GridBallistic(Ballistic):
    """The driver's stand-in solver, also keeping a level set that rises with its step count."""

    def frame_fields(self):
        phi, origin, dx = sphere_phi()
        return encode_levelset(phi + 0.01 * self.t, origin, dx, narrow_band=100)


def test_driver_writes_a_solvers_frame_fields(tmp_path, monkeypatch):
    """Every frame the driver writes holds the solver's frame fields of that moment (the
    state after the frame's last step), deflated in the archive; the step series are
    unchanged and the diagnostics leave the grid out."""
    monkeypatch.setattr(simulation, "make_solver", GridBallistic)
    simulation.simulate(small_scene(end_time=0.2), tmp_path / "run", device="cpu")
    seq = read_sequence(tmp_path / "run")
    phi, _, _ = sphere_phi()
    for fr in seq:
        ls = decode_levelset(fr)
        np.testing.assert_allclose(ls.phi, phi + 0.01 * fr.time, rtol=1e-3, atol=1e-4)
        if fr.index:  # frame 0 follows no step
            assert fr.steps["pressure_iterations"].shape == fr.steps["dt"].shape
    with zipfile.ZipFile(seq.frame_path(1)) as z:
        kinds = {i.filename: i.compress_type for i in z.infolist()}
    assert kinds[f"{STEP_PREFIX}{GRID_PHI}.npy"] == zipfile.ZIP_DEFLATED
    assert kinds["position.npy"] == zipfile.ZIP_STORED
    diag = seq.diagnostics()
    assert GRID_PHI not in diag and len(diag["dt"]) == len(diag["pressure_iterations"])


def test_default_solver_writes_no_fields(tmp_path, monkeypatch):
    """A solver that keeps no grid (the default frame_fields) writes frames as before: no
    grid member, every member stored uncompressed (np.savez's archive)."""
    monkeypatch.setattr(simulation, "make_solver", Ballistic)
    simulation.simulate(small_scene(end_time=0.1), tmp_path / "run", device="cpu")
    seq = read_sequence(tmp_path / "run")
    with zipfile.ZipFile(seq.frame_path(1)) as z:
        assert all(i.compress_type == zipfile.ZIP_STORED for i in z.infolist())
        assert not any("grid_phi" in n for n in z.namelist())


def test_a_field_clashing_with_a_step_statistic_is_refused(tmp_path, monkeypatch):
    """A frame field named like one of the solver's step statistics would hide it: refused."""

    class Clash(Ballistic):
        def frame_fields(self):
            return {"pressure_iterations": np.zeros((2, 2, 2))}

    monkeypatch.setattr(simulation, "make_solver", Clash)
    with pytest.raises(SolverError, match="pressure_iterations"):
        simulation.simulate(small_scene(end_time=0.1), tmp_path / "run", device="cpu")


@pytest.mark.parametrize("damage, why", [
    (lambda a: a.pop(STEP_PREFIX + GRID_ORIGIN), "no 'grid_phi_origin'"),
    (lambda a: a.update({STEP_PREFIX + GRID_PHI: a[STEP_PREFIX + GRID_PHI][0]}), "grid_phi' has shape"),
    (lambda a: a.update({STEP_PREFIX + GRID_ORIGIN: np.zeros(2)}), "grid_phi_origin' has shape"),
    (lambda a: a.update({STEP_PREFIX + GRID_DX: np.float64(-1.0)}), "grid_phi_dx' must be"),
])
def test_damaged_grid_fields_name_the_frame(tmp_path, damage, why):
    """A frame whose grid level set lacks an array, has the wrong dimensions or a bad cell
    size: reading it raises SequenceError naming the frame file and the array; the frame
    check (`embrun info`, resume) reports it from the headers when the shape is wrong."""
    seq, _ = hybrid_slab(tmp_path / "slab", frames=2)
    path = seq.frame_path(1)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    damage(arrays)
    save_npz_atomic(path, arrays)
    with pytest.raises(SequenceError, match=why) as e:
        seq[1]
    assert str(path) in str(e.value)
    report = check_frames(seq)
    if "must be" not in why:  # values are not read by the header check
        assert set(report.damaged) == {1} and why in report.damaged[1]
    assert decode_levelset(seq[0]) is not None


def test_liquid_points_fill_the_grids_liquid_on_the_rest_lattice():
    """The grid's liquid as lattice points: a box of exactly n spacings holds n per axis, centred
    (0.01 + 0.02 k for 0.4 m at 0.02, whatever the rounding of 0.4 / 0.02), only where
    phi < -below, and none in a lattice cell another point already holds."""
    ls = decode_levelset(Frame(0, 0.0, {}, encode_levelset(
        np.broadcast_to((0.04 + 0.08 * np.arange(5))[None, :, None] - 0.3, (5, 5, 5)),
        np.full(3, 0.04), 0.08)))
    pts = ls.liquid_points(0.02, below=0.04)
    ys = np.unique(np.round(pts[:, 1], 6))
    np.testing.assert_allclose(ys, 0.01 + 0.02 * np.arange(13), atol=1e-6)   # y < 0.26
    assert len(np.unique(np.round(pts[:, 0], 6))) == 20 and len(pts) == 20 * 13 * 20
    taken = pts[::7] + 0.004
    left = ls.liquid_points(0.02, below=0.04, taken=taken)
    assert len(left) == len(pts) - len(taken)
