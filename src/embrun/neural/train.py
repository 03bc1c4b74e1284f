"""Training: items of a paired dataset -> a model file, with checkpoints, resume, metrics, plot.

``train(dataset, model_path, params)`` writes, beside ``MODEL`` (``out/m.pt``), a folder
``out/m.train/`` with

- ``checkpoint.pt``: weights, optimiser state, epoch and the training parameters, after every
  epoch (atomically). ``resume=True`` continues from it, refusing other parameters; since the
  order of the items in each epoch comes from (seed, epoch) and the optimiser state is restored,
  resumed training gives bitwise the weights of an uninterrupted run (on the same device and
  thread count);
- ``metrics.csv``: per epoch the mean loss terms over the training items, the held-out Chamfer
  distance (m) of the children to HR, wall time;
- ``loss.png``: the curves of ``metrics.csv`` (at the end).

The model file is written (atomically) at the end. Multi-GPU: under ``torchrun`` (``WORLD_SIZE``
> 1) each process trains on its share of every epoch's items in DistributedDataParallel (NCCL on
CUDA, Gloo on the CPU); only rank 0 writes.
"""

from __future__ import annotations

import csv
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from embrun import launch
from embrun.errors import DeviceError, ModelError, SequenceError
from embrun.io.atomic import atomic_path, write_json_atomic
from embrun.neural.data import Item, Normalisation, pairs_of, read_dataset
from embrun.neural.loss import LossWeights, chamfer_terms, losses
from embrun.neural.model import ModelConfig, Prepared, UpresNet, load_model, save_model
from embrun.neural.plot import plot_metrics

#: ``progress(done, total, epoch)`` after each training step
Progress = Callable[[int, int, int], None]
CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.csv"
COLUMNS = ["epoch", "loss", "displacement", "smoothness", "chamfer", "test_chamfer_m", "wall_s"]


@dataclass
class TrainParams:
    epochs: int = 30
    learning_rate: float = 1e-3
    seed: int = 0
    stride: int = 1            # every stride-th frame of each sample (consecutive frames are alike)
    config: ModelConfig = field(default_factory=ModelConfig)
    weights: LossWeights = field(default_factory=LossWeights)
    init: str | None = None    # a model file to start from (its config and normalisation), else random weights

    def check(self) -> None:
        if self.epochs < 1:
            raise SequenceError(f"must be >= 1, got {self.epochs}", param="epochs")
        if self.stride < 1:
            raise SequenceError(f"must be >= 1, got {self.stride}", param="stride")
        if not self.learning_rate > 0:
            raise SequenceError(f"must be > 0, got {self.learning_rate}", param="learning_rate")
        self.config.check()


@dataclass
class TrainResult:
    model: Path
    folder: Path
    epochs_run: list[int]
    metrics: list[dict[str, float]]
    items: int
    wall_s: float
    rank: int = 0


def train_folder(model_path: Path) -> Path:
    return model_path.with_name(model_path.stem + ".train")


Datasets = str | Path | list[str | Path] | list[Path] | list[str]


def load_items(dataset: Datasets, stride: int = 1) -> tuple[list[Item], list[Item]]:
    """(training items, held-out items) of a dataset folder, or of several (each one's own
    train/test split, concatenated in the given order), every ``stride``-th frame."""
    folders = [dataset] if isinstance(dataset, str | Path) else list(dataset)
    train_items: list[Item] = []
    test_items: list[Item] = []
    for folder in folders:
        train_items += [it for s in read_dataset(folder, "train") for it in pairs_of(s)[::stride]]
        test_items += [it for s in read_dataset(folder, "test") for it in pairs_of(s)[::stride]]
    if not train_items:
        names = ", ".join(f"'{f}'" for f in folders)
        raise SequenceError(f"{names} has no finished training samples", param="dataset")
    return train_items, test_items


def initial_model(params: TrainParams, train_items: list[Item]) -> UpresNet:
    """Random weights (seeded) normalised on the training items, or ``params.init``'s model
    (its config and normalisation, so that its weights keep their meaning)."""
    torch.manual_seed(params.seed)
    if params.init is None:
        return UpresNet(params.config, Normalisation.of(train_items))
    model = load_model(params.init)
    if model.config != params.config:
        raise SequenceError(f"'{params.init}' has config {asdict(model.config)}, not the asked "
                            f"{asdict(params.config)}", param="init")
    return model


def use_cpu_threads(threads: int | None = None) -> None:
    """PyTorch's CPU threads: ``threads``, else embrun's (all cores unless EMBRUN_THREADS says)."""
    if threads is not None:
        launch.set_cpu_threads(threads)
    torch.set_num_threads(launch.cpu_threads())


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise DeviceError(f"'{device}' was asked for, but PyTorch sees no CUDA device", param="device")
    if not (device == "cpu" or device.startswith("cuda")):
        raise DeviceError(f"must be cpu, cuda, cuda:N or auto, got '{device}'", param="device")
    return torch.device(device)


def to_device(p: Prepared, device: torch.device) -> Prepared:
    if device.type == "cpu":
        return p
    for name in ("position", "now", "before", "lattice"):
        setattr(p, name, getattr(p, name).to(device))
    for b in (p.basis_now, p.basis_before):
        b.to(device)
    for g in (p.cross, p.graph):
        g.target, g.source, g.offset = g.target.to(device), g.source.to(device), g.offset.to(device)
    return p


