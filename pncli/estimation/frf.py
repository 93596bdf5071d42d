"""Multisine excitation and the H1 frequency-response estimate with coherence.

The identification of Fig. 9(a) excites one link with a periodic multisine force and
reads, per period, the DFT of the input (the force sensor, ``F_e``) and of the output
(the velocity error ``sL_d - sL``) at the excited lines only.  With ``P`` periods:

- ``S_xx = mean |X_p|^2``, ``S_yy = mean |Y_p|^2``, ``S_xy = mean conj(X_p) Y_p``;
- ``H1 = S_xy / S_xx`` (output noise does not bias it; the force is the excitation);
- ``coherence = |S_xy|^2 / (S_xx S_yy)``, 1 for a noise-free linear time-invariant
  response, lower with noise, nonlinearity (friction) or drift.

``H1`` here is the *admittance* ``(sL_d - sL) / F_e``; the link impedance of Eq. 3 is
its inverse, ``I_mp = 1 / H1``.  Estimating the impedance as ``S_yx / S_yy`` instead
would put the noisy velocity in the denominator and bias ``|I_mp|`` low.

Because every line sits exactly on the DFT grid of one period (an integer number of
cycles per period) there is no leakage and no window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pncli.errors import PncliError

__all__ = ["Multisine", "design_multisine", "FRF", "h1_periodic"]


@dataclass(frozen=True)
class Multisine:
    """A periodic sum of equal-amplitude cosines with low-crest-factor phases.

    Attributes
    ----------
    freqs_hz : ndarray
        Excited frequencies, each an integer multiple of ``1 / period_s``.
    phases_rad : ndarray
        Phases (see :func:`_low_crest_phases`).
    amplitude_N : float
        Amplitude of each cosine (equal amplitudes).
    period_s : float
        Period of the signal.
    """

    freqs_hz: np.ndarray
    phases_rad: np.ndarray
    amplitude_N: float
    period_s: float

    def __call__(self, t):
        """Force at time ``t`` (s, scalar or array) since the start of the first period."""
        t = np.asarray(t, float)
        w = 2 * np.pi * self.freqs_hz
        return self.amplitude_N * np.cos(np.multiply.outer(t, w) + self.phases_rad).sum(axis=-1)

    @property
    def rms_N(self) -> float:
        """RMS over one period: ``amplitude * sqrt(K / 2)``."""
        return float(self.amplitude_N * np.sqrt(len(self.freqs_hz) / 2.0))

    def peak_N(self, dt: float = 1e-3) -> float:
        """Largest |force| over one period (sampled at ``dt``)."""
        t = np.arange(0.0, self.period_s, dt)
        return float(np.max(np.abs(self(t))))


def design_multisine(fmin_hz: float, fmax_hz: float, n_lines: int, period_s: float,
                     rms_N: float) -> Multisine:
    """Log-spaced lines from ``fmin_hz`` to ``fmax_hz`` rounded onto the ``1/period_s`` grid.

    Parameters
    ----------
    fmin_hz, fmax_hz : float
        Band edges; both are lines (after rounding to the grid).
    n_lines : int
        Requested number of lines; duplicates after rounding are dropped.
    period_s : float
        Period; the frequency resolution is ``1 / period_s``.
    rms_N : float
        RMS of the whole signal.

    Raises
    ------
    PncliError
        If the band is empty, or ``fmin_hz`` is below the resolution ``1 / period_s``.
    """
    df = 1.0 / period_s
    if not (0 < fmin_hz < fmax_hz):
        raise PncliError(f"fmin {fmin_hz:g} Hz must be > 0 and below fmax {fmax_hz:g} Hz")
    if fmin_hz < df - 1e-12:
        raise PncliError(f"fmin {fmin_hz:g} Hz is below the resolution 1/period = {df:g} Hz; "
                         "lengthen period_s")
    k = np.unique(np.round(np.geomspace(fmin_hz, fmax_hz, max(int(n_lines), 2)) / df).astype(int))
    k = k[k >= 1]
    K = len(k)
    phases = _low_crest_phases(k)
    amp = rms_N / np.sqrt(K / 2.0)
    return Multisine(freqs_hz=k * df, phases_rad=phases, amplitude_N=float(amp), period_s=float(period_s))


def _low_crest_phases(k: np.ndarray, n_iter: int = 200) -> np.ndarray:
    """Phases of equal-amplitude lines ``k`` (DFT bins) with a low crest factor.

    Schroeder's phases ``-pi j (j + 1) / K`` (a good start for a flat, linearly spaced
    spectrum), then the clip-and-restore iteration of Van der Ouderaa et al. (1988):
    clip the time signal at 0.9 of its peak, take the phases of the clipped signal's
    lines, restore the amplitudes; the phases with the lowest peak are kept.
    Deterministic (no random start).
    """
    K = len(k)
    n = max(8 * int(k.max()) + 1, 256)
    ph = -np.pi * np.arange(K) * (np.arange(K) + 1) / K
    best, best_cf = ph.copy(), np.inf
    for _ in range(n_iter):
        X = np.zeros(n // 2 + 1, complex)
        X[k] = np.exp(1j * ph)
        x = np.fft.irfft(X, n)
        peak = np.max(np.abs(x))
        cf = peak / np.sqrt(np.mean(x * x))
        if cf < best_cf:
            best, best_cf = ph.copy(), cf
        ph = np.angle(np.fft.rfft(np.clip(x, -0.9 * peak, 0.9 * peak))[k])
    return best


@dataclass(frozen=True)
class FRF:
    """An H1 estimate at the excited lines.

    Attributes
    ----------
    freqs_hz : ndarray
    H1 : ndarray, complex
        ``S_xy / S_xx`` (output over input).
    coherence : ndarray
        Ordinary coherence in [0, 1].
    Sxx, Syy : ndarray
        Auto spectra at the lines (per-period DFT magnitudes squared, averaged).
    Sxy : ndarray, complex
    n_periods : int
    """

    freqs_hz: np.ndarray
    H1: np.ndarray
    coherence: np.ndarray
    Sxx: np.ndarray
    Syy: np.ndarray
    Sxy: np.ndarray
    n_periods: int


def h1_periodic(x, y, dt: float, period_s: float, freqs_hz, start_index: int = 0,
                n_periods: int | None = None) -> FRF:
    """H1 estimate of ``y / x`` from whole periods of a periodic excitation.

    Parameters
    ----------
    x, y : array_like
        Input and output samples (same length, sample period ``dt``).
    dt : float
        Sample period, s.
    period_s : float
        Excitation period; must be an integer number of samples.
    freqs_hz : array_like
        Lines to evaluate; each must be a multiple of ``1 / period_s``.
    start_index : int
        First sample of the first analysed period.
    n_periods : int or None
        Periods to average (default: every whole period after ``start_index``).

    Raises
    ------
    PncliError
        Fewer than 2 whole periods, a line off the grid or above Nyquist, or a period
        that is not an integer number of samples.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if x.shape != y.shape or x.ndim != 1:
        raise PncliError("h1_periodic: x and y must be 1-D arrays of the same length")
    N = int(round(period_s / dt))
    if abs(N * dt - period_s) > 1e-9 * max(period_s, 1.0):
        raise PncliError(f"period {period_s:g} s is not an integer number of {dt:g} s samples")
    avail = (len(x) - start_index) // N
    P = avail if n_periods is None else min(int(n_periods), avail)
    if P < 2:
        raise PncliError(f"h1_periodic: need at least 2 whole periods, have {P}")
    f = np.asarray(freqs_hz, float)
    kk = f * period_s
    idx = np.round(kk).astype(int)
    if np.any(np.abs(kk - idx) > 1e-6) or np.any(idx < 1):
        raise PncliError("h1_periodic: every line must be a positive multiple of 1/period")
    if np.any(idx >= N // 2):
        raise PncliError(f"h1_periodic: a line is at or above the Nyquist frequency {0.5 / dt:g} Hz")
    seg = lambda s: s[start_index:start_index + P * N].reshape(P, N)  # noqa: E731
    xd = seg(x) - seg(x).mean(axis=1, keepdims=True)
    yd = seg(y) - seg(y).mean(axis=1, keepdims=True)
    X = np.fft.rfft(xd, axis=1)[:, idx]
    Y = np.fft.rfft(yd, axis=1)[:, idx]
    Sxx = np.mean(np.abs(X) ** 2, axis=0)
    Syy = np.mean(np.abs(Y) ** 2, axis=0)
    Sxy = np.mean(np.conj(X) * Y, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        H1 = Sxy / Sxx
        coh = np.abs(Sxy) ** 2 / (Sxx * Syy)
    return FRF(freqs_hz=f, H1=H1, coherence=np.clip(np.nan_to_num(coh), 0.0, 1.0), Sxx=Sxx, Syy=Syy,
               Sxy=Sxy, n_periods=P)
