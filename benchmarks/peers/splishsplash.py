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

from benchmarks.common import run_process
from benchmarks.peers import PeerMissing
from embrun.io.legacy_vtk import read_legacy_vtk_points  # noqa: F401  (the benchmark reads frames through it)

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
