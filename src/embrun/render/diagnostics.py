"""A PNG of a run's diagnostics over time: time step, solver iterations, density error,
kinetic energy (whichever the Sequence recorded). matplotlib with the Agg canvas only."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from embrun.io.atomic import atomic_path
from embrun.io.sequence import Sequence

# (title, y label, [(key, legend)], x key, log scale)
PANELS = [
    ("Time step", "dt [s]", [("dt", "dt")], "time", True),
    ("Solver iterations", "iterations", [("pressure_iterations", "pressure"),
                                         ("divergence_iterations", "divergence")], "time", False),
    ("Density error", "relative error", [("density_error", "density error")], "time", True),
    ("Kinetic energy", "E_kin [J]", [("kinetic_energy", "kinetic energy")], "frame_time", False),
]


def plot_diagnostics(seq: Sequence, path: str | Path) -> Path:
    """Write the diagnostics figure of ``seq`` to ``path`` (atomic); return ``path``."""
    from matplotlib.figure import Figure

    diag = seq.diagnostics()
    panels = [p for p in PANELS if any(k in diag and len(diag[k]) for k, _ in p[2])]
    fig = Figure(figsize=(10, 2.6 * max(1, (len(panels) + 1) // 2)), dpi=100)
    if not panels:
        fig.text(0.5, 0.5, f"no diagnostics recorded in {seq.path}", ha="center")
    cols = 2 if len(panels) > 1 else 1
    rows = max(1, (len(panels) + cols - 1) // cols)
    for n, (title, ylabel, series, xkey, log) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, n + 1)
        for key, legend in series:
            if key not in diag:
                continue
            y = np.asarray(diag[key], dtype=np.float64)
            x = np.asarray(diag.get(xkey, np.arange(len(y))), dtype=np.float64)
            if len(x) != len(y):
                x = np.arange(len(y))
            ax.plot(x, y, lw=1.0, label=legend)
        if log and np.all(np.concatenate([np.asarray(diag[k]) for k, _ in series
                                          if k in diag]) > 0):
            ax.set_yscale("log")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if len(series) > 1:
            ax.legend(fontsize=8)
    fig.suptitle(f"{seq.meta.get('solver', '')} - {seq.path.name}", fontsize=11)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path
