"""The post-process base: a Sequence in, frame by frame, to a new Sequence or a folder of files.

A post-process is a subclass with a ``name``, a parameters dataclass (``params_type``, with
an optional ``check()`` that raises :class:`~embrun.errors.SceneError` naming the field) and
``process_frame(frame, seq)``. The runner, :meth:`PostProcess.run`, does the rest:

- it writes to ``INPUT/<name>`` unless told another folder, and claims every output there
  with :mod:`embrun.io.owned_outputs` before writing (files embrun did not write are never
  replaced; the manifest also tells ``embrun run --force`` the folder is the run's to clear);
- with ``resume`` it skips frames whose outputs are complete and refuses to go on with
  other parameters (:class:`SequenceError` naming them);
- it records the parameters: in the new Sequence's ``derived_from``, or in ``<name>.json``;
- it calls ``progress(done, total, frame_index)`` after each frame and never prints.

A post-process that carries state from frame to frame (``stateful = True``: splash
upsampling) gets its frames in order, all of them from the first, after one call of
``prepare(seq)`` (which checks the input and starts the state); it refuses a selection of
frames, since its state at a later frame depends on every frame before. It can resume when
it writes a Sequence and defines ``checkpoint()`` (its state after a frame, as arrays) and
``restore(state)``: the runner then writes ``checkpoints/state_NNNNN.npz`` after each frame,
and ``resume`` restores the latest checkpoint among the complete frames from the first one
in a row and goes on from the frame after it, as an uninterrupted run would (frames after
it are written again). Without those methods it refuses ``resume``.

:class:`SequencePostProcess` returns a :class:`Frame` per frame and writes a new Sequence
(:class:`~embrun.io.sequence_writer.SequenceWriter`); :class:`FilePostProcess` returns
anything and writes it to the files ``frame_files`` names (surface meshes, images).
"""

from __future__ import annotations

import hashlib
import json
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from embrun.errors import SequenceError
from embrun.io.atomic import write_json_atomic
from embrun.io.owned_outputs import claim_outputs, stamp_outputs
from embrun.io.sequence import (
    CHECKPOINTS_DIR,
    FRAMES_DIR,
    META_FILE,
    Frame,
    Sequence,
    checkpoint_name,
    frame_name,
    is_sequence,
)
from embrun.io.sequence_writer import Derivation, SequenceMeta, SequenceWriter, params_difference

#: ``progress(done, total, frame_index)``, called after each frame
Progress = Callable[[int, int, int], None]
#: the key of a checkpoint that holds the index of the frame it follows
CHECKPOINT_FRAME = "post_frame"
_MADE_BY = "post_made_by"


