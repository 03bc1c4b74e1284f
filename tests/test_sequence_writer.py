"""The Sequence writer's contracts: metadata written once with every field (and
``derived_from``), frames that read back as written, atomic frames, complete-frame scan,
and resume refusing an output derived another way."""

from __future__ import annotations

import json

import numpy as np
import pytest
from synthetic_sequences import falling_sphere
from test_driver import ballistic, small_scene  # noqa: F401  (the stand-in solver fixture)

from embrun import simulation
from embrun.io import sequence_writer
from embrun.io.sequence import META_FILE, Frame, SequenceError, read_sequence
from embrun.io.sequence_writer import Derivation, SequenceMeta, SequenceWriter, meta_identity

#: the keys of sequence.json, in order, as embrun has always written them for a run, and the
#: settings record added at the end (resume checks it)
RUN_KEYS = ["format", "version", "embrun_version", "solver", "fps", "particle_radius", "domain",
            "up_axis", "attributes", "device", "created", "scene", "settings"]


def meta(**changes) -> SequenceMeta:
    m = SequenceMeta(solver="synthetic", fps=24.0, particle_radius=0.01,
                     domain={"min": [0.0, 0.0, 0.0], "max": [1.0, 2.0, 1.0]}, up_axis="y",
                     attributes=["position", "velocity"], scene={"name": "s"}, device="cpu")
    for k, v in changes.items():
        setattr(m, k, v)
    return m


def frame(i: int, n: int = 5) -> Frame:
    rng = np.random.default_rng(i)
    return Frame(index=i, time=i / 24.0, step=3 * i, kinetic_energy=0.5 * i,
                 attributes={"position": rng.random((n, 3), dtype=np.float32),
                             "velocity": rng.random((n, 3), dtype=np.float32)},
                 steps={"dt": np.full(3, 1 / 72.0)})


def test_metadata_written_once_with_every_field_and_derived_from(tmp_path, monkeypatch):
    """sequence.json is written once (not per frame or checkpoint) and holds every field;
    the reader gives them back, derived_from included."""
    src = falling_sphere(tmp_path / "in", frames=1)
    writes = []
    real = sequence_writer.write_json_atomic
    monkeypatch.setattr(sequence_writer, "write_json_atomic", lambda p, d: (writes.append(p), real(p, d)))
    d = Derivation.of(src, "scale_velocity", {"factor": 2.0})
    w = SequenceWriter.create(tmp_path / "out", meta(derived_from=d))
    for i in range(3):
        w.write_frame(frame(i))
    w.write_checkpoint(0, {"x": np.zeros(3)})
    assert writes == [tmp_path / "out" / META_FILE]
    stored = json.loads((tmp_path / "out" / META_FILE).read_text())
    assert list(stored) == [*RUN_KEYS, "derived_from"]
    assert stored["format"] == "embrun-sequence" and stored["version"] == 1 and stored["created"]
    assert stored["derived_from"] == {"path": str(src.path), "identity": meta_identity(src.meta),
                                      "process": "scale_velocity", "params": {"factor": 2.0}}
    seq = read_sequence(tmp_path / "out")
    assert (seq.fps, seq.particle_radius, seq.solver, seq.meta["up_axis"]) == (24.0, 0.01, "synthetic", "y")
    assert seq.bounds[1].tolist() == [1.0, 2.0, 1.0] and seq.derived_from == stored["derived_from"]
    assert len(seq) == 3 and seq.checkpoint_indices() == [0]


def test_a_run_writes_the_same_metadata_fields_as_before(tmp_path, ballistic):  # noqa: F811
    """The driver's sequence.json keeps its keys and their order (readers stay compatible)."""
    simulation.simulate(small_scene(end_time=0.1), tmp_path / "run", device="cpu")
    stored = json.loads((tmp_path / "run" / META_FILE).read_text())
    assert list(stored) == RUN_KEYS
    assert stored["solver"] == "dfsph" and stored["device"] == "cpu" and stored["fps"] == 20


def test_frames_read_back_as_written(tmp_path):
    """Every array, the time, step and kinetic energy of a frame come back bitwise."""
    w = SequenceWriter.create(tmp_path / "s", meta())
    f = frame(2)
    w.write_frame(f)
    got = read_sequence(tmp_path / "s")[2]
    assert (got.time, got.step, got.kinetic_energy) == (f.time, f.step, f.kinetic_energy)
    for k in f.attributes:
        assert got[k].dtype == f[k].dtype and np.array_equal(got[k], f[k])
    assert np.array_equal(got.steps["dt"], f.steps["dt"])


def test_a_frame_that_failed_mid_write_never_appears(tmp_path, monkeypatch):
    """A write that dies half way (here: numpy raising after some bytes) leaves neither the
    frame nor a temporary file; the frames before it stay complete."""
    w = SequenceWriter.create(tmp_path / "s", meta())
    w.write_frame(frame(0))

    def dies(f, **arrays):
        f.write(b"PK\x03\x04 half a frame")
        raise OSError("disk full")

    monkeypatch.setattr(sequence_writer.np, "savez", dies)
    with pytest.raises(OSError, match="disk full"):
        w.write_frame(frame(1))
    assert not w.frame_path(1).exists()
    assert not list((tmp_path / "s").rglob(".tmp-*"))
    assert w.complete_frames() == [0] and len(read_sequence(tmp_path / "s")) == 1


def test_complete_frames_leave_out_damaged_files(tmp_path):
    """A frame file that is not a whole archive with time and positions is not complete."""
    w = SequenceWriter.create(tmp_path / "s", meta())
    for i in range(3):
        w.write_frame(frame(i))
    data = w.frame_path(1).read_bytes()
    w.frame_path(1).write_bytes(data[: len(data) // 2])
    assert w.complete_frames() == [0, 2]


def test_resume_refuses_an_output_derived_another_way(tmp_path):
    """Resuming checks derived_from: other parameters (named), another post-process, an
    input made again since, or no derivation at all are refused."""
    src = falling_sphere(tmp_path / "in", frames=1)
    made = meta(derived_from=Derivation.of(src, "scale", {"factor": 2.0, "clip": None}))
    SequenceWriter.create(tmp_path / "out", made)
    assert SequenceWriter.resume(tmp_path / "out", made).meta["derived_from"]["params"]["factor"] == 2.0
    with pytest.raises(SequenceError, match=r"factor=2\.0, not factor=3\.0") as e:
        SequenceWriter.resume(tmp_path / "out", meta(derived_from=Derivation.of(src, "scale", {
            "factor": 3.0, "clip": None})))
    assert "clip" not in str(e.value)
    with pytest.raises(SequenceError, match="made by 'scale', not 'blur'"):
        SequenceWriter.resume(tmp_path / "out", meta(derived_from=Derivation.of(src, "blur", {})))
    again = falling_sphere(tmp_path / "in", frames=1, fps=25.0)  # made again, differently
    with pytest.raises(SequenceError, match="made again"):
        SequenceWriter.resume(tmp_path / "out", meta(derived_from=Derivation.of(again, "scale", {
            "factor": 2.0, "clip": None})))
    with pytest.raises(SequenceError, match="not the output of a post-process"):
        SequenceWriter.resume(src.path, made)


def test_metadata_of_a_sequence_without_a_field_is_refused_naming_it(tmp_path):
    src = falling_sphere(tmp_path / "in", frames=1)
    stored = json.loads((src.path / META_FILE).read_text())
    del stored["particle_radius"]
    (src.path / META_FILE).write_text(json.dumps(stored))
    with pytest.raises(SequenceError, match="particle_radius"):
        SequenceMeta.of(read_sequence(src.path))
