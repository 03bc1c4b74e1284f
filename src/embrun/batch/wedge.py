"""``wedge``: many ordinary runs of one scene, a few values varied, as tasks on Ray.

Ray (the ``batch`` extra) is imported only here, when a wedge runs. Without an address a
local Ray of ``workers * cpus_per_run`` CPUs is started for the job and shut down after
it; an address (``auto``, ``ray://host:10001``) submits to a running cluster. A Ray
already initialised in this process is used as it is.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from embrun.batch.index import CONTACT_SHEET, check_same_plan, new_record, read_index, write_index
from embrun.batch.samples import Sample, build_samples, parse_vary, short_labels, value_text
from embrun.batch.task import is_complete, run_sample
from embrun.errors import DeviceError, MissingExtraError, OutputExistsError
from embrun.io.lock import LOCK_FILE, run_lock
from embrun.io.sequence import Sequence as RunSequence

#: called with every sample's record at the start and after each sample ends
Progress = Callable[[list[dict[str, Any]]], None]


@dataclass
class WedgeResult:
    """What a wedge did: every sample's record, and which samples ran in this call."""

    out: Path
    records: list[dict[str, Any]]
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    contact_sheet: Path | None = None

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r["status"] == "failed"]


def import_ray():
    """The ray module; MissingExtraError naming the extra when it is not installed."""
    # workers run this process's Python: Ray's `uv run` hook would instead package the working
    # folder and build an environment for every worker
    os.environ.setdefault("RAY_ENABLE_UV_RUN_RUNTIME_ENV", "0")
    try:
        import ray
    except ImportError:
        raise MissingExtraError("a wedge runs on Ray, which is not installed: install embrun's 'batch' extra "
                                "(pip install 'embrun[batch]', or uv sync --extra batch)") from None
    return ray


def _check_counts(workers: int | None, cpus_per_run: int) -> None:
    if cpus_per_run < 1:
        raise DeviceError(f"give 1 or more CPU threads per run, got {cpus_per_run}", param="cpus_per_run")
    if workers is not None and workers < 1:
        raise DeviceError(f"give 1 or more workers, got {workers}", param="workers")


def _has_content(out: Path) -> bool:
    return out.is_dir() and any(p.name != LOCK_FILE for p in out.iterdir())


def _contact_sheet(out: Path, samples: list[Sample], records: list[dict[str, Any]]) -> Path:
    from embrun.render.contact_sheet import contact_sheet

    tiles = []
    labels = short_labels(list(samples[0].parameters))
    for s, r in zip(samples, records, strict=True):
        label = " ".join(f"{labels[k]}={value_text(v)}" for k, v in s.parameters.items())
        ok = r["status"] == "ok"
        tiles.append((label if ok else f"{label} ({r['status']})", RunSequence(out / s.name) if ok else None))
    return contact_sheet(tiles, out / CONTACT_SHEET)


def wedge(
    scene: str | Path,
    vary: Mapping[str, Sequence[Any]] | Sequence[str],
    out_dir: str | Path,
    zip_values: bool = False,
    address: str | None = None,
    workers: int | None = None,
    cpus_per_run: int = 1,
    resume: bool = False,
    device: str = "cpu",
    progress: Progress | None = None,
) -> WedgeResult:
    """Run the scene file ``scene`` once for each combination of the ``vary`` values
    (``{"material.viscosity": [0.001, 0.01]}`` or ``["material.viscosity=0.001,0.01"]``),
    the cartesian product or (``zip_values``) the i-th values together, each sample into
    ``out_dir/<name>_<key>=<value>...`` as an ordinary run, with ``wedge.json``,
    ``wedge.csv`` and ``contact_sheet.png`` beside them.

    Every sample's scene is validated before anything starts (SceneError naming the key or
    value; nothing written). With ``resume`` finished samples are kept, part-run ones
    continue from their checkpoints and the others run; without it ``out_dir`` must be
    empty. A sample that fails is recorded with its error and the others go on; the
    result's ``failed`` lists them. ``workers`` samples run at once (default: the cores /
    ``cpus_per_run`` on a local Ray; every sample may on a cluster).
    """
    vary = parse_vary(vary) if not isinstance(vary, Mapping) else {k: list(v) for k, v in vary.items()}
    _check_counts(workers, cpus_per_run)
    samples = build_samples(scene, vary, zip_values)
    out = Path(out_dir)
    records = [new_record(s) for s in samples]
    if _has_content(out):
        if not resume:
            raise OutputExistsError(f"output '{out}' already exists and is not empty",
                                    switches={"resume": "continue it"})
        stored = read_index(out)
        check_same_plan(stored, records, out)
        records = [{**new, **{k: old[k] for k in ("wall_time", "resumed_from_frame")}}
                   for new, old in zip(records, stored["samples"], strict=True)]
    ray = import_ray()
    if workers is None and address is None:
        workers = max(1, (os.cpu_count() or 1) // cpus_per_run)

    with run_lock(out, "embrun wedge"):
        result = WedgeResult(out, records)
        todo = []
        for s, r in zip(samples, records, strict=True):
            if is_complete(out / s.name, s.scene):
                r.update(status="ok", error=None)
                result.skipped.append(s.name)
            else:
                r.update(status="pending", wall_time=None, error=None)
                todo.append(s)
        write_index(out, str(scene), vary, zip_values, records)
        if progress is not None:
            progress(records)
        if todo:

            def save() -> None:
                write_index(out, str(scene), vary, zip_values, records)

            def changed() -> None:
                save()
                if progress is not None:
                    progress(records)

            _run_on_ray(ray, todo, records, out, address, workers, cpus_per_run, device, save, changed)
            result.ran = [s.name for s in todo]
        result.contact_sheet = _contact_sheet(out, samples, records)
        return result


#: how long an interrupted wedge waits for its cancelled tasks' workers to end
_CANCEL_WAIT_S = 60.0


def _run_on_ray(ray, todo: list[Sample], records: list[dict[str, Any]], out: Path, address: str | None,
                workers: int | None, cpus_per_run: int, device: str, save: Callable[[], None],
                changed: Callable[[], None]) -> None:
    """Run the samples ``todo`` as Ray tasks, at most ``workers`` at once, updating their
    records as each ends; on an interruption the running ones are cancelled (their folders
    resume later) and marked so."""
    started = not ray.is_initialized()
    if started:
        if address is None:
            ray.init(num_cpus=workers * cpus_per_run, include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False)
    task = ray.remote(run_sample).options(num_cpus=cpus_per_run, max_retries=0)
    limit = workers or len(todo)
    queue = list(todo)
    running: dict[Any, Sample] = {}
    try:
        while queue or running:
            while queue and len(running) < limit:
                s = queue.pop(0)
                running[task.remote(s.scene.model_dump(mode="json"), str(out / s.name), cpus_per_run, device)] = s
                records[s.index]["status"] = "running"
            changed()
            (ref,), _ = ray.wait(list(running), num_returns=1)
            s = running.pop(ref)
            try:
                records[s.index].update(ray.get(ref))
            except ray.exceptions.RayError as e:  # the worker died (out of memory, killed)
                records[s.index].update(status="failed", error=f"{type(e).__name__}: {e}")
    except BaseException:
        for ref, s in running.items():
            ray.cancel(ref, force=True)
            records[s.index]["status"] = "interrupted"
        # until the killed workers are gone their run locks hold the folders: wait for them
        if running:
            ray.wait(list(running), num_returns=len(running), timeout=_CANCEL_WAIT_S)
        save()
        raise
    finally:
        if started:
            ray.shutdown()
    changed()
