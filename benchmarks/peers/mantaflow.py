"""Run mantaflow's FLIP dam break headless and collect its timing.

mantaflow is not a Python package: it is a C++ program (`manta`) that runs Python scene
scripts. Its source tarball, `build.sh` (builds it once into ~/.cache/mantaflow, or
$MANTA_DIR, and prints the executable) and `flip_dambreak.py` (the dam break of
benchmarks/flip.py, printing one `MANTAFLOW_JSON {...}` line) live in a peer folder
outside the repository: `shared/peers/mantaflow` beside the checkout (or beside a folder
above it), the folder named by $EMBRUN_MANTAFLOW, or one given on the command line.
"""

from __future__ import annotations

import os
from pathlib import Path

from benchmarks.common import run_process, tagged_json
from benchmarks.peers import PeerMissing

#: environment variable naming the peer folder
ENV = "EMBRUN_MANTAFLOW"
_FILES = ("build.sh", "flip_dambreak.py")


def peer_dir(given: str | Path | None = None) -> Path:
    """The mantaflow peer folder: ``given``, else $EMBRUN_MANTAFLOW, else the first
    ``shared/peers/mantaflow`` beside the checkout or a folder above it. Raises PeerMissing
    saying where it looked and what to do."""
    explicit = given or os.environ.get(ENV)
    root = Path(__file__).resolve().parents[2]
    if explicit:
        candidates = [Path(explicit).expanduser()]
        where = f"looked in {candidates[0]}"
    else:
        candidates = [p / "shared" / "peers" / "mantaflow" for p in root.parents]
        where = f"looked for shared/peers/mantaflow beside {root} and the folders above it"
    for folder in candidates:
        if all((folder / f).is_file() for f in _FILES):
            return folder.resolve()
    raise PeerMissing(
        f"mantaflow peer folder not found ({where}; it holds {' and '.join(_FILES)} and mantaflow's "
        f"source tarball). Put it at ../shared/peers/mantaflow beside the checkout, point ${ENV} or "
        "--mantaflow at it, or pass --skip-peer to time embrun alone.")


def executable(folder: Path) -> Path:
    """The `manta` executable, built by the folder's build.sh on first use (about 5 minutes on
    2 cores; it prints the path, at once when already built)."""
    print("mantaflow: build.sh (builds once into ~/.cache/mantaflow, or $MANTA_DIR) ...", flush=True)
    stdout, _, _ = run_process(["bash", str(folder / "build.sh")], "mantaflow's build.sh")
    exe = Path(stdout.strip().splitlines()[-1]) if stdout.strip() else Path()
    if not os.access(exe, os.X_OK):
        raise PeerMissing(f"mantaflow's build.sh did not give an executable (its last line: {exe})")
    return exe


def run_dam_break(exe: Path, folder: Path, res: int, end: float, threads: int) -> dict:
    """Run flip_dambreak.py at res^3 for ``end`` simulated seconds on ``threads`` OpenMP
    threads; return its MANTAFLOW_JSON result (wall s per simulated s, s per step, steps per
    frame, CG iterations per step, per-phase seconds; setup not timed)."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    cmd = [str(exe), str(folder / "flip_dambreak.py"), "--res", str(res), "--end", str(end), "--progress", "0"]
    stdout, _, _ = run_process(cmd, "mantaflow", env=env)
    return tagged_json(stdout, "MANTAFLOW_JSON")
