"""The samples of a wedge: the varied values, their product (or zip), each sample's name
and its validated scene.

Every sample's scene is built and validated here, before any run starts, so a wrong key or
value is refused (SceneError naming it) with nothing started and nothing written.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from embrun.errors import SceneError
from embrun.scene import Scene, apply_overrides, parse_value, read_scene_dict, resolve_mesh_paths, scene_from_dict

#: the longest sample folder name; longer ones end in a short hash of the full name
MAX_NAME = 96


@dataclass(frozen=True)
class Sample:
    """One run of a wedge: its folder name, the values it sets, and its scene."""

    index: int
    name: str
    parameters: dict[str, Any]
    scene: Scene


def split_values(text: str) -> list[str]:
    """Split ``v1,v2,...`` at the commas outside brackets and quotes (``[0.1,0.2],[0.3,0.4]``
    is two values)."""
    values, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            values.append(text[start:i])
            start = i + 1
    values.append(text[start:])
    return [v.strip() for v in values]


def parse_vary(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["key=v1,v2", ...]`` into ``{key: [v1, v2]}``; values parse like ``--set`` values
    (JSON when it parses, else a string)."""
    vary: dict[str, list[Any]] = {}
    for item in items:
        key, eq, raw = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise SceneError(f"'{item}': expected key=v1,v2,..., e.g. solver.particle_radius=0.01,0.02",
                             param="vary")
        if key in vary:
            raise SceneError(f"'{key}' is varied twice; give all its values in one key=v1,v2,...", param="vary")
        values = split_values(raw)
        if any(v == "" for v in values):
            raise SceneError(f"'{item}': an empty value", param="vary")
        vary[key] = [parse_value(v) for v in values]
    return vary


def combinations(vary: Mapping[str, Sequence[Any]], zip_values: bool) -> list[dict[str, Any]]:
    """The parameter sets: the cartesian product of the values, or (``zip_values``) the
    i-th value of every key together."""
    if not vary:
        raise SceneError("give at least one key to vary", param="vary")
    for key, values in vary.items():
        if len(values) == 0:
            raise SceneError(f"'{key}' has no values", param="vary")
    keys = list(vary)
    if zip_values:
        sizes = {k: len(v) for k, v in vary.items()}
        if len(set(sizes.values())) > 1:
            raise SceneError("zipped keys need as many values each, got "
                             + ", ".join(f"{k}: {n}" for k, n in sizes.items()), param="zip_values")
        rows = zip(*(vary[k] for k in keys), strict=True)
    else:
        rows = itertools.product(*(vary[k] for k in keys))
    return [dict(zip(keys, row, strict=True)) for row in rows]


def short_labels(keys: Sequence[str]) -> dict[str, str]:
    """Each key's shortest dotted tail that no other varied key ends in (``viscosity`` for
    ``material.viscosity``, ``max.1`` for ``fluids.0.max.1`` beside ``fluids.0.max.0``)."""
    labels = {}
    for key in keys:
        parts = key.split(".")
        for n in range(1, len(parts) + 1):
            tail = ".".join(parts[-n:])
            if parts[-n].isdigit() and n < len(parts):
                continue  # a list index alone says nothing: `max.1`, not `1`
            if not any(o != key and (o == tail or o.endswith("." + tail)) for o in keys):
                break
        labels[key] = tail
    return labels


def _safe(text: str) -> str:
    """Only letters, digits and ``._-+`` stay; runs of anything else become one ``-``."""
    return re.sub(r"[^A-Za-z0-9._+-]+", "-", text).strip("-") or "x"


def value_text(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "-".join(value_text(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    return json.dumps(value) if not isinstance(value, str) else value


def sample_names(base: str, rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Folder names ``<base>_<key>=<value>...``: file-system safe, at most MAX_NAME
    characters, unique (a clash gets the sample's number appended)."""
    labels = short_labels(list(rows[0])) if rows else {}
    names = []
    for row in rows:
        name = "_".join([_safe(base), *(f"{_safe(labels[k])}={_safe(value_text(v))}" for k, v in row.items())])
        if len(name) > MAX_NAME:
            digest = hashlib.sha1(name.encode()).hexdigest()[:8]
            name = name[: MAX_NAME - 9] + "_" + digest
        names.append(name)
    seen: dict[str, int] = {}
    for n in names:
        seen[n] = seen.get(n, 0) + 1
    return [f"{n}_{i}" if seen[n] > 1 else n for i, n in enumerate(names)]


def override_text(key: str, value: Any) -> str:
    """The ``key=value`` override that sets ``value`` (as JSON, so it parses back to it)."""
    return f"{key}={value if isinstance(value, str) else json.dumps(value)}"


def build_samples(scene_path: str | Path, vary: Mapping[str, Sequence[Any]], zip_values: bool = False) -> list[Sample]:
    """Every sample of the wedge with its validated scene; SceneError naming the sample's
    key=value when one does not make a valid scene."""
    p = Path(scene_path)
    data = read_scene_dict(p)
    rows = combinations(vary, zip_values)
    base = str(data.get("name") or p.stem)
    samples = []
    for i, (name, row) in enumerate(zip(sample_names(base, rows), rows, strict=True)):
        sets = [override_text(k, v) for k, v in row.items()]
        what = f"{p} with " + " ".join(sets)
        try:
            d = apply_overrides(data, sets)
            resolve_mesh_paths(d, p.parent)
            sc = scene_from_dict(d, source=what)
        except SceneError as e:
            problem = e.problem if e.problem.startswith(what) else f"{what}: {e.problem}"
            raise SceneError(problem, param="vary") from None
        samples.append(Sample(i, name, dict(row), sc))
    return samples
