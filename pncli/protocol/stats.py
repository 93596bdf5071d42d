"""Timing statistics of the host loop: sample-to-command latency, misses, losses.

All times are host wall-clock (``time.perf_counter``).  Latency is measured from the
moment the bytes completing a SAMPLE were read to the moment the COMMAND answering it
was written to the port, i.e. it includes the caller's controller.
"""

from __future__ import annotations

from array import array

import numpy as np

__all__ = ["LatencyRecorder", "summarize_ms"]


def summarize_ms(values_s) -> dict:
    """Median, 99th percentile and maximum of durations (s), in ms (``None`` if empty)."""
    v = np.frombuffer(values_s, dtype=float) if isinstance(values_s, array) else np.asarray(values_s, float)
    if v.size == 0:
        return {"median": None, "p99": None, "max": None, "n": 0}
    return {"median": float(np.median(v) * 1e3), "p99": float(np.percentile(v, 99) * 1e3),
            "max": float(v.max() * 1e3), "n": int(v.size)}


class LatencyRecorder:
    """Append-only store of durations in seconds (8 bytes each; 1 h at 100 Hz is 2.9 MB)."""

    def __init__(self):
        self.values = array("d")

    def add(self, seconds: float) -> None:
        self.values.append(seconds)

    def __len__(self) -> int:
        return len(self.values)

    def summary_ms(self) -> dict:
        return summarize_ms(self.values)
