"""An output folder for a new Sequence: whether it may be written (force, resume), and clearing an
earlier Sequence out of it for ``force`` (what embrun wrote goes, the rest stays)."""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

from embrun.errors import OutputCollisionError, OutputExistsError, SequenceError
from embrun.io.lock import LOCK_FILE
from embrun.io.owned_outputs import MANIFEST, plan_removal
from embrun.io.sequence import RUN_FILES, sequence_problem


def clear_previous_sequence(out: Path, to_write: Iterable[Path] = ()) -> list[Path]:
    """Remove what embrun wrote into ``out`` (for ``force``) and return what it kept.

    Removed: the files the outputs manifests below ``out`` list (the Sequence's frames,
    checkpoints, metadata and summary; what renders, exports and post-processes of it
    wrote), then the folders that held them if that left them empty. Kept: every other
    file, and the outputs of renders, exports and post-processes whose size or modification
    time changed since embrun wrote them (someone edited them). A file of the Sequence's own
    that is not embrun's or was changed (a frame, checkpoint, the metadata: kept, it would
    be read as part of the new Sequence), or one the new writer writes (``to_write``):
    nothing is removed, OutputCollisionError names it. A run made before embrun kept
    manifests has its own files recognised by their exact names.
    """
    plan = plan_removal(out)
    own_files = [p for sub, pattern in RUN_FILES.items() if (out / sub).is_dir()
                 for p in sorted((out / sub).iterdir()) if re.fullmatch(pattern, p.name) and p.is_file()]
    if not (out / MANIFEST).is_file():
        plan.remove += own_files
    removed = set(plan.remove)
    changed = set(plan.changed)
    # an edited frame, checkpoint or metadata kept would be read as part of the new Sequence
    for p in [*to_write, *(p for p in own_files if p in changed)]:
        if p.exists() and p not in removed:
            why = "was changed since embrun wrote it" if p in changed else "was not written by embrun"
            raise OutputCollisionError(f"'{p}' {why}; move it away, then start again", param="force")
    return [p for p in plan.apply() if p != out / LOCK_FILE]


def check_output(out: Path, force: bool, resume: bool, what: str = "Sequence") -> bool:
    """Whether ``out`` holds something already (its lock file aside). Refused: ``out`` a file;
    ``resume`` of a folder that holds no embrun Sequence; an existing folder without ``force``
    or ``resume``; ``force`` on a folder that is not an embrun Sequence. ``what`` names the
    Sequence in the messages ("run", "Sequence")."""
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"output '{out}' is a file, not a folder")
    exists = out.exists() and any(p.name != LOCK_FILE for p in out.iterdir())
    if resume:
        if (why := sequence_problem(out)) is not None:
            raise SequenceError(f"'{out}' holds no embrun {what} to resume: {why}", param="resume")
    elif exists and not force:
        raise OutputExistsError(f"output '{out}' already exists and is not empty",
                                switches={"force": "replace it", "resume": "continue it"})
    elif exists and (why := sequence_problem(out)) is not None:
        raise OutputExistsError(f"output '{out}' is not an embrun {what} ({why}); only embrun {what}s are replaced",
                                param="force")
    return exists
