"""The index of a wedge: ``wedge.json`` (the plan and every sample's record) and
``wedge.csv`` (one row a sample: name, parameters, status, wall time, error)."""

from __future__ import annotations

import csv
import hashlib
import io
import json
from pathlib import Path
from typing import Any

from embrun.batch.samples import Sample
from embrun.errors import SequenceError
from embrun.io.atomic import atomic_path, write_json_atomic
from embrun.io.lock import LOCK_FILE
from embrun.scene import Scene

INDEX_JSON = "wedge.json"
INDEX_CSV = "wedge.csv"
CONTACT_SHEET = "contact_sheet.png"
FORMAT = "embrun-wedge/1"


def scene_hash(scene: Scene) -> str:
    """A hash of a whole scene: a resumed job must run the scenes it started."""
    text = json.dumps(scene.model_dump(mode="json"), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def has_content(out: Path) -> bool:
    """Whether ``out`` holds anything but a run lock (a job there needs resume)."""
    return out.is_dir() and any(p.name != LOCK_FILE for p in out.iterdir())


def new_record(sample: Sample) -> dict[str, Any]:
    return {"sample": sample.name, "index": sample.index, "parameters": sample.parameters,
            "scene_hash": scene_hash(sample.scene), "status": "pending", "wall_time": None, "error": None,
            "resumed_from_frame": None}


def check_same_plan(stored: dict[str, Any], records: list[dict[str, Any]], out: Path) -> None:
    """SequenceError unless the stored index plans the same samples with the same scenes."""
    def plan(rs: list[dict[str, Any]]) -> list[tuple]:
        return [(r.get("sample"), json.dumps(r.get("parameters"), sort_keys=True), r.get("scene_hash")) for r in rs]

    if plan(stored["samples"]) != plan(records):
        raise SequenceError(f"'{out / INDEX_JSON}' holds another wedge (other scene, keys or values); "
                            "give another output folder", param="resume")


def write_index(out: Path, scene: str, vary: dict[str, list[Any]], zip_values: bool,
                records: list[dict[str, Any]]) -> None:
    """Write wedge.json and wedge.csv (each atomically)."""
    failed = sum(r["status"] == "failed" for r in records)
    ok = sum(r["status"] == "ok" for r in records)
    write_json_atomic(out / INDEX_JSON, {"format": FORMAT, "scene": scene, "vary": vary, "zip": zip_values,
                                         "ok": ok, "failed": failed, "samples": records})
    keys = list(vary)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["sample", *keys, "status", "wall_time", "error"])
    for r in records:
        values = [v if isinstance(v, str) else json.dumps(v) for v in (r["parameters"][k] for k in keys)]
        wall = "" if r["wall_time"] is None else f"{r['wall_time']:.3f}"
        w.writerow([r["sample"], *values, r["status"], wall, r["error"] or ""])
    with atomic_path(out / INDEX_CSV) as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8")
