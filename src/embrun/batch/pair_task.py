"""The correspondence of one dataset sample, after its LR and HR runs: what a Ray task
executes (no Ray import here).

A failure (of either run, or of the correspondence) is returned as the sample's error,
never raised, so the other samples go on.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from embrun import launch
from embrun.batch.task import error_text
from embrun.errors import SequenceError
from embrun.io.clear import clear_previous_sequence
from embrun.io.sequence import Sequence, sequence_problem
from embrun.io.sequence_writer import meta_identity
from embrun.upres import correspond
from embrun.upres.correspondence import Correspondence, PairParams
from embrun.upres.level_projection import ProjectionParams


def correspondence_path(lr: Path) -> Path:
    """Where ``correspond`` writes by default: ``LR/correspondence``."""
    return lr / Correspondence.name


def correspondence_complete(lr: Path, hr: Path) -> bool:
    """Whether ``LR/correspondence`` holds every LR frame, paired with this HR run."""
    out = correspondence_path(lr)
    if sequence_problem(out) is not None or sequence_problem(lr) is not None or sequence_problem(hr) is not None:
        return False
    seq = Sequence(out)
    params = (seq.derived_from or {}).get("params") or {}
    return len(seq) == len(Sequence(lr)) and params.get("other_identity") == meta_identity(Sequence(hr).meta)


def pair_sample(lr_result: dict[str, Any], hr_result: dict[str, Any], lr_dir: str, hr_dir: str,
                cells: int, align: bool, cpus: int, projection_steps: int = 3) -> dict[str, Any]:
    """The correspondence of the runs ``lr_dir`` and ``hr_dir`` (their tasks' results first:
    a failed run fails the sample), written to ``LR/correspondence``; the sample's status,
    error and wall times (s) of the two runs and the correspondence."""
    wall = {"lr": lr_result.get("wall_time"), "hr": hr_result.get("wall_time"), "correspondence": None}
    for which, r in (("lr", lr_result), ("hr", hr_result)):
        if r["status"] != "ok":
            return {"status": "failed", "error": f"{which} run: {r['error']}", "wall_s": wall}
    launch.set_cpu_threads(cpus)
    lr, hr = Path(lr_dir), Path(hr_dir)
    t0 = time.perf_counter()
    try:
        if not correspondence_complete(lr, hr):
            out = correspondence_path(lr)
            params = PairParams(cells=cells, align=align, project=ProjectionParams(steps=projection_steps))
            resume = sequence_problem(out) is None
            try:
                correspond(Sequence(lr), Sequence(hr), params=params, resume=resume)
            except SequenceError:
                if not resume:
                    raise
                clear_previous_sequence(out)  # made for another HR run or other parameters
                correspond(Sequence(lr), Sequence(hr), params=params)
        wall["correspondence"] = time.perf_counter() - t0
        return {"status": "done", "error": None, "wall_s": wall}
    except Exception as e:  # a failed sample is recorded, the others go on
        wall["correspondence"] = time.perf_counter() - t0
        return {"status": "failed", "error": f"correspondence: {error_text(e)}", "wall_s": wall}
