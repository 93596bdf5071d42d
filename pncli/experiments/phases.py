"""Reference trajectories shared by the experiments (the lift from rest to home)."""

from __future__ import annotations

import numpy as np

__all__ = ["lift_reference"]


def lift_reference(h0: np.ndarray, lift_s: float):
    """``H_r(t)``: a cosine blend from the resting pose ``h0`` to home over ``lift_s``."""
    h0 = np.asarray(h0, float).copy()

    def ref(t: float) -> np.ndarray:
        a = min(max(t / lift_s, 0.0), 1.0)
        return h0 * (0.5 + 0.5 * np.cos(np.pi * a))

    return ref
