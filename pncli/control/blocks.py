"""Discrete-time linear blocks for the 10 ms control period.

Every block of Fig. 3 is a bank of independent SISO channels (one per axis or per
link, the paper's "one element of the diagonal matrix").  Each channel is a
continuous transfer function discretised by a stated method (:func:`discretise`), run
as a state-space recursion.  :meth:`DiagonalBlock.freqresp` gives the discrete
frequency response for the tests against ``scipy.signal``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from pncli.control.kernels import block_step

__all__ = ["discretise", "DiagonalBlock", "tf_first_order_lag", "tf_second_order", "tf_c1",
           "tf_q", "tf_q_nominal", "tf_c2"]


def discretise(num, den, dt: float, method: str):
    """Discretise ``num/den`` (continuous) with ``method`` (``zoh``, ``bilinear``, ...).

    Returns discrete state-space matrices ``(A, B, C, D)``.
    """
    A, B, C, D = signal.tf2ss(num, den)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), dt, method=method)
    return Ad, Bd, Cd, Dd


@dataclass(frozen=True)
class _Channel:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


class DiagonalBlock:
    """A bank of SISO discrete channels, ``y_i = G_i(z) u_i``.

    Parameters
    ----------
    tfs : list of (num, den)
        Continuous transfer function of each channel (coefficients in descending powers of s).
    dt : float
        Sample period, s.
    method : str
        Discretisation method passed to :func:`scipy.signal.cont2discrete`.
    name : str
        For messages and docs.
    """

    def __init__(self, tfs, dt: float, method: str, name: str = ""):
        self.name = name
        self.method = method
        self.dt = dt
        self.tfs = [(np.atleast_1d(np.asarray(n, float)), np.atleast_1d(np.asarray(d, float))) for n, d in tfs]
        chans = []
        for num, den in self.tfs:
            A, B, C, D = discretise(num, den, dt, method)
            chans.append(_Channel(A, B, C, D))
        self.order = max(c.A.shape[0] for c in chans)
        n = len(chans)
        k = self.order
        self.A = np.zeros((n, k, k))
        self.B = np.zeros((n, k))
        self.C = np.zeros((n, k))
        self.D = np.zeros(n)
        for i, c in enumerate(chans):
            m = c.A.shape[0]
            self.A[i, :m, :m] = c.A
            self.B[i, :m] = c.B[:, 0]
            self.C[i, :m] = c.C[0, :]
            self.D[i] = c.D[0, 0]
        #: the system matrix of each channel, ``[[A, B], [C, D]]`` (n, k + 1, k + 1):
        #: ``[x⁺; y] = S [x; u]``, what the compiled step reads
        self.S = np.zeros((n, k + 1, k + 1))
        self.S[:, :k, :k] = self.A
        self.S[:, :k, k] = self.B
        self.S[:, k, :k] = self.C
        self.S[:, k, k] = self.D
        #: the state (n, k), advanced in place
        self.x = np.zeros((n, k))

    @property
    def n(self) -> int:
        return len(self.tfs)

    def reset(self, u0=None) -> None:
        """Zero state, or the steady state for a constant input ``u0`` (where it exists)."""
        self.x[:] = 0.0
        if u0 is None:
            return
        u0 = np.broadcast_to(np.asarray(u0, float), (self.n,))
        for i in range(self.n):
            m = self.A.shape[1]
            M = np.eye(m) - self.A[i]
            try:
                self.x[i] = np.linalg.solve(M, self.B[i] * u0[i])
            except np.linalg.LinAlgError:
                self.x[i] = 0.0  # integrating channel: no steady state

    def step(self, u) -> np.ndarray:
        """Advance one sample with input ``u`` (n,); return the output (n,) (compiled)."""
        y = np.empty(self.n)
        block_step(self.S, self.x, np.ascontiguousarray(u, dtype=float), y)
        return y

    def step_reference(self, u) -> np.ndarray:
        """:meth:`step` in NumPy: ``y = C x + D u``, ``x⁺ = A x + B u`` per channel."""
        u = np.asarray(u, float)
        y = np.einsum("ij,ij->i", self.C, self.x) + self.D * u
        self.x[...] = np.einsum("ijk,ik->ij", self.A, self.x) + self.B * u[:, None]
        return y

    def output_now(self, u) -> np.ndarray:
        """The output :meth:`step` would give for ``u``, without advancing."""
        return np.einsum("ij,ij->i", self.C, self.x) + self.D * np.asarray(u, float)

    def freqresp(self, f_hz: np.ndarray, channel: int = 0) -> np.ndarray:
        """Discrete frequency response of one channel at ``f_hz``."""
        m = self.A.shape[1]
        z = np.exp(1j * 2 * np.pi * np.asarray(f_hz) * self.dt)
        A, B, C, D = self.A[channel], self.B[channel], self.C[channel], self.D[channel]
        return np.array([C @ np.linalg.solve(zi * np.eye(m) - A, B) + D for zi in z])

    @staticmethod
    def continuous_freqresp(num, den, f_hz) -> np.ndarray:
        _, H = signal.freqs(num, den, worN=2 * np.pi * np.asarray(f_hz))
        return H


# -- the paper's transfer functions ----------------------------------------------------
def tf_second_order(wn: float, zeta: float):
    """Eq. 1: ``G_r = wn^2 / (s^2 + 2 zeta wn s + wn^2)``."""
    return [wn * wn], [1.0, 2.0 * zeta * wn, wn * wn]


def tf_c1(wn: float, zeta: float):
    """``C1 = wn^2 / (s + 2 zeta wn)``: with an ideal velocity loop ``H/H_d = G_r`` (notes §2)."""
    return [wn * wn], [1.0, 2.0 * zeta * wn]


def tf_first_order_lag(T: float):
    return [1.0], [T, 1.0]


def tf_q(Tq: float):
    """Disturbance-observer filter ``Q = 1 / (1 + T_q s)``."""
    return tf_first_order_lag(Tq)


def tf_q_nominal(Tq: float, m_n: float, b_n: float):
    """``Q (m_n s + b_n)``: the observer's nominal-plant path on the link velocity (biproper)."""
    return [m_n, b_n], [Tq, 1.0]


def tf_c2(m_n: float, b_n: float, area: float, Tp: float, Tc: float):
    """Phase lead ``C2 = (m_n s + b_n)(1 + T_p s) / (A (1 + T_c s)^2)``.

    The exact inverse of ``A G_p / (m_n s + b_n)`` with ``G_p = 1/(1 + T_p s)`` is improper;
    the double pole at ``1/T_c`` (well above the loop bandwidth) makes it realisable.
    Output: pressure command, Pa, per link velocity, m/s.
    """
    num = np.polymul([m_n, b_n], [Tp, 1.0]) / area
    den = np.polymul([Tc, 1.0], [Tc, 1.0])
    return num, den
