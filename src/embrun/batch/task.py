"""One sample of a wedge as an ordinary run: what a Ray task executes (no Ray import here).

A sample whose folder holds a complete run is done; one holding part of a run (a killed
task) resumes from its last checkpoint; one without a usable checkpoint starts again.
A failure is returned as the sample's error, never raised, so the other samples go on.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

from embrun import launch
from embrun.errors import EmbrunError, SequenceError
from embrun.io.atomic import TEMP_PREFIX
from embrun.io.lock import LOCK_FILE, RunLockedError
from embrun.io.owned_outputs import plan_removal
from embrun.io.sequence import Sequence, sequence_problem
from embrun.scene import Scene, scene_from_dict
from embrun.simulation import simulate


def is_complete(path: Path, scene: Scene) -> bool:
    """Whether ``path`` holds a finished run of ``scene``: a Sequence with its summary and
    every frame the scene's end time asks for (a run made to an earlier end time is not)."""
    if sequence_problem(path) is not None or not (path / "summary.json").is_file():
        return False
    out = scene.output
    return len(Sequence(path)) == int(math.floor(out.end_time * out.fps + 1e-9)) + 1


def error_text(e: BaseException) -> str:
    return f"{type(e).__name__}: {e.render() if isinstance(e, EmbrunError) else e}"


def clear_unstarted(out: Path) -> None:
    """Remove what a run killed before it wrote its metadata left in ``out``: when every file
    there is embrun's bookkeeping (its outputs manifest, the files that lists, temporaries;
    the lock aside), they go with the folders they leave empty, so the run starts afresh.
    Anything else is kept (and ``simulate`` refuses the folder, naming it)."""
    if not out.is_dir() or sequence_problem(out) is None:
        return
    plan = plan_removal(out)
    own = {*plan.remove, *plan.manifests}
    files = [p for p in out.rglob("*") if p.is_file() and p.name != LOCK_FILE]
    if not all(p in own or p.name.startswith(TEMP_PREFIX) for p in files):
        return
    for p in files:
        p.unlink()
    for d in sorted((p for p in out.rglob("*") if p.is_dir()), key=lambda p: len(p.parts), reverse=True):
        if not any(d.iterdir()):
            d.rmdir()


def run_sample(scene: dict[str, Any], out_dir: str, cpus: int, device: str) -> dict[str, Any]:
    """Run (or resume) one sample into ``out_dir`` on ``cpus`` CPU threads; return its
    status, wall time, error and the frame it resumed from."""
    launch.set_cpu_threads(cpus)
    out = Path(out_dir)
    t0 = time.perf_counter()
    resumed = None
    try:
        sc = scene_from_dict(scene, source=out.name, check_geometry=False)  # checked when the wedge was built
        summary = None
        if sequence_problem(out) is None:
            try:
                summary = simulate(sc, out, device=device, resume=True)
            except RunLockedError:
                raise
            except SequenceError:  # no usable checkpoint: the part run is replaced
                summary = None
        if summary is None:
            clear_unstarted(out)
            summary = simulate(sc, out, device=device, force=out.exists())
        resumed = summary.resumed_from_frame
        status, error = "ok", None
    except Exception as e:  # a failed sample is recorded, the others go on
        status, error = "failed", error_text(e)
    return {"status": status, "wall_time": time.perf_counter() - t0, "error": error, "resumed_from_frame": resumed}
