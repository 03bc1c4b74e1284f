"""`embrun import` / embrun.import_points: numbered point files from other tools as a Sequence.

Round trips (a Sequence exported without velocities and ids, then imported, gives back the
same positions bitwise, the particles' identity and their velocities), the formats (PLY
binary and ascii, BGEO, VTK XML with its .pvd times, SPlisHSPlasH's legacy VTK), and every
bad input through the CLI (exit code 2, one message naming the file or option, nothing
written beyond complete frames).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from synthetic_sequences import G, falling_sphere
from typer.testing import CliRunner

import embrun
from embrun.cli import app
from embrun.io.bgeo import write_bgeo
from embrun.io.export_ply import point_properties, read_ply, write_ply
from embrun.io.exporters import export_sequence
from embrun.io.point_tracking import greedy_assignment
from embrun.io.sequence import Sequence

runner = CliRunner()
FPS = 30.0
EPS32 = float(np.finfo(np.float32).eps)


def by_id(positions: np.ndarray, ids: np.ndarray) -> np.ndarray:
    return positions[np.argsort(ids, kind="stable")]


def write_shuffled_ply(seq: Sequence, folder: Path, ascii: bool = False, seed: int = 0) -> list[np.ndarray]:
    """Each frame of ``seq`` as ``fluid_<k+1>.ply`` with positions only, its points in a new
    random order; return each file's original ids (the order it wrote)."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    order_ids = []
    for k, fr in enumerate(seq):
        perm = rng.permutation(len(fr))
        write_ply(folder / f"fluid_{k + 1}.ply", point_properties({"position": fr.position[perm]}), ascii=ascii)
        order_ids.append(fr["id"][perm])
    return order_ids


def matched_fraction(imported: Sequence, original_ids: list[np.ndarray]) -> float:
    """The fraction of points over all frames whose matched id names the same particle as
    the original id (frame 0 defines the correspondence)."""
    first = imported[0]["id"]
    to_original = dict(zip(first.tolist(), original_ids[0].tolist(), strict=True))
    right = total = 0
    for k, fr in enumerate(imported):
        right += sum(to_original.get(i) == o for i, o in zip(fr["id"].tolist(), original_ids[k].tolist(), strict=True))
        total += len(fr)
    return right / total


@pytest.fixture(scope="module")
def sphere(tmp_path_factory) -> Sequence:
    """A lattice ball falling ballistically: x(t) = x0 + v0 t - g t^2 / 2, 8 frames at 30 fps."""
    return falling_sphere(tmp_path_factory.mktemp("seq") / "sphere", frames=8, fps=FPS)


def test_ballistic_ply_round_trip_is_exact(sphere, tmp_path):
    """Exported with positions only (embrun export --attributes ''), imported: the positions
    are the same bits, ids recover the particles' order, and the velocities are the exact
    ballistic ones up to float32 rounding of the positions: the three-point differences are
    exact for a trajectory quadratic in t, so the only error is the positions' rounding,
    eps32 |x| times the stencil's weights (sum |w| <= 4 / dt)."""
    files = export_sequence(sphere, "ply", tmp_path / "ply", attributes=[])
    assert set(read_ply(files[0])[0]) == {"x", "y", "z"}
    seq = embrun.import_points(tmp_path / "ply", tmp_path / "imported", fps=FPS)
    assert len(seq) == len(sphere) and seq.fps == FPS
    assert seq.particle_radius == pytest.approx(sphere.particle_radius, rel=1e-5)  # spacing 2 r
    assert seq.derived_from["process"] == "import" and seq.derived_from["params"]["fps"] == FPS
    assert seq.scene["import"]["particle_radius_source"].startswith("estimated")
    bound = EPS32 * 1.5 * 4 * FPS * 4  # |x| < 1.5, sum |w| dt <= 4, a factor 4 for the differences' rounding
    up = np.array([0.0, 1.0, 0.0])
    for orig, imp in zip(sphere, seq, strict=True):
        assert np.array_equal(by_id(imp.position, imp["id"]), by_id(orig.position, orig["id"]))
        exact = np.array([0.3, 0.0, -0.2]) - G * orig.time * up
        assert np.abs(imp.velocity - exact).max() < bound
        assert imp.time == pytest.approx(orig.time, abs=1e-12)
    lo, hi = seq.bounds
    assert all(np.all(fr.position > lo) and np.all(fr.position < hi) for fr in seq)