class PostProcess(ABC):
    """One post-process with its parameters; ``run`` maps a Sequence's frames to outputs."""

    #: names the default output folder (``INPUT/<name>``) and the record of the parameters
    name: ClassVar[str]
    #: a dataclass of the parameters; its ``check()``, when defined, refuses bad values
    params_type: ClassVar[type]
    #: whether frame i's outputs depend on the frames before it (see the module's notes)
    stateful: ClassVar[bool] = False

    def __init__(self, params: Any = None) -> None:
        self.params = self.params_type() if params is None else params
        check = getattr(self.params, "check", None)
        if check is not None:
            check()

    def params_json(self) -> dict[str, Any]:
        return asdict(self.params)

    @abstractmethod
    def process_frame(self, frame: Frame, seq: Sequence) -> Any:
        """The outputs of one frame of ``seq``."""

    def prepare(self, seq: Sequence) -> None:
        """Check ``seq`` and start the state before the first frame (default: nothing)."""
        return None

    def checkpoint(self) -> dict[str, np.ndarray] | None:
        """A stateful post-process's state after the frame just processed, as arrays, for
        ``resume`` (default None: it cannot resume)."""
        return None

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Take back a :meth:`checkpoint` (after :meth:`prepare`)."""
        raise NotImplementedError

    @property
    def resumable(self) -> bool:
        return type(self).checkpoint is not PostProcess.checkpoint

    @abstractmethod
    def _target(self, seq: Sequence, folder: Path, resume: bool) -> _Target: ...

    def _refuse_partial(self, seq: Sequence, frames: list[int], resume: bool) -> None:
        """A stateful post-process runs over every frame from the first, without resuming."""
        if resume and not self.resumable:
            raise SequenceError(f"{self.name} carries state from frame to frame and cannot resume; "
                                "run it again over all frames", param="resume")
        if frames != list(range(len(seq))):
            raise SequenceError(f"{self.name} carries state from frame to frame: it runs over all "
                                f"{len(seq)} frames of '{seq.path}', not a selection", param="frames")

    def run(self, seq: Sequence, output: str | Path | None = None, frames: list[int] | None = None,
            resume: bool = False, progress: Progress | None = None) -> list[int]:
        """Process ``frames`` (default all) of ``seq`` into ``output`` (default ``INPUT/<name>``);
        return the frames processed now. A missing or corrupt input frame raises
        :class:`SequenceError`; the outputs of the frames before it stay."""
        if len(seq) == 0:
            raise SequenceError(f"'{seq.path}' has no frames for {self.name}")
        frames = list(range(len(seq))) if frames is None else list(frames)
        outside = [i for i in frames if not 0 <= i < len(seq)]
        if outside:
            raise SequenceError(f"frame {outside[0]} is not in '{seq.path}' (it has {len(seq)} frames)")
        if self.stateful:
            self._refuse_partial(seq, frames, resume)
        self.prepare(seq)
        folder = Path(output) if output is not None else seq.path / self.name
        target = self._target(seq, folder, resume)
        saves = self.stateful and self.resumable
        if saves:
            todo = frames[self._restart(target, len(seq)) if resume else 0:]
        else:
            todo = [i for i in frames if not (resume and target.complete(i))]
        claim_outputs(folder, target.records() + [p for i in todo for p in target.files(i, saves)])
        target.start()
        try:
            for k, i in enumerate(todo):
                target.write(i, self.process_frame(seq[i], seq))
                if saves:
                    target.write_state(i, {**(self.checkpoint() or {}), CHECKPOINT_FRAME: np.int64(i)})
                if progress is not None:
                    progress(k + 1, len(todo), i)
        finally:
            target.close()
        return todo

    def _restart(self, target: _Target, n: int) -> int:
        """Restore the latest usable checkpoint of ``target`` and return the frame after it
        (0: none, start from the first frame)."""
        done = 0
        while done < n and target.complete(done):
            done += 1
        for i in reversed(range(done)):
            state = target.read_state(i)
            if state is not None and int(np.asarray(state.get(CHECKPOINT_FRAME, -1))) == i:
                self.restore(state)
                return i + 1
        return 0


class _Target(ABC):
    """Where a post-process's outputs go: which files, which are complete, how to write them."""

    @abstractmethod
    def complete(self, index: int) -> bool: ...

    @abstractmethod
    def records(self) -> list[Path]:
        """The files that record what made the outputs (metadata, parameters)."""

    @abstractmethod
    def files(self, index: int, state: bool = False) -> list[Path]:
        """Frame ``index``'s outputs (and with ``state`` its checkpoint)."""

    def write_state(self, index: int, state: dict[str, np.ndarray]) -> None:
        raise SequenceError("only a post-process that writes a Sequence can checkpoint its state")

    def read_state(self, index: int) -> dict[str, np.ndarray] | None:
        """The checkpoint after frame ``index``; None where it is missing or unreadable."""
        return None

    @abstractmethod
    def start(self) -> None:
        """Write the records (once the outputs are claimed)."""

    @abstractmethod
    def write(self, index: int, result: Any) -> None: ...

    @abstractmethod
    def close(self) -> None:
        """Stamp what was written in the outputs manifest (``--force`` then keeps it if
        someone changes it)."""


class SequencePostProcess(PostProcess):
    """Frames in, frames out: the outputs form a new Sequence derived from the input."""

    @abstractmethod
    def process_frame(self, frame: Frame, seq: Sequence) -> Frame: ...

    def output_meta(self, meta: SequenceMeta) -> SequenceMeta:
        """The new Sequence's metadata (default: the input's, with ``derived_from``); override
        when the post-process changes e.g. the particle radius or the attributes."""
        return meta

    def _target(self, seq: Sequence, folder: Path, resume: bool) -> _Target:
        derivation = Derivation.of(seq, self.name, self.params_json())
        return _SequenceTarget(folder, self.output_meta(SequenceMeta.of(seq).derived(derivation)), resume)


