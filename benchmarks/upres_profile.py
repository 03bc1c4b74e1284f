"""Benchmark: where `embrun upres` spends its time per frame (cProfile), on the shipped dam break.

Runs the LR dam break (``--radius``, ``--end-time``, ``--scale`` as in benchmarks/upres.py's
timing), then up-reses it twice with the shipped model (or ``--model``): once plain, for the
time per frame (wall and this process's CPU time), once under cProfile, for the cumulative time
per frame of each phase:

- read / write frame (the Sequence reader and writer);
- prepare: the radius graphs (frame t's and the t-1 -> t cross graph), the convolution basis,
  the input features;
- network layers: the continuous convolutions, the flow embedding (the rest of the network:
  the self terms and heads);
- blend: the temporal coherence step and the output arrays.

The phases are found by the code objects of the functions that do them, so the same script
profiles an older checkout (``PYTHONPATH=OLD/src``) for a before/after comparison; a phase
whose function the checkout does not have is left out. cProfile adds its own overhead (a few
per cent here): compare phases within one run, and totals from the plain run. Result:
benchmarks/results/upres_profile.json (``--result NAME`` for another).

    uv run python benchmarks/upres_profile.py --radius 0.01 --end-time 0.4 --threads 1 [--label after]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

import embrun  # noqa: E402
from benchmarks.common import write_result  # noqa: E402
from benchmarks.upres import dam_break_scene  # noqa: E402
from embrun.io.sequence import Sequence, read_sequence  # noqa: E402
from embrun.io.sequence_writer import SequenceWriter  # noqa: E402
from embrun.neural import graph, layers, model, upres  # noqa: E402
from embrun.neural.train import use_cpu_threads  # noqa: E402


def code_key(fn) -> tuple[str, int, str]:
    c = fn.__code__
    return c.co_filename, c.co_firstlineno, c.co_name


def phase_functions() -> dict[str, list]:
    """Each phase's functions (those this checkout has)."""
    net = model.UpresNet
    return {
        "process_frame": [upres.NeuralUpres.process_frame],
        "read frame": [Sequence.__getitem__],
        "write frame": [SequenceWriter.write_frame],
        "frame inputs": [upres.NeuralUpres._inputs],
        "predict": [upres.NeuralUpres.predict],
        "prepare": [net.prepare],
        "radius graphs": [graph.radius_graph],
        "convolution basis": [layers.ConvBasis.__init__],
        "input features": [net._features],
        "continuous convolutions": [layers.ContinuousConv.forward],
        "flow embedding": [layers.FlowEmbedding.forward],
    }


def profile(seq: Sequence, model_path: Path | None, work: Path) -> dict:
    proc = upres.NeuralUpres(model_path)
    t, c = time.perf_counter(), time.process_time()
    proc.run(seq, work / "plain")
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    proc = upres.NeuralUpres(model_path)
    prof = cProfile.Profile()
    prof.enable()
    proc.run(seq, work / "profiled")
    prof.disable()
    stats = pstats.Stats(prof).stats
    n = len(seq)
    phases = {}
    for name, fns in phase_functions().items():
        phases[name] = sum(stats[code_key(f)][3] for f in fns if code_key(f) in stats) / n
    phases["network layers"] = phases["predict"] - phases["prepare"]
    phases["blend and output arrays"] = phases["process_frame"] - phases["predict"] - phases["frame inputs"]
    return {"frames": n, "lr_particles": len(seq[0]), "wall_s_per_frame": wall / n, "cpu_s_per_frame": cpu / n,
            "profiled_s_per_frame": phases}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--radius", type=float, default=0.01, help="LR particle radius of the dam break")
    ap.add_argument("--end-time", type=float, default=0.4)
    ap.add_argument("--scale", type=float, default=1.0, help="domain and column x, z times this")
    ap.add_argument("--model", type=Path, default=None, help="default: the shipped model")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--label", default="", help="a name for this run in the result (e.g. before, after)")
    ap.add_argument("--result", default="upres_profile")
    a = ap.parse_args()
    use_cpu_threads(a.threads)
    work = Path(tempfile.mkdtemp(prefix="embrun-upres-profile-"))
    embrun.simulate(dam_break_scene(a.radius, a.end_time, a.scale), work / "lr", device="cpu")
    result = {"label": a.label, "radius": a.radius, "end_time": a.end_time, "scale": a.scale,
              "torch_threads": torch.get_num_threads(), "embrun_source": str(Path(embrun.__file__).parent),
              **profile(read_sequence(work / "lr"), a.model, work)}
    print(json.dumps(result, indent=1))
    print("wrote", write_result(a.result, result))


if __name__ == "__main__":
    main()