@pytest.mark.parametrize("ascii", [False, True])
def test_matching_recovers_identity_of_shuffled_points(sphere, tmp_path, ascii):
    """Every frame's points in a new random order (a tool that sorts its particles): the
    matching gives each particle the id it had in frame 0 in every frame (fraction 1.0)."""
    original_ids = write_shuffled_ply(sphere, tmp_path / "ply", ascii=ascii)
    seq = embrun.import_points(tmp_path / "ply", tmp_path / "imported", fps=FPS, particle_radius=0.01)
    assert matched_fraction(seq, original_ids) == 1.0
    assert seq.scene["import"]["ids_appeared"] == 0 and seq.scene["import"]["velocity_unknown"] == 0


def test_greedy_assignment_matches_the_global_greedy_order():
    """The rounds of mutual-nearest pairs give the matching that taking pairs by increasing
    distance gives (random candidate pairs with distinct distances)."""
    rng = np.random.default_rng(3)
    i, j = rng.integers(0, 40, 300), rng.integers(0, 40, 300)
    d = rng.random(300)
    ai, aj = greedy_assignment(i, j, d)
    used_i, used_j, expect = set(), set(), set()
    for k in np.argsort(d):
        if i[k] not in used_i and j[k] not in used_j:
            used_i.add(i[k])
            used_j.add(j[k])
            expect.add((int(i[k]), int(j[k])))
    assert set(zip(ai.tolist(), aj.tolist(), strict=True)) == expect


SCENE = {
    "name": "tiny_dam",
    "domain": {"min": [0, 0, 0], "max": [0.4, 0.3, 0.1]},
    "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.1, 0.2, 0.1]}],
    "solver": {"type": "dfsph", "particle_radius": 0.01},
    "output": {"fps": 120, "end_time": 0.1, "attributes": ["velocity"]},
}


def test_dfsph_run_round_trip(tmp_path):
    """A tiny DFSPH dam break (120 fps), exported as PLY without velocities and ids and with
    its points shuffled per frame, imported: identity recovered in every frame (1.0), the
    positions bitwise, and the velocities close to the solver's: the differences see the
    mean velocity over a frame, which differs from the solver's instantaneous one by about
    |dv/dt| dt / 2 at the ends and (dt^2 / 6) |d3x/dt3| inside."""
    scene = tmp_path / "tiny.json"
    scene.write_text(json.dumps(SCENE))
    embrun.simulate(embrun.load_scene(scene), tmp_path / "run", device="cpu")
    run = embrun.read_sequence(tmp_path / "run")
    original_ids = write_shuffled_ply(run, tmp_path / "ply", seed=1)
    seq = embrun.import_points(tmp_path / "ply", tmp_path / "imported", fps=120)
    assert matched_fraction(seq, original_ids) == 1.0
    for k, (orig, imp) in enumerate(zip(run, seq, strict=True)):
        orig_of_imp = original_ids[0][imp["id"]]  # frame 0's ids are its points' order
        mine = imp.position[np.argsort(orig_of_imp)]
        assert np.array_equal(mine, orig.position[np.argsort(orig["id"])])
        err = np.abs(imp.velocity[np.argsort(orig_of_imp)] - orig.velocity[np.argsort(orig["id"])])
        # the solver's velocities vary step to step (pressure solves) around the frame mean
        # the differences see: a small error for most particles, under 0.1 m/s for all
        # (the front moves at up to 1.5 m/s)
        assert float(np.median(err)) < 0.01 and float(err.max()) < 0.1, k


def test_bgeo_round_trip_takes_ids_and_velocities_from_the_files(sphere, tmp_path):
    """BGEO frames with v and id: both are taken from the files unchanged (no matching)."""
    export_sequence(sphere, "bgeo", tmp_path / "bgeo")
    seq = embrun.import_points(tmp_path / "bgeo", tmp_path / "imported", fps=FPS)
    assert seq.scene["import"]["ids"] == "from the files"
    for orig, imp in zip(sphere, seq, strict=True):
        assert np.array_equal(imp.position, orig.position) and np.array_equal(imp["id"], orig["id"])
        assert np.array_equal(imp.velocity, orig.velocity)


def test_vtu_with_pvd_needs_no_fps(sphere, tmp_path):
    """embrun's VTK export (.vtu frames and a .pvd with their times), positions only: the
    times come from the .pvd, so no fps is needed, and the positions are the same bits."""
    export_sequence(sphere, "vtk", tmp_path / "vtk", attributes=[])
    seq = embrun.import_points(tmp_path / "vtk", tmp_path / "imported")
    assert seq.fps == pytest.approx(FPS) and seq.scene["import"]["fps_source"].startswith("the .pvd")
    for orig, imp in zip(sphere, seq, strict=True):
        assert imp.time == orig.time
        assert np.array_equal(by_id(imp.position, imp["id"]), orig.position)