def _distributed(device: torch.device) -> tuple[int, int]:
    """(rank, world size); starts the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return dist.get_rank(), world


def held_out_chamfer(model: UpresNet, prepared: list[tuple[Prepared, Item]]) -> float:
    """Mean Chamfer distance (m) of the children to HR over the held-out items (nan without)."""
    if not prepared:
        return float("nan")
    with torch.no_grad():
        return float(np.mean([float(chamfer_terms(model(p)[1].reshape(-1, 3), torch.from_numpy(it.hr).to(
            p.position.device))) for p, it in prepared]))


def _params_record(params: TrainParams, items: int) -> dict[str, Any]:
    """What a resume must match: every parameter but the number of epochs, and the data size
    (``init`` only when given, so that checkpoints from before it existed still resume)."""
    kept = {k: v for k, v in asdict(params).items() if k != "epochs" and not (k == "init" and v is None)}
    return {"params": kept, "items": items}


def train(dataset: Datasets | tuple[list[Item], list[Item]], model_path: str | Path,
          params: TrainParams | None = None, device: str = "cpu", resume: bool = False, threads: int | None = None,
          progress: Progress | None = None) -> TrainResult:
    """Train a model on dataset folder(s) (or (train, test) items) into ``model_path``; see the
    module's notes."""
    params = params or TrainParams()
    params.check()
    started = time.perf_counter()
    dev = resolve_device(device)
    use_cpu_threads(threads)
    model_path = Path(model_path)
    folder = train_folder(model_path)
    train_items, test_items = load_items(dataset, params.stride) if not isinstance(dataset, tuple) else dataset
    record = _params_record(params, len(train_items))
    model = initial_model(params, train_items).to(dev)
    optimiser = torch.optim.Adam(model.parameters(), lr=params.learning_rate)
    metrics: list[dict[str, float]] = []
    first = 0
    if resume:
        first, metrics = _resume(folder, record, model, optimiser)
    elif (folder / CHECKPOINT).is_file():
        raise SequenceError(f"'{folder}' holds a training checkpoint; resume it or remove the folder",
                            param="resume")
    rank, world = _distributed(dev)
    net: torch.nn.Module = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model)
    prepared = [to_device(model.prepare(it), dev) for it in train_items]
    held_out = [(to_device(model.prepare(it), dev), it) for it in test_items]
    steps = len(prepared) // world
    ran = []
    for epoch in range(first, params.epochs):
        t0 = time.perf_counter()
        order = np.random.default_rng([params.seed, epoch]).permutation(len(prepared))[rank::world][:steps]
        sums: dict[str, float] = {}
        model.train()
        for k, i in enumerate(order):
            d, children = net(prepared[i])
            terms = losses(d, children, prepared[i], train_items[i], params.weights)
            optimiser.zero_grad()
            terms["total"].backward()
            optimiser.step()
            for name, value in terms.items():
                sums[name] = sums.get(name, 0.0) + float(value.detach())
            if progress is not None and rank == 0:
                progress((epoch - first) * steps + k + 1, (params.epochs - first) * steps, epoch)
        if world > 1:  # the epoch's means over every process's share
            import torch.distributed as dist

            names = sorted(sums)
            both = torch.tensor([sums[n] for n in names], dtype=torch.float64, device=dev)
            dist.all_reduce(both)
            sums = {n: float(v) / world for n, v in zip(names, both.tolist(), strict=True)}
        model.eval()
        row = {"epoch": epoch + 1, "loss": sums["total"] / steps, "displacement": sums["displacement"] / steps,
               "smoothness": sums["smoothness"] / steps, "chamfer": sums["chamfer"] / steps,
               "test_chamfer_m": held_out_chamfer(model, held_out), "wall_s": time.perf_counter() - t0}
        metrics.append(row)
        ran.append(epoch + 1)
        if rank == 0:
            _checkpoint(folder, record, model, optimiser, epoch + 1, metrics)
    if rank == 0:
        plot_metrics(metrics, folder / "loss.png")
        save_model(model, model_path, {"epochs": params.epochs, "train_items": len(train_items),
                                       "test_items": len(test_items), "final": metrics[-1] if metrics else {}})
    return TrainResult(model_path, folder, ran, metrics, len(train_items), time.perf_counter() - started, rank)


def _checkpoint(folder: Path, record: dict[str, Any], model: UpresNet, optimiser: torch.optim.Optimizer,
                epoch: int, metrics: list[dict[str, float]]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / CHECKPOINT) as tmp:
        torch.save({"record": json.dumps(record, sort_keys=True), "epoch": epoch, "model": model.state_dict(),
                    "optimiser": optimiser.state_dict()}, tmp)
    with atomic_path(folder / METRICS) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS)
        w.writeheader()
        w.writerows(metrics)
    write_json_atomic(folder / "train.json", record)


def _resume(folder: Path, record: dict[str, Any], model: UpresNet,
            optimiser: torch.optim.Optimizer) -> tuple[int, list[dict[str, float]]]:
    path = folder / CHECKPOINT
    if not path.is_file():
        raise SequenceError(f"there is no checkpoint to resume in '{folder}'", param="resume")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
        stored = json.loads(ck["record"])
    except Exception as e:  # torch raises many kinds for a damaged file
        raise ModelError(f"'{path}' is not a training checkpoint ({type(e).__name__})", param="resume") from None
    if stored != json.loads(json.dumps(record, sort_keys=True)):
        raise SequenceError(f"cannot resume '{folder}': it was trained with other parameters or data "
                            f"({stored['params']} on {stored['items']} items)", param="resume")
    model.load_state_dict(ck["model"])
    optimiser.load_state_dict(ck["optimiser"])
    with open(folder / METRICS, newline="") as f:
        metrics = [{k: int(v) if k == "epoch" else float(v) for k, v in row.items()}
                   for row in csv.DictReader(f)][: ck["epoch"]]
    return int(ck["epoch"]), metrics
