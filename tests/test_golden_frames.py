"""Every shipped scene gives bitwise the frames it gave when the hashes were recorded.

The hashes (``tests/data/golden_frames.json``, made by ``python tests/golden_frames.py record``
on the code before the particle-set restructuring) cover the first 30 frames of each scene in
``scenes/``: time, step, position, velocity, density and the per-step diagnostics. They hold for
the CPU they were recorded on (its vector extensions are part of the file): elsewhere the
compiled kernels may round differently and the test is skipped, saying why.
"""

from __future__ import annotations

import json

import pytest
from golden_frames import DATA, cpu_signature, run_hashes, scene_files

GOLDEN = json.loads(DATA.read_text())


def test_every_shipped_scene_has_recorded_hashes():
    assert sorted(GOLDEN["scenes"]) == sorted(p.name for p in scene_files())


@pytest.mark.slow
@pytest.mark.parametrize("scene", scene_files(), ids=lambda p: p.stem)
def test_frames_bitwise_as_recorded(scene):
    if cpu_signature() != GOLDEN["cpu"]:
        pytest.skip(f"hashes recorded on '{GOLDEN['cpu']}', this CPU is '{cpu_signature()}'")
    expected = GOLDEN["scenes"][scene.name]
    got = run_hashes(scene, GOLDEN["frames"])
    assert len(got) == len(expected) == GOLDEN["frames"] + 1
    first_bad = next((i for i, (a, b) in enumerate(zip(got, expected, strict=True)) if a != b), None)
    assert first_bad is None, f"{scene.name}: frame {first_bad} differs from the recorded run"
