"""The link impedance ``I_mp``: Eq. 4 from the controller, Eq. 17 and its least-squares fit.

Eq. 3 states ``F_e = I_mp (sL_d - sL)`` per link.  Two models of ``I_mp``:

- **Eq. 4**, ``I_mp = A G_p C2 (1 - Q G_p)^-1``, computed here from the controller's own
  parameters with ``G_p = 1/(1 + T_p s)``, ``Q = 1/(1 + T_q s)`` and the realised phase
  lead ``C2 = (m_n s + b_n)(1 + T_p s) / (A (1 + T_c s)^2)`` (``pncli/control/blocks.py``).
  For ``T_c -> 0`` (reconstruction notes §2)::

      I_mp = b_n/(T_q + T_p) (1 + (m_n/b_n) s)(1 + T_q s)(1 + T_p s) / (s (1 + T_1 s)),
      T_1  = T_q T_p / (T_q + T_p)

- **Eq. 17**, the paper's approximation ``I_mp = K_i (1 + T_2 s)^2 / (s (1 + T_1 s))``
  with ``K_i = 4.6e2`` (the paper prints the unit "Ns/m"; as ``K_i / s`` is an
  impedance in N s/m, ``K_i`` is a stiffness in N/m), ``T_2 = 0.047`` s and ``T_1``
  "enough small only to guarantee a proper characteristic".

A useful identity: well above ``1/T_2`` and below ``1/T_1`` Eq. 17 behaves as a mass
``K_i T_2^2`` (the paper's numbers give 1.02 kg), and Eq. 4 tends to ``m_n s``.  So
fitting Eq. 17 to Eq. 4 over a band reaching above ``1/(2 pi T_2)`` gives
``K_i T_2^2 ~ m_n``; and a *measured* link shows that mass only where the disturbance
observer imposes the nominal model (``|Q| ~ 1``), see docs/identify.md.

:func:`fit_eq17` fits ``K_i`` and ``T_2`` (``T_1`` fixed) to a complex response by
least squares on the complex logarithm, ``log(I_fit / I)``: its real part is the gain
error in nepers, its imaginary part the phase error in radians, so gain and phase are
weighed alike and every line counts the same whatever its magnitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from pncli.errors import PncliError

__all__ = ["PAPER_K_I", "PAPER_T2_S", "eq4_impedance", "eq17_impedance", "eq4_analytic", "Eq17Fit",
           "fit_eq17", "model_eq17"]

#: Eq. 17 as printed in the paper (§4.2).
PAPER_K_I = 4.6e2
PAPER_T2_S = 0.047


def _s(freqs_hz):
    return 2j * np.pi * np.asarray(freqs_hz, float)


def eq4_impedance(freqs_hz, cp, Gp=None) -> np.ndarray:
    """Eq. 4, ``A G_p C2 / (1 - Q G_p)``, from controller parameters ``cp`` (N s/m, complex).

    Parameters
    ----------
    freqs_hz : array_like
    cp : ControllerParams
        Uses ``m_n_kg``, ``b_n_N_s_per_m``, ``T_q_s``, ``T_p_s``, ``T_c_s``, ``area_m2``.
    Gp : array_like or None
        The pressure loop's response at ``freqs_hz``; default the design model
        ``1/(1 + T_p s)``.  Pass a measured one to see what Eq. 4 predicts with it.
    """
    s = _s(freqs_hz)
    Gp = 1.0 / (1.0 + cp.T_p_s * s) if Gp is None else np.asarray(Gp, complex)
    Q = 1.0 / (1.0 + cp.T_q_s * s)
    C2 = (cp.m_n_kg * s + cp.b_n_N_s_per_m) * (1.0 + cp.T_p_s * s) / (cp.area_m2 * (1.0 + cp.T_c_s * s) ** 2)
    return cp.area_m2 * Gp * C2 / (1.0 - Q * Gp)


def eq17_impedance(freqs_hz, K_i: float, T2_s: float, T1_s: float) -> np.ndarray:
    """Eq. 17, ``K_i (1 + T_2 s)^2 / (s (1 + T_1 s))`` (N s/m, complex)."""
    s = _s(freqs_hz)
    return K_i * (1.0 + T2_s * s) ** 2 / (s * (1.0 + T1_s * s))


def eq4_analytic(cp) -> dict:
    """The closed form of Eq. 4 (``T_c -> 0``): gain, zeros and pole (reconstruction §2).

    Returns
    -------
    dict
        ``K_i`` = ``b_n/(T_q + T_p)`` (N/m), ``T_q_s``, ``T_mech_s`` = ``m_n/b_n``,
        ``T_p_s``, ``T_1_s`` = ``T_q T_p/(T_q + T_p)`` and ``m_n_kg`` (the high-frequency mass).
    """
    Tq, Tp = cp.T_q_s, cp.T_p_s
    return {"K_i": cp.b_n_N_s_per_m / (Tq + Tp), "T_q_s": Tq, "T_mech_s": cp.m_n_kg / cp.b_n_N_s_per_m,
            "T_p_s": Tp, "T_1_s": Tq * Tp / (Tq + Tp), "m_n_kg": cp.m_n_kg}


@dataclass(frozen=True)
class Eq17Fit:
    """Result of :func:`fit_eq17`.

    Attributes
    ----------
    K_i : float
        N/m (the paper prints "Ns/m").
    T2_s, T1_s : float
        ``T_2`` fitted, ``T_1`` fixed, s.
    rms_db : float
        RMS gain error of the fit over the lines, dB.
    rms_deg : float
        RMS phase error of the fit over the lines, degrees.
    """

    K_i: float
    T2_s: float
    T1_s: float
    rms_db: float
    rms_deg: float

    def __call__(self, freqs_hz) -> np.ndarray:
        return eq17_impedance(freqs_hz, self.K_i, self.T2_s, self.T1_s)


def fit_eq17(freqs_hz, I, T1_s: float, weights=None) -> Eq17Fit:
    """Fit Eq. 17 (``K_i``, ``T_2``; ``T_1`` fixed) to a complex impedance.

    Least squares on ``w * log(I_fit / I)`` (real and imaginary parts stacked); the
    weights ``w`` default to 1 (e.g. pass ``sqrt(coherence)``).

    Parameters
    ----------
    freqs_hz : array_like
    I : array_like, complex
        Impedance at the lines, N s/m.
    T1_s : float
        Fixed pole of Eq. 17, s.
    weights : array_like or None

    Raises
    ------
    PncliError
        Fewer than 3 finite lines or a failed fit.
    """
    f = np.asarray(freqs_hz, float)
    I = np.asarray(I, complex)
    w = np.ones_like(f) if weights is None else np.asarray(weights, float)
    ok = np.isfinite(I) & (np.abs(I) > 0) & np.isfinite(w) & (w > 0)
    if ok.sum() < 3:
        raise PncliError(f"Eq. 17 fit: only {int(ok.sum())} usable lines (need 3)")
    f, I, w = f[ok], I[ok], w[ok]
    # start: K_i from the lowest line (where Eq. 17 ~ K_i / s), T_2 = 0.03 s
    K0 = float(np.abs(I[0]) * 2 * np.pi * f[0])

    def res(x):
        K, T2 = np.exp(x)
        r = np.log(eq17_impedance(f, K, T2, T1_s) / I)
        # unwrap the phase error into (-pi, pi]
        return np.concatenate([w * r.real, w * np.angle(np.exp(1j * r.imag))])

    best = None
    for T20 in (0.01, 0.03, 0.08):
        sol = least_squares(res, np.log([K0, T20]), method="lm", xtol=1e-12, ftol=1e-12)
        if best is None or sol.cost < best.cost:
            best = sol
    if not best.success and best.status <= 0:
        raise PncliError(f"Eq. 17 fit failed: {best.message}")
    K, T2 = np.exp(best.x)
    r = np.log(eq17_impedance(f, K, T2, T1_s) / I)
    rms_db = float(np.sqrt(np.mean((20 / np.log(10) * r.real) ** 2)))
    rms_deg = float(np.degrees(np.sqrt(np.mean(np.angle(np.exp(1j * r.imag)) ** 2))))
    return Eq17Fit(K_i=float(K), T2_s=float(T2), T1_s=float(T1_s), rms_db=rms_db, rms_deg=rms_deg)


def model_eq17(cp, fmin_hz: float, fmax_hz: float, T1_s: float, n_lines: int = 40) -> Eq17Fit:
    """Eq. 17 fitted to Eq. 4 of controller ``cp`` on log-spaced lines over the band.

    This gives ``K_i_model`` and ``T2_model``, the numbers to compare with the
    identified ones and with the paper's.
    """
    f = np.geomspace(fmin_hz, fmax_hz, n_lines)
    return fit_eq17(f, eq4_impedance(f, cp), T1_s)
