"""Hashes of the first frames of every shipped scene, for the bitwise-equality test.

``python tests/golden_frames.py record`` runs each scene in ``scenes/`` for its first
``FRAMES`` frames on the CPU and writes, per scene, one SHA-256 per frame over the frame's
time, step, per-particle attributes and per-step diagnostics (``tests/data/golden_frames.json``).
``python tests/golden_frames.py record NAME ...`` records only the named scenes (a new
scene, or one whose results a change meant to alter), keeping the others' hashes.
``tests/test_golden_frames.py`` runs the scenes again and compares: a refactoring that
claims to keep every result bitwise the same must keep these hashes.
"""

from __future__ import annotations

import hashlib
import json
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
DATA = Path(__file__).resolve().parent / "data" / "golden_frames.json"
FRAMES = 30
#: attributes hashed in every frame (``id`` and ``kind`` are written only where asked)
HASHED = ("position", "velocity", "density")


def scene_files() -> list[Path]:
    return sorted(p for p in SCENES.iterdir() if p.suffix in (".json", ".toml"))


def frame_hash(npz: Path) -> str:
    """SHA-256 over a frame file's arrays, by name (time, step, attributes, diagnostics)."""
    h = hashlib.sha256()
    with np.load(npz, allow_pickle=False) as data:
        names = sorted(k for k in data.files if k in HASHED or k in ("time", "step") or k.startswith("step_"))
        for k in names:
            a = np.ascontiguousarray(data[k])
            h.update(k.encode())
            h.update(str(a.dtype).encode())
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest()


def run_hashes(scene_path: Path, frames: int = FRAMES) -> list[str]:
    """Run a shipped scene for ``frames`` frames on the CPU and hash each frame (0 included)."""
    import embrun

    scene = embrun.load_scene(scene_path)
    end = frames / scene.output.fps
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        embrun.simulate(scene, out, device="cpu", end_time=end)
        files = sorted((out / "frames").glob("frame_*.npz"))
        return [frame_hash(p) for p in files]


def cpu_signature() -> str:
    """What the hashes depend on beyond the code: CPU vector extensions the kernels use."""
    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = line
                break
    except OSError:
        pass
    ext = sorted(f for f in flags.split() if f.startswith(("avx512", "avx2", "fma")))
    return f"{platform.machine()} {' '.join(ext)}"


def _refuse(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def record(names: list[str] | None = None) -> None:
    """Record every scene's hashes, or only those of ``names`` (file names in scenes/)."""
    out = {"frames": FRAMES, "cpu": cpu_signature(), "scenes": {}}
    if names:
        out = json.loads(DATA.read_text())
        if out["cpu"] != cpu_signature() or out["frames"] != FRAMES:
            _refuse("the recorded hashes are of another CPU or frame count: record them all")
    files = scene_files()
    unknown = sorted(set(names or []) - {p.name for p in files})
    if unknown:
        _refuse(f"no such scene in scenes/: {', '.join(unknown)}")
    for p in files:
        if names and p.name not in names:
            continue
        out["scenes"][p.name] = run_hashes(p)
        print(p.name, len(out["scenes"][p.name]), "frames", flush=True)
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    if sys.argv[1:2] == ["record"]:
        record(sys.argv[2:])
    else:
        _refuse("usage: python tests/golden_frames.py record [SCENE ...]")
