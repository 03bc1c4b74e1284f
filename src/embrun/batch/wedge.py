"""``wedge``: many ordinary runs of one scene, a few values varied, as tasks on Ray.

The samples run as jobs of :mod:`embrun.batch.ray_jobs` (local Ray, a cluster by address,
or the Ray already initialised in this process).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from embrun.batch.index import (
    CONTACT_SHEET,
    FORMAT,
    INDEX_JSON,
    check_same_plan,
    has_content,
    new_record,
    write_index,
)
from embrun.batch.ray_jobs import Job, JobResult, Progress, check_counts, default_workers, import_ray, remote, run_jobs
from embrun.batch.samples import Sample, build_samples, parse_vary, short_labels, value_text
from embrun.batch.task import is_complete, run_sample
from embrun.errors import OutputExistsError
from embrun.io.job_index import read_index
from embrun.io.lock import run_lock
from embrun.io.sequence import Sequence as RunSequence


@dataclass
class WedgeResult(JobResult):
    """What a wedge did: every sample's record, which samples ran in this call, the sheet."""

    contact_sheet: Path | None = None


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
    check_counts(workers, cpus_per_run)
    samples = build_samples(scene, vary, zip_values)
    out = Path(out_dir)
    records = [new_record(s) for s in samples]
    if has_content(out):
        if not resume:
            raise OutputExistsError(f"output '{out}' already exists and is not empty",
                                    switches={"resume": "continue it"})
        stored = read_index(out / INDEX_JSON, FORMAT, "wedge")
        check_same_plan(stored, records, out)
        records = [{**new, **{k: old[k] for k in ("wall_time", "resumed_from_frame")}}
                   for new, old in zip(records, stored["samples"], strict=True)]
    ray = import_ray()
    workers = default_workers(workers, address, cpus_per_run)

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

            task = remote(ray, run_sample, cpus_per_run)

            def job(s: Sample) -> Job:
                return Job(s.index, lambda: [task.remote(s.scene.model_dump(mode="json"), str(out / s.name),
                                                         cpus_per_run, device)])

            run_jobs(ray, [job(s) for s in todo], records, address, workers, cpus_per_run, save, changed)
            result.ran = [s.name for s in todo]
        result.contact_sheet = _contact_sheet(out, samples, records)
        return result
