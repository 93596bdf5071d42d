"""Time series of any length drawn from a fixed number of points: min/max per bucket.

A figure is some 800 pixels wide, so a run of an hour (360 000 samples a line) draws
the same picture from the minimum and the maximum of each bucket of samples as from
every sample.  :class:`MinMaxDecimator` takes the samples block by block (as
:meth:`pncli.recorder.RecordReader.iter_arrays` reads them) and keeps two points per
bucket, so that the memory a figure needs does not grow with the run.  A series of at
most ``max_points`` samples is kept as it is.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MinMaxDecimator", "bucket_size", "MAX_POINTS"]

#: Samples a line keeps as they are; beyond, buckets of ``bucket_size`` samples.
MAX_POINTS = 4000


def bucket_size(n_samples: int, max_points: int = MAX_POINTS) -> int:
    """Samples per bucket so that ``n_samples`` give at most ``max_points`` points (1: all)."""
    return 1 if n_samples <= max_points else int(math.ceil(2 * n_samples / max_points))


class MinMaxDecimator:
    """Keeps, of each bucket of ``k`` consecutive samples, the minimum and the maximum of
    every column (at the bucket's first and last time); ``k = 1`` keeps every sample.

    Parameters
    ----------
    k : int
        Samples per bucket (:func:`bucket_size`).
    """

    def __init__(self, k: int):
        self.k = max(1, int(k))
        self._t: list = []
        self._y: list = []
        self._rest_t = None
        self._rest_y = None

    def add(self, t, y) -> None:
        """Append samples: times ``t`` (n,), values ``y`` (n, m) or (n,)."""
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        if y.ndim == 1:
            y = y[:, None]
        if self._rest_t is not None:
            t = np.concatenate([self._rest_t, t])
            y = np.concatenate([self._rest_y, y])
            self._rest_t = self._rest_y = None
        if self.k == 1:
            self._t.append(t)
            self._y.append(y)
            return
        n = len(t) // self.k * self.k
        if n < len(t):
            self._rest_t, self._rest_y = t[n:], y[n:]
        if n:
            tb = t[:n].reshape(-1, self.k)
            yb = y[:n].reshape(-1, self.k, y.shape[1])
            self._emit(tb[:, 0], tb[:, -1], np.nanmin(yb, axis=1), np.nanmax(yb, axis=1))

    def _emit(self, t0, t1, lo, hi) -> None:
        tt = np.empty(2 * len(t0))
        tt[0::2], tt[1::2] = t0, t1
        yy = np.empty((2 * len(t0), lo.shape[1]))
        yy[0::2], yy[1::2] = lo, hi
        self._t.append(tt)
        self._y.append(yy)

    def result(self, columns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The kept points: times (p,) and values (p, m) (a last, partial bucket included)."""
        if self._rest_t is not None and len(self._rest_t):
            t, y = self._rest_t, self._rest_y
            self._rest_t = self._rest_y = None
            if self.k == 1:
                self._t.append(t)
                self._y.append(y)
            else:
                self._emit(t[:1], t[-1:], np.nanmin(y, axis=0)[None], np.nanmax(y, axis=0)[None])
        if not self._t:
            return np.zeros(0), np.zeros((0, columns or 0))
        return np.concatenate(self._t), np.concatenate(self._y)
