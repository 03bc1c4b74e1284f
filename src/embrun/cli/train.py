"""`embrun train`: train an up-resing model on a paired dataset (needs the extra `neural`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from embrun.cli.common import UsageError, app, console, handles_bad_input
from embrun.cli.progress import frame_progress
from embrun.neural.extra import require_torch


@app.command()
@handles_bad_input
def train(
    dataset: Annotated[list[Path], typer.Argument(
        help="Dataset folder(s) (dataset.json, `embrun dataset`); each one's own train/test split is used.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Model file to write (e.g. model.pt).")],
    epochs: Annotated[int, typer.Option(help="Passes over the training items.")] = 30,
    device: Annotated[str, typer.Option(help="cpu, cuda, cuda:N or auto.")] = "cpu",
    resume: Annotated[bool, typer.Option(help="Continue from OUTPUT's checkpoint (OUTPUT.train/).")] = False,
    force: Annotated[bool, typer.Option(help="Replace an existing model file and its training folder.")] = False,
    learning_rate: Annotated[float, typer.Option(help="Adam's learning rate.")] = 1e-3,
    seed: Annotated[int, typer.Option(help="Seed of the weights and the order of the items.")] = 0,
    stride: Annotated[int, typer.Option(help="Train on every STRIDE-th frame of each sample.")] = 1,
    displacement_weight: Annotated[float, typer.Option(
        help="Weight of the displacement term against the Chamfer term (1).")] = 0.25,
    hidden: Annotated[int, typer.Option(help="Channels of the encoder (the trunk has twice as many).")] = 16,
    threads: Annotated[int | None, typer.Option(help="CPU threads (default: all cores)")] = None,
    init: Annotated[Path | None, typer.Option(
        help="Start from this model file's weights and normalisation (fine-tuning), not random ones.")] = None,
) -> None:
    """Train the scene-flow network on the DATASETs' training splits into the model file OUTPUT, with
    checkpoints, metrics.csv and loss.png in OUTPUT.train/ (multi-GPU: run it under torchrun)."""
    require_torch("embrun train")
    from embrun.neural.loss import LossWeights
    from embrun.neural.model import ModelConfig
    from embrun.neural.train import TrainParams, train_folder
    from embrun.neural.train import train as run_training

    if output.is_dir():
        raise UsageError(f"--output '{output}' is a folder; give the model file to write")
    folder = train_folder(output)
    if not resume and (output.exists() or folder.exists()):
        if not force:
            raise UsageError(f"--output '{output}' (or '{folder}') exists; pass --resume to continue its "
                             "training or --force to replace it")
        import shutil

        output.unlink(missing_ok=True)
        shutil.rmtree(folder, ignore_errors=True)
    params = TrainParams(epochs=epochs, learning_rate=learning_rate, seed=seed, stride=stride,
                         config=ModelConfig(hidden=hidden), weights=LossWeights(displacement=displacement_weight),
                         init=None if init is None else str(init))
    with frame_progress("train", unit="steps") as update:
        result = run_training(dataset, output, params, device=device, resume=resume, threads=threads,
                              progress=update)
    if result.rank != 0:
        return
    last = result.metrics[-1]
    console.print(f"trained {len(result.epochs_run)} epoch(s) on {result.items} items in {result.wall_s:.0f} s: "
                  f"loss {last['loss']:.4g}, held-out Chamfer {last['test_chamfer_m']:.4g} m -> {result.model}",
                  highlight=False)