class _SequenceTarget(_Target):
    def __init__(self, folder: Path, meta: SequenceMeta, resume: bool) -> None:
        self.folder, self.meta = folder, meta
        # in every checkpoint: what made it (a checkpoint an earlier run with other parameters
        # left in the folder is not taken back)
        made = meta.derived_from.to_json() if meta.derived_from is not None else {}
        self.made_by = hashlib.sha256(json.dumps(made, sort_keys=True, default=str).encode()).hexdigest()
        # refuses an output made from another input or with other parameters
        self.writer = SequenceWriter.resume(folder, meta) if resume and is_sequence(folder) else None

    def complete(self, index: int) -> bool:
        return self.writer is not None and self.writer.frame_complete(index)

    def records(self) -> list[Path]:
        return [self.folder / META_FILE]

    def files(self, index: int, state: bool = False) -> list[Path]:
        return [self.folder / FRAMES_DIR / frame_name(index),
                *([self.folder / CHECKPOINTS_DIR / checkpoint_name(index)] if state else [])]

    def write_state(self, index: int, state: dict[str, np.ndarray]) -> None:
        assert self.writer is not None
        self.writer.write_checkpoint(index, {**state, _MADE_BY: np.str_(self.made_by)})

    def read_state(self, index: int) -> dict[str, np.ndarray] | None:
        if self.writer is None:
            return None
        try:
            state = self.writer.sequence().read_checkpoint(index)
        except (SequenceError, OSError):
            return None
        return state if str(state.pop(_MADE_BY, "")) == self.made_by else None

    def start(self) -> None:
        if self.writer is None:
            self.writer = SequenceWriter.create(self.folder, self.meta)

    def write(self, index: int, result: Frame) -> None:
        assert self.writer is not None
        self.writer.write_frame(replace(result, index=index))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


class FilePostProcess(PostProcess):
    """Frames in, files out (meshes, images); the parameters go to ``<folder>/<name>.json``."""

    @abstractmethod
    def frame_files(self, folder: Path, index: int) -> list[Path]:
        """The files that frame ``index``'s outputs are written to."""

    @abstractmethod
    def write_outputs(self, result: Any, files: list[Path]) -> None:
        """Write one frame's ``process_frame`` result to its ``frame_files`` (atomically)."""

    def frame_done(self, folder: Path, index: int) -> bool:
        """Whether frame ``index``'s outputs are complete (default: all its files exist)."""
        return all(p.is_file() for p in self.frame_files(folder, index))

    def _target(self, seq: Sequence, folder: Path, resume: bool) -> _Target:
        return _FileTarget(self, folder, resume)


class _FileTarget(_Target):
    def __init__(self, process: FilePostProcess, folder: Path, resume: bool) -> None:
        self.process, self.folder = process, folder
        self.params_path = folder / f"{process.name}.json"
        self.params = process.params_json()
        self.written: list[Path] = []
        if resume and self.params_path.is_file():
            try:
                before = json.loads(self.params_path.read_text(encoding="utf-8"))
            except (json.JSONDecodeError, UnicodeDecodeError) as e:
                raise SequenceError(f"'{self.params_path}' is corrupt: {e}") from None
            if not isinstance(before, dict):
                raise SequenceError(f"'{self.params_path}' is corrupt: it holds no parameters (an object)")
            why = params_difference(before, self.params)
            if why is not None:
                raise SequenceError(f"cannot resume '{folder}': {why}; give the same parameters "
                                    "or start again without resuming")

    def complete(self, index: int) -> bool:
        return self.process.frame_done(self.folder, index)

    def records(self) -> list[Path]:
        return [self.params_path]

    def files(self, index: int, state: bool = False) -> list[Path]:
        return self.process.frame_files(self.folder, index)

    def start(self) -> None:
        write_json_atomic(self.params_path, self.params)
        self.written.append(self.params_path)

    def write(self, index: int, result: Any) -> None:
        files = self.process.frame_files(self.folder, index)
        self.process.write_outputs(result, files)
        self.written += files

    def close(self) -> None:
        stamp_outputs(self.folder, self.written)
