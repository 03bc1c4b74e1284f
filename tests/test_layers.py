"""The import layers hold (pyproject.toml [tool.importlinter]): higher layers import lower ones
only, the solver config models stay light leaves, and no package has an import cycle; and
loading a scene imports no solver module."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept():
    """lint-imports checks every contract of pyproject.toml; a broken one names the import."""
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    assert exe, "lint-imports (import-linter, dev group) is not installed"
    r = subprocess.run([exe, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout


def test_scene_loading_imports_no_solver():
    """The scene builds its solver section from the registry's config models alone: no
    Warp solver module is imported by loading and validating a scene."""
    code = (
        "import sys\n"
        "from embrun.scene import scene_from_dict\n"
        "s = scene_from_dict({'fluids': [{'shape': 'box', 'min': [0, 0, 0], 'max': [0.5, 0.5, 0.5]}],"
        " 'solver': {'type': 'flip', 'resolution': 16}}, check_geometry=False)\n"
        "print(sorted(m for m in sys.modules if m.startswith('embrun.sph') or m.startswith('embrun.grid')))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "['embrun.grid', 'embrun.grid.config', 'embrun.sph', 'embrun.sph.config']"
