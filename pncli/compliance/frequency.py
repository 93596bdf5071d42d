"""Fig. 7: the frequency characteristic of R (Eq. 12.b) per axis, model and measurement.

Model, per translational axis ``i`` (the diagonal of Eq. 12.b)::

    R_i = I_mp (JᵀJ)_ii C1_i / (1 + I_mp (JᵀJ)_ii C1_i / K_i)

with ``I_mp`` the calibration's Eq. 17 and ``C1_i = ω_n²/(s + 2ζω_n)``; its static gain is
``K_i``.  Measured: with ``H_r = 0`` Eq. 12.a gives ``F_m = −R G_r⁻¹ H``, so
``R = −F_m G_r / H`` from the finger's force (sensor) and the measured hand vector.
"""

from __future__ import annotations

import numpy as np

from pncli.compliance.servo import r_with_compensation, reference_lag_s, servo_compliance_rate

__all__ = ["r_model", "eq17"]


def eq17(s, K_i: float, T_2: float, T_1: float):
    """Eq. 17: ``I_mp = K_i (1 + T_2 s)² / (s (1 + T_1 s))`` (N s/m)."""
    return K_i * (1 + T_2 * s) ** 2 / (s * (1 + T_1 * s))


def r_model(f_hz, imp: tuple[float, float, float], jtj_ii: float, wn: float, zeta: float, K_axis: float,
            gamma: float = 0.0, T_f_s: float = 0.1, rho: float = 0.0, T_d_s: float = 0.0):
    """Eq. 12.b's diagonal entry for one axis at ``f_hz`` (complex, N/m).

    ``gamma > 0``, ``rho > 0``: with the display's servo-compliance compensation and the lead on
    Eq. 11's displacement (:mod:`pncli.compliance.servo`); both 0 is the paper's ``L / (1 + L/K)``.
    ``T_d_s``: the servo's measured lag behind its reference model (0: Eq. 12.b's ideal servo).
    """
    s = 2j * np.pi * np.asarray(f_hz, float)
    L = eq17(s, *imp) * jtj_ii * wn * wn / (s + 2 * zeta * wn)
    return r_with_compensation(L, K_axis, gamma, servo_compliance_rate(imp[0], jtj_ii, wn, zeta), T_f_s, s,
                               rho, float(reference_lag_s(wn, zeta)), T_d_s)
