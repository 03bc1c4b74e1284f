"""Run SPlisHSPlasH (PyPI `pysplishsplash`) headless and collect its timing and particles.

See ../shared/PEERS.md: importing pysplishsplash crashes in its bundled OpenGL
dispatch library unless the system's libGLdispatch is preloaded, so the peer runs
in a subprocess started with LD_PRELOAD. It prints its per-phase time sums at the
end; its particles are read back from its legacy VTK export.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from benchmarks.common import run_process
from benchmarks.peers import PeerMissing

_RUNNER = r"""
import sys, time
import pysplishsplash as sph
base = sph.Exec.SimulatorBase()
base.init(sceneFile=sys.argv[1], useCache=False, outputDir=sys.argv[2], useGui=False,
          stopAt=float(sys.argv[3]), initialPause=False)
t0 = time.perf_counter()
base.run()
print("EMBRUN_PEER_WALL", time.perf_counter() - t0, flush=True)
"""


def package_root() -> Path:
    """Folder where pysplishsplash installs its data (bin/data/Scenes, bin/data/models)."""
    if importlib.util.find_spec("pysplishsplash") is None:
        raise PeerMissing("pysplishsplash is not installed: uv sync --extra peers (or pass --skip-peer)")
    return Path(sys.prefix) / "bin" / "data"


def gl_preload() -> str:
    out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    for line in out.splitlines():
        if "libGLdispatch.so.0 " in line and "=>" in line:
            return line.split("=>")[-1].strip()
    raise PeerMissing("libGLdispatch.so.0 not found: apt-get install libglvnd0 (see shared/PEERS.md)")


def require() -> None:
    """Raise PeerMissing, saying what to install, unless pysplishsplash and the GL library its
    import needs are there."""
    package_root()
    gl_preload()


def dam_break_scene(particle_radius: float, fps: float = 30.0) -> dict:
    """SPlisHSPlasH's DamBreakModel.json at another particle radius, exporting VTK particles."""
    data = package_root()
    scene = json.loads((data / "Scenes" / "DamBreakModel.json").read_text())
    cfg = scene["Configuration"]
    cfg["particleRadius"] = particle_radius
    cfg["enableVTKExport"] = True
    cfg["enablePartioExport"] = False
    cfg["dataExportFPS"] = fps
    cfg["particleAttributes"] = "density;velocity"
    for body in scene["RigidBodies"]:
        body["geometryFile"] = str((data / "Scenes" / body["geometryFile"]).resolve())
    return scene


def parse_timing(text: str) -> dict[str, float]:
    """The 'Time sum', 'Average number' and 'Total number' lines SPlisHSPlasH prints."""
    out: dict[str, float] = {}
    for kind, name, value in re.findall(r"^(Time sum|Average number|Total number|Average time): (.+?): ([-\d.e+]+)",
                                         text, flags=re.M):
        out[f"{kind}: {name}"] = float(value)
    m = re.search(r"EMBRUN_PEER_WALL ([\d.e+-]+)", text)
    if m:
        out["wall"] = float(m.group(1))
    return out


def read_legacy_vtk_points(path: Path) -> dict[str, np.ndarray]:
    """Points and point-data arrays of a legacy (binary, big-endian) VTK file from SPlisHSPlasH."""
    raw = path.read_bytes()
    arrays: dict[str, np.ndarray] = {}
    pos = 0

    def line() -> str:
        nonlocal pos
        end = raw.index(b"\n", pos)
        s = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        return s

    types = {"float": ">f4", "double": ">f8", "int": ">i4", "unsigned_int": ">u4", "char": "i1"}
    n = 0
    while pos < len(raw):
        s = line()
        parts = s.split()
        if not parts:
            continue
        if parts[0] == "POINTS":
            n = int(parts[1])
            dt = np.dtype(types[parts[2]])
            arrays["position"] = np.frombuffer(raw, dt, 3 * n, pos).reshape(n, 3).astype(np.float32)
            pos += 3 * n * dt.itemsize
        elif parts[0] in ("CELLS", "VERTICES"):
            pos += int(parts[2]) * 4
        elif parts[0] == "CELL_TYPES":
            pos += int(parts[1]) * 4
        elif parts[0] == "SCALARS":
            name, dt = parts[1], np.dtype(types[parts[2]])
            comps = int(parts[3]) if len(parts) > 3 else 1
            line()  # LOOKUP_TABLE default
            arrays[name] = np.frombuffer(raw, dt, comps * n, pos).astype(np.float32).reshape(n, comps).squeeze()
            pos += comps * n * dt.itemsize
        elif parts[0] == "VECTORS":
            name, dt = parts[1], np.dtype(types[parts[2]])
            arrays[name] = np.frombuffer(raw, dt, 3 * n, pos).reshape(n, 3).astype(np.float32)
            pos += 3 * n * dt.itemsize
        elif parts[0] == "FIELD":
            for _ in range(int(parts[2])):
                hdr = line().split()
                while not hdr:
                    hdr = line().split()
                name, comps, count, dt = hdr[0], int(hdr[1]), int(hdr[2]), np.dtype(types[hdr[3]])
                values = np.frombuffer(raw, dt, comps * count, pos).astype(np.float32)
                arrays[name] = values.reshape(count, comps).squeeze()
                pos += comps * count * dt.itemsize
    return arrays


def run_dam_break(particle_radius: float, stop_at: float, work: Path, threads: int) -> dict:
    """Run the peer; return its timing, its frames (time -> particle arrays) and wall time."""
    work.mkdir(parents=True, exist_ok=True)
    scene_path = work / "DamBreakModel.json"
    scene_path.write_text(json.dumps(dam_break_scene(particle_radius), indent=1))
    runner = work / "run_peer.py"
    runner.write_text(_RUNNER)
    env = dict(os.environ, LD_PRELOAD=gl_preload(), OMP_NUM_THREADS=str(threads))
    stdout, stderr, wall = run_process(
        [sys.executable, str(runner), str(scene_path), str(work / "out"), str(stop_at)], "SPlisHSPlasH", env=env)
    timing = parse_timing(stdout + stderr)
    timing["process_wall"] = wall
    frames = sorted((work / "out" / "vtk").glob("ParticleData_Fluid_*.vtk"),
                    key=lambda p: int(re.findall(r"(\d+)", p.stem)[-1]))
    return {"timing": timing, "frame_files": [str(p) for p in frames]}