def write_legacy_vtk(path: Path, pos: np.ndarray, fields: dict[str, np.ndarray], truncate: int = 0) -> None:
    """A binary legacy VTK point file as SPlisHSPlasH writes it (POINTS, CELLS, CELL_TYPES,
    then a FIELD of point arrays)."""
    n = len(pos)
    types = {"f": "float", "i": "int", "u": "unsigned_int"}
    out = [b"# vtk DataFile Version 4.1\nSPlisHSPlasH particle data\nBINARY\nDATASET UNSTRUCTURED_GRID\n",
           f"POINTS {n} float\n".encode(), pos.astype(">f4").tobytes(), b"\n",
           f"CELLS {n} {2 * n}\n".encode(),
           np.stack([np.ones(n), np.arange(n)], 1).astype(">i4").tobytes(), b"\n",
           f"CELL_TYPES {n}\n".encode(), np.ones(n, ">i4").tobytes(), b"\n",
           f"POINT_DATA {n}\nFIELD FieldData {len(fields)}\n".encode()]
    for name, a in fields.items():
        comps = 1 if a.ndim == 1 else a.shape[1]
        out += [f"{name} {comps} {len(a)} {types[a.dtype.kind]}\n".encode(),
                a.astype(a.dtype.newbyteorder(">")).tobytes(), b"\n"]
    raw = b"".join(out)
    path.write_bytes(raw[: len(raw) - truncate] if truncate else raw)


def test_splishsplash_legacy_vtk(sphere, tmp_path):
    """SPlisHSPlasH's frames (ParticleData_Fluid_<n>.vtk with id and velocity FIELD arrays,
    a boundary sequence beside them chosen away by --pattern) through the CLI."""
    folder = tmp_path / "vtk"
    folder.mkdir()
    for k, fr in enumerate(sphere):
        write_legacy_vtk(folder / f"ParticleData_Fluid_{k + 1}.vtk", fr.position,
                         {"id": fr["id"].astype(np.uint32), "velocity": fr.velocity})
        write_legacy_vtk(folder / f"ParticleData_Boundary_{k + 1}.vtk", fr.position[:3], {})
    r = runner.invoke(app, ["import", str(folder), "-o", str(tmp_path / "two"), "--fps", "30"])
    assert r.exit_code == 2 and "--pattern" in r.output and "Traceback" not in r.output
    out = tmp_path / "imported"
    r = runner.invoke(app, ["import", str(folder), "-o", str(out), "--fps", "30",
                            "--pattern", "ParticleData_Fluid_*.vtk"])
    assert r.exit_code == 0, r.output
    seq = embrun.read_sequence(out)
    for orig, imp in zip(sphere, seq, strict=True):
        assert np.array_equal(imp.position, orig.position) and np.array_equal(imp["id"], orig["id"])
        assert np.array_equal(imp.velocity, orig.velocity)


def _bad_folder(tmp_path: Path, sphere: Sequence, case: str) -> tuple[Path, list[str], str]:
    """A folder of point files with the defect ``case``, extra CLI arguments, and what the
    message must name."""
    folder = tmp_path / "in"
    folder.mkdir()
    if case == "empty folder":
        return folder, ["--fps", "30"], str(folder)
    if case == "mismatched lengths":
        for k, fr in enumerate(sphere):
            write_legacy_vtk(folder / f"fluid_{k}.vtk", fr.position,
                             {"velocity": fr.velocity[:-1] if k == 2 else fr.velocity})
        return folder, ["--fps", "30"], "fluid_2.vtk"
    files = export_sequence(sphere, "ply", folder, attributes=[])
    if case == "missing frame":
        files[3].unlink()
        return folder, ["--fps", "30"], "frame number 3 is missing"
    if case == "unreadable file":
        files[2].write_bytes(b"not a point file at all")
        return folder, ["--fps", "30"], files[2].name
    if case == "truncated file":
        files[5].write_bytes(files[5].read_bytes()[:-50])
        return folder, ["--fps", "30"], files[5].name
    if case == "one frame without velocity":
        for p in files[1:]:
            p.unlink()
        return folder, ["--fps", "30"], files[0].name
    if case == "no fps":
        return folder, [], "--fps"
    if case == "bad fps":
        return folder, ["--fps", "-3"], "--fps"
    raise AssertionError(case)


