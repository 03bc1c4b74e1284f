"""Tiny paired LR/HR dam breaks for the neural tests, in the dataset layout `embrun dataset`
writes (dataset.json + samples/<name>/{lr,hr,lr/correspondence}), made once per session."""

from __future__ import annotations

import json
from pathlib import Path

import embrun
from embrun.scene import scene_from_dict
from embrun.upres import correspond
from embrun.upres.correspondence import PairParams

LR_RADIUS = 0.025
#: (column width, column height, split)
COLUMNS = [(0.15, 0.25, "train"), (0.2, 0.2, "train"), (0.12, 0.3, "test")]


def tiny_scene(width: float, height: float, radius: float, end_time: float = 0.3) -> dict:
    return {"name": "tiny_dam", "domain": {"min": [0, 0, 0], "max": [0.6, 0.4, 0.15]},
            "fluids": [{"shape": "box", "min": [0, 0, 0], "max": [width, height, 0.15]}],
            "material": {"rest_density": 1000.0, "viscosity": 0.001},
            "solver": {"type": "dfsph", "particle_radius": radius},
            "output": {"fps": 30, "end_time": end_time, "attributes": ["position", "velocity", "density"]}}


def make_tiny_dataset(folder: Path) -> Path:
    """The dataset folder (made unless a complete one is there)."""
    index = folder / "dataset.json"
    if index.is_file():
        return folder
    samples = []
    for k, (w, h, split) in enumerate(COLUMNS):
        name = f"s{k:04d}"
        d = folder / "samples" / name
        for res, r in (("lr", LR_RADIUS), ("hr", LR_RADIUS / 2)):
            embrun.simulate(scene_from_dict(tiny_scene(w, h, r)), d / res, device="cpu")
        correspond(embrun.read_sequence(d / "lr"), embrun.read_sequence(d / "hr"), params=PairParams(cells=32))
        samples.append({"name": name, "split": split, "params": {"fluids.0.max.0": w, "fluids.0.max.1": h},
                        "lr": f"samples/{name}/lr", "hr": f"samples/{name}/hr",
                        "correspondence": f"samples/{name}/lr/correspondence", "status": "done", "error": None,
                        "wall_s": {}})
    index.write_text(json.dumps({"format": "embrun-dataset", "version": 1, "spec": {}, "spec_hash": "tiny",
                                 "seed": 0, "samples": samples}))
    return folder
