"""Benchmark: surface meshing throughput and preview render time per frame.

A 100k-particle ball (the tests' synthetic falling sphere, particle radius 5 mm) is
meshed with the default `embrun surface` parameters; the same frame is rendered at
960 x 540 as particles and as its surface. Results: benchmarks/results/surface_render.json.

    uv run python benchmarks/surface_render.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]  # benchmarks.common; the synthetic builder

from synthetic_sequences import falling_sphere  # noqa: E402

from benchmarks.common import write_result  # noqa: E402
from embrun.io.surface_mesh import write_mesh_ply, write_obj  # noqa: E402
from embrun.post.surface import SurfaceParams, reconstruct_frame  # noqa: E402
from embrun.render.frame import render_frame  # noqa: E402
from embrun.render.preview import make_view, speed_scale  # noqa: E402


def best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=540)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        seq = falling_sphere(Path(tmp) / "ball", frames=1, particle_radius=0.005, radius=0.29)
        fr = seq[0]
        n = len(fr)
        params = SurfaceParams()
        t_mesh, mesh = best_of(lambda: reconstruct_frame(fr, seq.particle_radius, params),
                               args.repeats)
        t_write, _ = best_of(lambda: (write_mesh_ply(Path(tmp) / "m.ply", mesh),
                                      write_obj(Path(tmp) / "m.obj", mesh)), 1)
        view = make_view(seq, args.width, args.height, speed_scale([seq]))
        t_particles, _ = best_of(lambda: render_frame(view, fr), args.repeats)
        t_surface, _ = best_of(lambda: render_frame(view, fr, mesh), args.repeats)
    result = {
        "particles": n,
        "surface_params": vars(params),
        "mesh": {"seconds": t_mesh, "particles_per_second": n / t_mesh,
                 "vertices": len(mesh.vertices), "triangles": len(mesh.triangles),
                 "write_obj_and_ply_seconds": t_write},
        "render": {"width": args.width, "height": args.height,
                   "particles_seconds_per_frame": t_particles,
                   "surface_seconds_per_frame": t_surface},
        "repeats": args.repeats, "timing": "best of repeats, wall clock",
    }
    out = write_result("surface_render", result)
    print(json.dumps(result, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
