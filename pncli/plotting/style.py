"""Shared figure style (one place for sizes, fonts, the headless backend and the output format)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plt", "new_figure", "save", "output", "FORMATS", "legend_outside", "measured_on"]

plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3, "figure.dpi": 110,
                     "savefig.bbox": "tight"})

#: Figure formats :func:`save` writes.
FORMATS = ("png", "pdf", "svg")
_OUTPUT = {"format": "png", "dpi": None}


@contextlib.contextmanager
def output(fmt: str = "png", dpi: float | None = None):
    """Within the block, :func:`save` writes ``fmt`` (png, pdf or svg) at ``dpi`` (raster
    resolution, dots per inch; default matplotlib's ``figure.dpi``, 110)."""
    if fmt not in FORMATS:
        raise ValueError(f"figure format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if dpi is not None and not dpi > 0:
        raise ValueError(f"dpi must be > 0, got {dpi!r}")
    old = dict(_OUTPUT)
    _OUTPUT.update(format=fmt, dpi=dpi)
    try:
        yield
    finally:
        _OUTPUT.update(old)


def new_figure(rows: int, cols: int = 1, w: float = 6.4, h_per_row: float = 2.0, **kw):
    """A figure of ``rows x cols`` panels, ``h_per_row`` inches each, constrained layout."""
    kw.setdefault("layout", "constrained")
    return plt.subplots(rows, cols, figsize=(w, max(2.4, h_per_row * rows)), squeeze=False, **kw)


def save(fig, path) -> str:
    """Write ``fig`` at ``path`` with the suffix of the current :func:`output` format; close it."""
    path = Path(path).with_suffix("." + _OUTPUT["format"])
    kw = {"dpi": _OUTPUT["dpi"]} if _OUTPUT["dpi"] else {}
    fig.savefig(path, **kw)
    plt.close(fig)
    return str(path)


def legend_outside(ax, **kw):
    """A legend to the right of ``ax``, outside the data (constrained layout makes room)."""
    kw.setdefault("fontsize", 7)
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kw)


def measured_on(run: dict | None) -> str:
    """``"measured on the rig"`` for a hardware record, ``"measured on the simulated rig"``
    for a simulated one (from the ``backend`` of the record's ``run`` metadata)."""
    backend = (run or {}).get("backend", "")
    return "measured on the simulated rig" if backend == "sim" else (
        "measured on the rig" if backend else "measured")
