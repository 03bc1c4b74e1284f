"""A validation split of a paired dataset, for choosing among up-resing models without their held-out runs.

Writes a dataset folder OUT whose index (``dataset.json``) lists only DATASET's training
samples: the ones named by ``--validation`` get the split "test" (what ``embrun train`` reports
as held-out and ``benchmarks/upres.py`` measures), the others stay "train"; DATASET's own
held-out (test) samples are left out altogether, so nothing chosen on OUT has seen them.
``OUT/samples`` is a symbolic link to DATASET's samples: nothing is copied or changed.

    uv run python benchmarks/upres_split.py /work/data/neural/dam8 -o val/dam8v --validation s0003
    uv run embrun train val/dam8v val/smallv -o candidate.pt --threads 1
    uv run python benchmarks/upres.py --data val/dam8v val/smallv --model candidate.pt --result val_candidate
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def validation_split(dataset: Path, out: Path, validation: list[str]) -> dict:
    """Write OUT's index (module notes); return it. ValueError names what is wrong (a missing
    index, a validation sample that is not a training sample, an OUT that holds another dataset);
    nothing is written then."""
    source = dataset / "dataset.json"
    if not source.is_file():
        raise ValueError(f"'{dataset}' is not a paired dataset (no dataset.json)")
    index = json.loads(source.read_text())
    train = {s["name"] for s in index["samples"] if s["split"] == "train"}
    unknown = sorted(set(validation) - train)
    if unknown:
        raise ValueError(f"--validation: {', '.join(unknown)} not among the training samples of '{dataset}'")
    link, samples_dir = out / "samples", (dataset / "samples").resolve()
    if (link.exists() or link.is_symlink()) and not (link.is_symlink() and link.resolve() == samples_dir):
        raise ValueError(f"-o {out}: holds another dataset's samples (not overwritten)")
    samples = [{**s, "split": "test" if s["name"] in validation else "train"}
               for s in index["samples"] if s["name"] in train]
    index = {**index, "samples": samples, "validation_of": str(dataset.resolve())}
    out.mkdir(parents=True, exist_ok=True)
    if not link.is_symlink():
        link.symlink_to(samples_dir, target_is_directory=True)
    (out / "dataset.json").write_text(json.dumps(index, indent=1))
    return index


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", type=Path)
    ap.add_argument("-o", "--output", type=Path, required=True)
    ap.add_argument("--validation", nargs="+", required=True, help="training samples to validate on")
    a = ap.parse_args()
    try:
        index = validation_split(a.dataset, a.output, a.validation)
    except ValueError as e:
        ap.error(str(e))  # exit 2
    print({s["name"]: s["split"] for s in index["samples"]})


if __name__ == "__main__":
    main()
