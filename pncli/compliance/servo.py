"""The position servo's own compliance, and the part of it the display cancels (ours).

Eq. 6 (with the ``G_r⁻¹`` of the reconstruction notes) and Eq. 11 give Eq. 12.b; per
translational axis ``i``, with ``L_i = I_mp (JᵀJ)_ii C1_i`` the servo's impedance::

    F_m = R_i (−G_r⁻¹ H),   R_i = 1 / (K_i⁻¹ + L_i⁻¹)

so the servo's compliance ``L_i⁻¹`` is in series with the one displayed.  At low frequency
``I_mp ≈ K_imp/s`` and ``C1 ≈ ω_n/(2ζ)``, so ``L_i⁻¹ ≈ τ_i s`` with
``τ_i = 2ζ_i / (K_imp (JᵀJ)_ii ω_n,i)``: a displacement proportional to the *rate* of the force.
While the force rises the platform gives way by ``τ_i dF/dt`` more than ``K⁻¹F`` (the display is
soft while loading, right while holding); with the paper's numbers and K_d = 5 N/mm this is most
of the displacement of a 3 s press (docs/compliance.md).

pncli's display adds to Eq. 11 the term that cancels a fraction ``γ`` of it::

    H_d = H_r − K⁻¹ F_m + γ C_s F_m,   C_s = τ s / (1 + T_f s)

(``γ = 0`` is the paper's Eq. 11), which makes Eq. 12.b
``R_i = 1 / (K_i⁻¹ + L_i⁻¹ − γ C_s,i)``.  ``T_f`` filters the derivative of the estimated force.
``K_imp`` is the calibration's (what the rig was identified to have), never the simulator's.
"""

from __future__ import annotations

import numpy as np

__all__ = ["servo_compliance_rate", "compensation_tf", "r_with_compensation"]


def servo_compliance_rate(K_imp_N_per_m: float, jtj_ii, wn_rad_per_s, zeta):
    """``τ_i = 2ζ_i / (K_imp (JᵀJ)_ii ω_n,i)`` (m per N/s): ``L_i⁻¹ ≈ τ_i s``; per axis, elementwise."""
    return 2.0 * zeta / (K_imp_N_per_m * jtj_ii * wn_rad_per_s)


def compensation_tf(gamma: float, tau, T_f_s: float) -> list:
    """``γ C_s = γ τ_i s / (1 + T_f s)`` per axis, as (num, den) in descending powers of s."""
    return [([gamma * t, 0.0], [T_f_s, 1.0]) for t in np.asarray(tau, float)]


def r_with_compensation(L, K_axis: float, gamma: float, tau_axis: float, T_f_s: float, s):
    """Eq. 12.b's entry with the compensation: ``1 / (K⁻¹ + L⁻¹ − γ C_s)`` (N/m)."""
    Cs = tau_axis * s / (1 + T_f_s * s)
    return 1.0 / (1.0 / K_axis + 1.0 / L - gamma * Cs)
