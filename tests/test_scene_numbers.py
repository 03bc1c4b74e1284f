"""Numbers in a scene are finite, within physical limits and never coerced; a scene file's
size, nesting and keys are checked before it is validated. Every refusal is exit 2 with
one message naming the field (or the file), no traceback, and no byte of the folder the
run was asked to write into (nor of its parent) written, changed or removed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from folder_snapshot import assert_untouched, snapshot
from test_bad_input import GOOD
from typer.testing import CliRunner

from embrun.cli import app
from embrun.scene import load_scene

runner = CliRunner()

GOOD_TOML = """
[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 1.0, 1.0]

[[fluids]]
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.3, 0.3, 0.3]

[solver]
type = "flip"
resolution = 8

[output]
end_time = 0.05
"""


def changed(path: str, value) -> dict:
    """GOOD with the value at ``path`` (dots; list items by index) replaced."""
    d = json.loads(json.dumps(GOOD))
    keys = path.split(".")
    node = d
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node.setdefault(k, {})
    if isinstance(node, list):
        node[int(keys[-1])] = value
    else:
        node[keys[-1]] = value
    return d


def refused(tmp_path: Path, text: str, suffix: str = ".json", extra=()) -> str:
    """Run the scene text; assert the refusal contract; return the message."""
    scene = tmp_path / f"scene{suffix}"
    scene.write_text(text)
    (tmp_path / "my_notes.txt").write_text("a file of the user's")
    out = tmp_path / "out"
    before = snapshot(tmp_path)
    result = runner.invoke(app, ["run", str(scene), "-o", str(out), "--no-progress", "--device", "cpu", *extra])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and isinstance(result.exception, SystemExit), result.output
    assert_untouched(before, snapshot(tmp_path))
    return result.output


# (scene JSON text, field the message names, what the message says)
NON_FINITE = {
    "NaN in a fluid box": ('{"fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.3, NaN, 0.3]}]}',
                           "fluids.0.box.max.1", "finite"),
    "-Infinity gravity": (json.dumps(changed("gravity", [0, -1e999, 0])), "gravity.1", "finite"),
    "Infinity end time": (json.dumps(changed("output.end_time", 1e999)), "output.end_time", "finite"),
    "overflow to infinity in the domain": ('{"fluids": [{"shape": "box", "min": [0, 0, 0], "max": [0.3, 0.3, 0.3]}], '
                                           '"domain": {"max": [1, 1e400, 1]}}', "domain.max.1", "finite"),
    "NaN particle radius": (json.dumps(changed("solver.particle_radius", float("nan"))),
                            "solver.dfsph.particle_radius", "finite"),
    "NaN sphere radius": (json.dumps(changed("fluids.0", {"shape": "sphere", "center": [0.5] * 3, "radius": "x"}))
                          .replace('"x"', "NaN"), "fluids.0.sphere.radius", "finite"),
    "Infinity viscosity": (json.dumps(changed("material.viscosity", float("inf"))), "material.viscosity", "finite"),
    "NaN surface tension": (json.dumps(changed("material.surface_tension", float("nan"))),
                            "material.surface_tension", "finite"),
}

COERCED = {
    "string particle radius": (changed("solver.particle_radius", "0.02"), "solver.dfsph.particle_radius",
                               "the string '0.02'"),
    "boolean density": (changed("material.rest_density", True), "material.rest_density", "got True"),
    "boolean fps": (changed("output.fps", False), "output.fps", "got False"),
    "string in a vector": (changed("fluids.0.velocity", ["1", 0, 0]), "fluids.0.box.velocity.0", "the string '1'"),
    "float for an int": (changed("output.checkpoint_every", 2.5), "output.checkpoint_every", "got 2.5"),
    "string for an int": (changed("output.checkpoint_every", "10"), "output.checkpoint_every", "the string '10'"),
    "number for a boolean": (changed("domain.walls", 1), "domain.walls", "got 1"),
    "number for a name": (changed("name", 7), "name", "got 7"),
}

OUT_OF_RANGE = {
    "gravity of 1000 g": (changed("gravity", [0, -9810, 0]), "gravity", "exceeds the limit of 1000 m/s^2"),
    "fluid at 3 km/s": (changed("fluids.0.velocity", [3000, 0, 0]), "fluids.0.box.velocity", "exceeds the limit"),
    "density of a neutron star": (changed("material.rest_density", 4e17), "material.rest_density", "100000"),
    "negative density": (changed("material.rest_density", -1000), "material.rest_density", "greater than or equal"),
    "viscosity beyond pitch": (changed("material.viscosity", 1e9), "material.viscosity", "less than or equal"),
    "negative surface tension": (changed("material.surface_tension", -0.1), "material.surface_tension",
                                 "greater than or equal"),
    "negative adhesion": (changed("material.adhesion", -1), "material.adhesion", "greater than or equal"),
    "surface tension beyond the model's range": (changed("material.surface_tension", 1e4), "material.surface_tension",
                                                 "less than or equal to 100"),
    "domain 1000 km wide": (changed("domain.max", [1e6, 1, 1]), "domain.max.0", "less than or equal to 10000"),
    "sphere as big as the earth": (changed("fluids.0", {"shape": "sphere", "center": [0.5] * 3, "radius": 6.4e6}),
                                   "fluids.0.sphere.radius", "less than or equal"),
    "a century of simulated time": (changed("output.end_time", 3.2e9), "output.end_time", "less than or equal"),
    "obstacle spinning at 1e5 rad/s": (changed("obstacles", [{"shape": "sphere", "center": [0.7] * 3, "radius": 0.1,
                                                              "angular_velocity": [0, 0, 1e5]}]),
                                       "obstacles.0.sphere.angular_velocity", "exceeds the limit"),
}


@pytest.mark.parametrize("case", sorted(NON_FINITE))
def test_non_finite_numbers_refused(tmp_path, case):
    text, field, what = NON_FINITE[case]
    message = refused(tmp_path, text)
    assert field in message and what in message, message


@pytest.mark.parametrize("case", sorted(COERCED))
def test_strings_and_booleans_are_not_numbers(tmp_path, case):
    data, field, what = COERCED[case]
    message = refused(tmp_path, json.dumps(data))
    assert field in message and what in message, message


@pytest.mark.parametrize("case", sorted(OUT_OF_RANGE))
def test_numbers_beyond_physical_limits_refused(tmp_path, case):
    data, field, what = OUT_OF_RANGE[case]
    message = refused(tmp_path, json.dumps(data))
    assert field in message and what in message, message


@pytest.mark.parametrize(("line", "field"), [
    ("gravity = [0.0, nan, 0.0]", "gravity.1"),
    ("gravity = [0.0, -inf, 0.0]", "gravity.1"),
    ("gravity = [0.0, '-9.81', 0.0]", "gravity.1"),
    ("gravity = [true, 0.0, 0.0]", "gravity.0"),
])
def test_toml_non_finite_and_coerced_refused(tmp_path, line, field):
    message = refused(tmp_path, line + "\n" + GOOD_TOML, suffix=".toml")
    assert field in message, message


FILE_CASES = {
    "duplicate top-level key": ('{"fluids": [], ' + json.dumps(GOOD)[1:], "duplicate key 'fluids'"),
    "duplicate nested key": (json.dumps(GOOD).replace('"particle_radius": 0.05',
                                                      '"particle_radius": 0.05, "particle_radius": 0.5'),
                             "duplicate key 'particle_radius'"),
    "nesting past the recursion limit": ('{"fluids": ' + "[" * 100_000 + "]" * 100_000 + "}", "nested too deeply"),
    "nesting past the depth cap": ('{"name": ' + "[" * 40 + "]" * 40 + "}", "nested deeper than 32 levels"),
    "a 5 MiB file": (json.dumps(GOOD) + " " * (5 * 2**20), "more than a scene file may hold"),
    "a 5000-digit integer": (json.dumps(changed("output.fps", 1)).replace('"fps": 1', '"fps": ' + "9" * 5000),
                             "a number too long to read"),
    "1001 fluid boxes": (json.dumps(changed("fluids", [GOOD["fluids"][0]] * 1001)), "fluids"),
}


@pytest.mark.parametrize("case", sorted(FILE_CASES))
def test_scene_files_beyond_the_reader_limits_refused(tmp_path, case):
    text, what = FILE_CASES[case]
    message = refused(tmp_path, text)
    assert what in message and ("scene.json" in message or "fluids" in message), message


def test_deep_toml_refused(tmp_path):
    message = refused(tmp_path, "fluids = " + "[" * 5000 + "]" * 5000 + "\n", suffix=".toml")
    assert "scene.toml" in message and "nested too deeply" in message


@pytest.mark.parametrize(("override", "field"), [
    ('solver.particle_radius="0.05"', "solver.dfsph.particle_radius"),
    ("output.fps=NaN", "output.fps"),
    ("output.fps=nan", "output.fps"),
    ("gravity=[0,-Infinity,0]", "gravity.1"),
    ("material.rest_density=true", "material.rest_density"),
    ("name=" + "[" * 50 + "]" * 50, "name"),
])
def test_overrides_follow_the_same_rules(tmp_path, override, field):
    message = refused(tmp_path, json.dumps(GOOD), extra=("--set", override))
    assert field in message, message


def test_override_values_stay_numbers(tmp_path):
    """--set parses JSON values: numbers stay numbers, and a run with them goes through."""
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(GOOD))
    scene = load_scene(path, ["solver.particle_radius=0.04", "output.fps=25", "gravity=[0, -9.8, 0]"])
    assert scene.solver.particle_radius == 0.04 and scene.output.fps == 25.0 and scene.gravity == (0, -9.8, 0)
    result = runner.invoke(app, ["run", str(path), "-o", str(tmp_path / "out"), "--no-progress", "--device", "cpu",
                                 "--set", "solver.particle_radius=0.05", "--set", "output.end_time=0.04"])
    assert result.exit_code == 0, result.output


def test_limits_are_stated_in_the_schema():
    """The field descriptions of the JSON Schema state the limits."""
    from embrun.scene import json_schema

    text = json.dumps(json_schema())
    for limit in ("magnitude at most 1000", "each coordinate within +-10000", "1 to 100000", "0 to 1e+06"):
        assert limit in text, limit
