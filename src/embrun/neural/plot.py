"""The training curves of ``metrics.csv`` as a PNG (matplotlib, no display)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from embrun.io.atomic import atomic_path  # noqa: E402


def plot_metrics(metrics: list[dict[str, float]], path: Path) -> None:
    """Loss terms (log scale) and the held-out Chamfer distance over the epochs."""
    epochs = [m["epoch"] for m in metrics]
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5))
    for name in ("loss", "displacement", "smoothness", "chamfer"):
        a.plot(epochs, [m[name] for m in metrics], label=name)
    a.set_yscale("log")
    a.set_xlabel("epoch")
    a.set_title("training loss (LR radii)")
    a.legend()
    b.plot(epochs, [m["test_chamfer_m"] for m in metrics], color="k")
    b.set_xlabel("epoch")
    b.set_title("held-out Chamfer to HR (m)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
