"""Shared figure style (one place for sizes, fonts and the headless backend)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plt", "new_figure", "save"]

plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3, "figure.dpi": 110,
                     "savefig.bbox": "tight"})


def new_figure(rows: int, cols: int = 1, w: float = 6.4, h_per_row: float = 2.0, **kw):
    """A figure of ``rows x cols`` panels, ``h_per_row`` inches each, constrained layout."""
    kw.setdefault("layout", "constrained")
    return plt.subplots(rows, cols, figsize=(w, max(2.4, h_per_row * rows)), squeeze=False, **kw)


def save(fig, path) -> str:
    fig.savefig(path)
    plt.close(fig)
    return str(path)
