"""``make_dataset``: paired low/high-resolution runs of sampled scenes and the
correspondence between each pair, as jobs on Ray; ``load_dataset`` reads one back.

On disk (``DIR``; paths in the index relative to it)::

    dataset.json                    format "embrun-dataset", version 1, the validated spec,
                                    its hash, the seed, one record a sample (name, split,
                                    params, lr, hr, correspondence, status, error, wall_s)
    samples/<name>/lr/              an ordinary Sequence at the LR radius (factor * r)
    samples/<name>/hr/              an ordinary Sequence at the HR radius r
    samples/<name>/lr/correspondence/  the LR frames with target_displacement (from
                                    :func:`embrun.upres.correspond`)

Each sample is one job: its two runs (the wedge's task, side by side) and, after both, the
correspondence task. Resumable like the wedge: finished samples are kept, part-made ones
continue (a killed run from its checkpoint, the correspondence from its last frame); a
failed sample is recorded with its error and the others go on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from embrun.batch.dataset_spec import DatasetSpec, draw_params, held_out_names, read_spec, sample_names
from embrun.batch.index import has_content, scene_hash
from embrun.batch.pair_task import correspondence_complete, pair_sample
from embrun.batch.ray_jobs import Job, JobResult, Progress, check_counts, default_workers, import_ray, remote, run_jobs
from embrun.batch.samples import override_text
from embrun.batch.task import is_complete, run_sample
from embrun.errors import OutputExistsError, SceneError, SequenceError
from embrun.io.atomic import write_json_atomic
from embrun.io.job_index import (
    DONE,
    FAILED,
    FORMAT,
    INDEX,
    PENDING,
    VERSION,
    Dataset,
    DatasetSample,
    load_dataset,
    read_index,
)
from embrun.io.lock import run_lock
from embrun.scene import Scene, apply_overrides, read_scene_dict, resolve_mesh_paths, scene_from_dict

#: the statuses of the index; a sample running or interrupted is written "pending"


@dataclass(frozen=True)
class PlannedSample:
    """One sample: its name, split, drawn parameters and the two validated scenes."""

    index: int
    name: str
    split: str
    params: dict[str, Any]
    scene_file: Path
    lr: Scene
    hr: Scene

    def folder(self, which: str) -> str:
        return f"samples/{self.name}/{which}"


def plan_samples(spec: DatasetSpec, base: Path, source: str) -> list[PlannedSample]:
    """Every sample with its LR and HR scenes, validated (schema and geometry) before any
    run starts: SceneError naming the spec, the sample and its values when one is refused."""
    scene_files = [(base / e.path) for e in spec.scenes]
    raw = {}
    for k, f in enumerate(scene_files):
        try:
            raw[k] = read_scene_dict(f)
        except SceneError as e:
            raise SceneError(f"{source}: scenes.{k}.path: {e.problem}") from None
    test = held_out_names(spec)
    timing = [override_text(f"output.{k}", v) for k, v in (("end_time", spec.end_time), ("fps", spec.fps))
              if v is not None]
    r = spec.resolution
    planned = []
    for i, name in enumerate(sample_names(spec.samples)):
        k, params = draw_params(spec, i)
        sets = [override_text(key, v) for key, v in params.items()] + timing
        scenes = []
        for radius in (r.lr_radius, r.radius):
            what = f"{source}: sample {name} ({scene_files[k].name} with {' '.join([*sets, f'{r.key}={radius}'])})"
            try:
                d = apply_overrides(raw[k], [*sets, override_text(r.key, radius)])
                resolve_mesh_paths(d, scene_files[k].parent)
                scenes.append(scene_from_dict(d, source=what))
            except SceneError as e:
                problem = e.problem if e.problem.startswith(what) else f"{what}: {e.problem}"
                raise SceneError(problem) from None
        split = "test" if name in test else "train"
        planned.append(PlannedSample(i, name, split, params, scene_files[k].resolve(), *scenes))
    return planned


def new_record(s: PlannedSample) -> dict[str, Any]:
    return {"name": s.name, "split": s.split, "params": s.params, "scene": str(s.scene_file),
            "lr": s.folder("lr"), "hr": s.folder("hr"), "correspondence": f"{s.folder('lr')}/correspondence",
            "lr_scene_hash": scene_hash(s.lr), "hr_scene_hash": scene_hash(s.hr),
            "status": PENDING, "error": None, "wall_s": None}


def _plan_key(records: list[dict[str, Any]]) -> list[tuple]:
    return [(r.get("name"), json.dumps(r.get("params"), sort_keys=True), r.get("lr_scene_hash"),
             r.get("hr_scene_hash")) for r in records]


def write_index(out: Path, spec: DatasetSpec, records: list[dict[str, Any]]) -> None:
    def shown(r: dict[str, Any]) -> dict[str, Any]:
        return r if r["status"] in (DONE, FAILED, PENDING) else {**r, "status": PENDING}

    rows = [shown(r) for r in records]
    write_json_atomic(out / INDEX, {"format": FORMAT, "version": VERSION, "spec": spec.model_dump(mode="json"),
                                    "spec_hash": spec.hash(), "seed": spec.seed,
                                    "done": sum(r["status"] == DONE for r in rows),
                                    "failed": sum(r["status"] == FAILED for r in rows), "samples": rows})


#: what ``make_dataset`` did: every sample's record, and which ran in this call
DatasetResult = JobResult


def _spec_and_base(spec: str | Path | DatasetSpec) -> tuple[DatasetSpec, Path, str]:
    if isinstance(spec, DatasetSpec):
        return spec, Path.cwd(), f"dataset spec '{spec.name}'"
    p = Path(spec)
    return read_spec(p), p.parent, f"dataset spec '{p}'"


def _is_done(out: Path, s: PlannedSample) -> bool:
    lr, hr = out / s.folder("lr"), out / s.folder("hr")
    return is_complete(lr, s.lr) and is_complete(hr, s.hr) and correspondence_complete(lr, hr)


def make_dataset(
    spec: str | Path | DatasetSpec,
    out: str | Path,
    address: str | None = None,
    workers: int | None = None,
    cpus_per_run: int = 1,
    resume: bool = False,
    device: str = "cpu",
    progress: Progress | None = None,
) -> DatasetResult:
    """Make the paired dataset of ``spec`` (a SPEC file, see :mod:`embrun.batch.dataset_spec`,
    or a validated spec whose scene paths are relative to the working folder) in ``out``
    (module notes for the layout).

    Every sample's two scenes are validated before anything starts (SceneError naming the
    field; nothing written). With ``resume`` done samples are kept and the others continue;
    without it ``out`` must be empty. A failed sample is recorded with its error and the
    others go on (the result's ``failed``). ``workers`` runs at once, each of ``cpus_per_run``
    threads (default: the cores / ``cpus_per_run`` on a local Ray; a cluster: all)."""
    check_counts(workers, cpus_per_run)
    spec, base, source = _spec_and_base(spec)
    planned = plan_samples(spec, base, source)
    out = Path(out)
    records = [new_record(s) for s in planned]
    if has_content(out):
        if not resume:
            raise OutputExistsError(f"output '{out}' already exists and is not empty",
                                    switches={"resume": "continue it"})
        stored = read_index(out / INDEX, FORMAT, "dataset", VERSION)
        if stored.get("spec_hash") != spec.hash() or _plan_key(stored["samples"]) != _plan_key(records):
            raise SequenceError(f"'{out / INDEX}' holds another dataset (other spec or scenes); "
                                "give another output folder", param="resume")
        for new, old in zip(records, stored["samples"], strict=True):
            new["wall_s"] = old.get("wall_s")
    ray = import_ray()
    workers = default_workers(workers, address, cpus_per_run)

    with run_lock(out, "embrun dataset"):
        result = DatasetResult(out, records)
        todo = []
        for s, r in zip(planned, records, strict=True):
            if _is_done(out, s):
                r.update(status=DONE, error=None)
                result.skipped.append(s.name)
            else:
                r.update(status=PENDING, error=None, wall_s=None)
                todo.append(s)

        def changed() -> None:
            write_index(out, spec, records)
            if progress is not None:
                progress(records)

        changed()
        if todo:
            run = remote(ray, run_sample, cpus_per_run)
            pair = remote(ray, pair_sample, cpus_per_run)

            def job(s: PlannedSample) -> Job:
                def submit() -> list[Any]:
                    refs, results = [], {}
                    for which, scene in (("lr", s.lr), ("hr", s.hr)):
                        path = out / s.folder(which)
                        if is_complete(path, scene):
                            results[which] = {"status": "ok", "wall_time": None, "error": None}
                        else:
                            results[which] = run.remote(scene.model_dump(mode="json"), str(path), cpus_per_run,
                                                        device)
                            refs.append(results[which])
                    c = spec.correspondence
                    refs.append(pair.remote(results["lr"], results["hr"], str(out / s.folder("lr")),
                                            str(out / s.folder("hr")), c.cells, c.align, cpus_per_run,
                                            c.projection_steps))
                    return refs

                return Job(s.index, submit)

            run_jobs(ray, [job(s) for s in todo], records, address, workers, cpus_per_run,
                     lambda: write_index(out, spec, records), changed)
            result.ran = [s.name for s in todo]
        return result




__all__ = ["Dataset", "DatasetResult", "DatasetSample", "load_dataset", "make_dataset"]
