"""Reading the JSON indexes of many-run jobs (wedge.json, dataset.json) and paired datasets.

The readers live here, below both ``batch`` (which writes the indexes) and the learning code
(which reads datasets), so that one reader serves both.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from embrun.errors import SceneError, SequenceError

INDEX = "dataset.json"
FORMAT, VERSION = "embrun-dataset", 1
DONE, FAILED, PENDING = "done", "failed", "pending"


def read_index(path: Path, fmt: str, what: str, version: int | None = None,
               param: str | None = "resume") -> dict[str, Any]:
    """The index at ``path`` of format ``fmt`` (and ``version``, when given) with its list of
    samples; SequenceError naming it as a ``what`` index when it is missing or another."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise SequenceError(f"'{path}' cannot be read as a {what} index: {e}", param=param) from None
    if (not isinstance(data, dict) or data.get("format") != fmt or not isinstance(data.get("samples"), list)
            or (version is not None and data.get("version") != version)):
        shown = fmt if version is None else f"{fmt}, version {version}"
        raise SequenceError(f"'{path}' is not an embrun {what} index ({shown})", param=param)
    return data


@dataclass(frozen=True)
class DatasetSample:
    """A done sample of a dataset: its runs and correspondence as absolute paths."""

    name: str
    split: str
    params: dict[str, Any]
    lr: Path
    hr: Path
    correspondence: Path


class Dataset:
    """A paired dataset on disk (``load_dataset``)."""

    def __init__(self, path: Path, index: dict[str, Any]) -> None:
        self.path = path
        self.index = index
        self.spec: dict[str, Any] = index.get("spec") or {}
        self.records: list[dict[str, Any]] = index["samples"]

    def samples(self, split: str | None = None) -> list[DatasetSample]:
        """The done samples (of ``split``, "train" or "test", when given), in index order."""
        if split not in (None, "train", "test"):
            raise SceneError(f"must be 'train', 'test' or None, got {split!r}", param="split")
        out = []
        for r in self.records:
            if r.get("status") != DONE or (split is not None and r.get("split") != split):
                continue
            out.append(DatasetSample(r["name"], r["split"], dict(r["params"]), self.path / r["lr"],
                                     self.path / r["hr"], self.path / r["correspondence"]))
        return out

    def __len__(self) -> int:
        return len(self.samples())


def load_dataset(path: str | Path) -> Dataset:
    """The dataset in folder ``path`` (its dataset.json); SequenceError when it is not one."""
    p = Path(path)
    return Dataset(p.resolve(), read_index(p / INDEX, FORMAT, "dataset", VERSION, param=None))
