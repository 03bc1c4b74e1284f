"""Validation data shipped with embrun, so that the tests run from a bare checkout or an
installed wheel.

``data/dam_break_front.csv``: the surge front of a collapsing liquid column from
J. C. Martin and W. J. Moyce, "An Experimental Study of the Collapse of Liquid Columns on a
Rigid Horizontal Plane", Phil. Trans. R. Soc. Lond. A 244 (1952) 312-324, Figure 3, case
n^2 = 2 (column height = 2 x base width a). The file's header carries the citation.
"""

from __future__ import annotations

from importlib import resources

import numpy as np

__all__ = ["martin_moyce"]


def martin_moyce() -> np.ndarray:
    """Martin & Moyce (1952) surge front, n^2 = 2, as rows (T, Z): T = t sqrt(2 g / a) the
    dimensionless time, Z = z / a the front's distance from the back wall over the base width
    (Z = 1 at T = 0). Comment lines (#) and the column header are skipped."""
    text = resources.files(__name__).joinpath("data", "dam_break_front.csv").read_text(encoding="utf-8")
    rows = [line.split(",") for line in text.splitlines() if line[:1].isdigit()]
    return np.asarray(rows, dtype=np.float64)
