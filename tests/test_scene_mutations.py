"""Property: any mutation of a shipped scene (a value of another type, a non-finite or
out-of-range number, a scaled number, a missing or an extra key) either runs to a valid
Sequence (exit 0) or is refused with exit 2 and nothing written; never a traceback, never
longer than a time bound.

Each shipped scene is first made tiny (a large particle radius or an 8-cell grid, one
frame), so that the runs that pass stay CI-sized; the examples are derandomised (the same
on every run) and bounded in number."""

from __future__ import annotations

import json
import math
import signal
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from folder_snapshot import assert_untouched, snapshot
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from embrun.cli import app
from embrun.io.sequence import read_sequence
from embrun.scene import read_scene_dict

runner = CliRunner()
SCENES = Path(__file__).resolve().parents[1] / "scenes"
#: the longest one example may run, in seconds (a tiny run takes a few)
TIME_BOUND = 120


def tiny(data: dict[str, Any]) -> dict[str, Any]:
    """The scene at a coarse resolution: an SPH radius of a quarter of the smallest fluid
    extent, or an 8-cell FLIP grid."""
    data = json.loads(json.dumps(data))
    solver = data.setdefault("solver", {})
    if solver.get("type") == "flip":
        solver.pop("cell_size", None)
        solver["resolution"] = 8
    else:
        extents = []
        for f in data["fluids"]:
            if f["shape"] == "box":
                extents += [hi - lo for lo, hi in zip(f["min"], f["max"], strict=True)]
            else:
                extents.append(2 * f["radius"])
        solver["particle_radius"] = min(extents) / 4
    return data


BASES = {p.name: tiny(read_scene_dict(p)) for p in sorted(SCENES.glob("*.*")) if p.suffix in (".json", ".toml")}


def paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path of a scene dict (list items by index), parents before children."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        out.append((*prefix, k))
        out += paths(v, (*prefix, k))
    return out


#: the mutations, scaling (which mostly keeps a valid scene) drawn as often as the rest together
OPS = ["non-finite", "out of range", "type", "delete", "extra"] + ["scale"] * 5
NON_FINITE = [math.nan, math.inf, -math.inf]
OUT_OF_RANGE = [0, -1, 1e300, 1e-300, 1e5, -1e5]
ODD_TYPES = [None, True, False, "abc", "0.02", [], {}, [1.0, 2.0], [[[[[[1]]]]]], "flip", "wcsph", "z"]


@st.composite
def mutation(draw) -> tuple[str, dict]:
    name = draw(st.sampled_from(sorted(BASES)))
    data = json.loads(json.dumps(BASES[name]))
    for _ in range(draw(st.integers(1, 2))):
        where = paths(data)
        path = where[draw(st.integers(0, len(where) - 1))]
        parent = data
        for k in path[:-1]:
            parent = parent[k]
        key = path[-1]
        op = draw(st.sampled_from(OPS))
        if op == "delete":
            del parent[key]
        elif op == "extra":
            target = parent[key] if isinstance(parent[key], dict) else parent if isinstance(parent, dict) else data
            target[draw(st.sampled_from(["bogus", "Name", "particle_radius", "velocity"]))] = 1
        elif op == "scale":
            value = parent[key]
            factor = draw(st.sampled_from([2.0, 0.5, -1.0]))
            if isinstance(value, bool) or not isinstance(value, int | float | list):
                parent[key] = value
            elif isinstance(value, list):
                parent[key] = [v * factor if isinstance(v, int | float) and not isinstance(v, bool) else v
                               for v in value]
            else:
                parent[key] = value * factor
        else:
            pool = {"non-finite": NON_FINITE, "out of range": OUT_OF_RANGE, "type": ODD_TYPES}[op]
            parent[key] = draw(st.sampled_from(pool))
    return name, data


class _TooLong(Exception):
    pass


def _alarm(signum, frame):
    raise _TooLong(f"an example ran past {TIME_BOUND} s")


@settings(max_examples=100, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutation())
def test_a_mutated_scene_runs_or_is_refused_cleanly(case):
    name, data = case
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        scene = work / "scene.json"
        scene.write_text(json.dumps(data, allow_nan=True))
        (work / "my_notes.txt").write_text("the user's")
        out = work / "out"
        before = snapshot(work)
        previous = signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(TIME_BOUND)
        try:
            # --end-time bounds the run; the file's own end_time is still validated
            result = runner.invoke(app, ["run", str(scene), "-o", str(out), "--no-progress", "--device", "cpu",
                                         "--end-time", "0.034"])
        finally:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, previous)
        report = f"{name}: {json.dumps(data)}\n{result.output}"
        event(f"exit {result.exit_code}")  # the share of each outcome: --hypothesis-show-statistics
        assert not isinstance(result.exception, _TooLong), report
        assert "Traceback" not in result.output, report
        assert result.exit_code in (0, 2), report + repr(result.exception)
        if result.exit_code == 2:
            assert result.output.startswith("error: "), report
            assert_untouched(before, snapshot(work))
        else:
            seq = read_sequence(out)
            assert len(seq) >= 1
            assert np.isfinite(seq[len(seq) - 1].position).all(), report