@pytest.mark.parametrize("case", ["empty folder", "mismatched lengths", "missing frame", "unreadable file",
                                  "truncated file", "one frame without velocity", "no fps", "bad fps"])
def test_bad_input_exits_2_naming_it_and_writes_nothing(sphere, tmp_path, case):
    """Each bad input: exit code 2, one message naming the file or option, no traceback,
    no output folder."""
    folder, extra, named = _bad_folder(tmp_path, sphere, case)
    out = tmp_path / "out"
    r = runner.invoke(app, ["import", str(folder), "-o", str(out), *extra])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and named in r.output.replace("\n", ""), r.output
    assert not out.exists() or not any(p.name != ".embrun.lock" for p in out.rglob("*"))


def test_existing_output_resume_and_force(sphere, tmp_path):
    """OUT exists: refused (exit 2 naming --force and --resume). An import stopped midway
    (its last frames missing) continues with --resume to the same frames; --resume with
    other parameters is refused; --force imports again; a folder that is not a Sequence is
    not replaced."""
    export_sequence(sphere, "ply", tmp_path / "ply", attributes=[])
    out = tmp_path / "out"
    args = ["import", str(tmp_path / "ply"), "-o", str(out), "--fps", "30"]
    assert runner.invoke(app, args).exit_code == 0
    full = [dict(fr.attributes) for fr in embrun.read_sequence(out)]
    r = runner.invoke(app, args)
    assert r.exit_code == 2 and "--force" in r.output and "--resume" in r.output
    for k in (6, 7):
        (out / "frames" / f"frame_{k:05d}.npz").unlink()
    r = runner.invoke(app, [*args, "--resume"])
    assert r.exit_code == 0, r.output
    again = embrun.read_sequence(out)
    assert len(again) == len(full)
    for fr, before in zip(again, full, strict=True):
        assert all(np.array_equal(fr[k], before[k]) for k in before)
    r = runner.invoke(app, [*args[:-1], "60", "--resume"])
    assert r.exit_code == 2 and "fps" in r.output, r.output
    r = runner.invoke(app, [*args[:-1], "60", "--force"])
    assert r.exit_code == 0, r.output
    assert embrun.read_sequence(out).fps == 60
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    r = runner.invoke(app, ["import", str(tmp_path / "ply"), "-o", str(other), "--fps", "30", "--force"])
    assert r.exit_code == 2 and "not an embrun Sequence" in r.output
    assert (other / "notes.txt").read_text() == "mine" and sorted(p.name for p in other.iterdir()) == ["notes.txt"]


def test_bgeo_pscale_and_gz(sphere, tmp_path):
    """Gzip-compressed .bgeo.gz frames with pscale read like .bgeo ones."""
    import gzip

    folder = tmp_path / "gz"
    folder.mkdir()
    for k, fr in enumerate(sphere):
        p = write_bgeo(tmp_path / f"f{k}.bgeo", {"position": fr.position}, pscale=0.01)
        (folder / f"splash.{k:04d}.bgeo.gz").write_bytes(gzip.compress(p.read_bytes()))
    seq = embrun.import_points(folder, tmp_path / "imported", fps=FPS)
    assert len(seq) == len(sphere)
    assert np.array_equal(by_id(seq[3].position, seq[3]["id"]), sphere[3].position)


def test_particles_that_disappear_end_and_new_ones_get_new_ids(sphere, tmp_path):
    """From frame 4 on, ten particles are gone (their ids end); from frame 5 on, a second
    small ball falls beside the first (its particles get new ids, the same in every frame
    they are in); every other particle keeps its id."""
    folder = tmp_path / "ply"
    folder.mkdir()
    n = len(sphere[0])
    extra0 = sphere[0].position[:5] + np.float32(0.3)
    for k, fr in enumerate(sphere):
        pos, ids = fr.position, fr["id"]
        if k >= 4:
            pos, ids = pos[10:], ids[10:]
        if k >= 5:
            pos = np.concatenate([pos, extra0 + (sphere[k].position[:5] - sphere[0].position[:5])])
            ids = np.concatenate([ids, np.arange(n, n + 5)])
        write_ply(folder / f"f_{k}.ply", point_properties({"position": pos}))
        np.save(tmp_path / f"ids_{k}.npy", ids)
    seq = embrun.import_points(folder, tmp_path / "imported", fps=FPS, particle_radius=0.01)
    assert seq.scene["import"]["ids_appeared"] == 5
    for k, fr in enumerate(seq):
        assert np.array_equal(fr["id"], np.load(tmp_path / f"ids_{k}.npy")), k
