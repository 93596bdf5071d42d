"""Provisional Eq. 3 link-force estimator (replaced by pncli.estimation once it lands)."""

from __future__ import annotations

import numpy as np

from pncli.control.blocks import DiagonalBlock

__all__ = ["Eq3Estimator"]


class Eq3Estimator:
    """``F_e = I_mp (sL_d − sL)`` per link with Eq. 17's I_mp, bilinear at 10 ms."""

    def __init__(self, K_i: float, T_2: float, T_1: float, dt: float):
        num = K_i * np.polymul([T_2, 1.0], [T_2, 1.0])
        den = np.polymul([1.0, 0.0], [T_1, 1.0])
        self.block = DiagonalBlock([(num, den)] * 6, dt, "bilinear", "I_mp (Eq. 17)")

    def __call__(self, sample, out) -> np.ndarray:
        return self.block.step(out.sl_d_m_per_s - out.sl_m_per_s)
