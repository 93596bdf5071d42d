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

The servo also follows ``H_d`` only through its reference model: Eq. 12.a with ``H_r = 0`` gives
``H = −G_r (K⁻¹ + L⁻¹ − γ C_s) F_m``, and ``G_r ≈ 1 − T_r s`` with ``T_r = 2ζ/ω_n`` (0.25 s at
the paper's ω_n = 8 rad/s, ζ = 1) lags the displacement behind ``K⁻¹ F_m``.  To first order in
``s`` the displayed compliance is therefore ``K⁻¹ + ((1 − γ) τ − T_r K⁻¹) s``: the servo's
compliance makes a loading press soft in proportion to ``K`` (stiff axes, low contact points),
the reference model's lag makes it stiff whatever ``K`` (soft axes, high contact points).  Both
are cancelled by ``γ = 1`` and a lead of fraction ``ρ`` on Eq. 11's displacement::

    H_d = H_r − (1 + ρ C_r) K⁻¹ F_m + γ C_s F_m,   C_r = T_r s / (1 + T_f s)

which makes Eq. 12.b ``R_i = 1 / (K_i⁻¹ (1 + ρ C_r,i) + L_i⁻¹ − γ C_s,i)``.  ``ρ = γ = 1`` is the
first-order cancellation of both (derived, not tuned; docs/compliance.md shows the contact map).

The real servo follows ``G_r H_d`` a little late, ``T_d`` ≈ 30 ms on the paper preset (measured
by the step response, :func:`tracking_lag_s`, metric ``lag_behind_model_s``): the lead then
cancels ``T_r + T_d``, and Fig. 7's model delays the ``H_d`` path by ``e^(−s T_d)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["servo_compliance_rate", "compensation_tf", "reference_lag_s", "reference_lead_tf",
           "r_with_compensation", "tracking_lag_s"]


def servo_compliance_rate(K_imp_N_per_m: float, jtj_ii, wn_rad_per_s, zeta):
    """``τ_i = 2ζ_i / (K_imp (JᵀJ)_ii ω_n,i)`` (m per N/s): ``L_i⁻¹ ≈ τ_i s``; per axis, elementwise."""
    return 2.0 * zeta / (K_imp_N_per_m * jtj_ii * wn_rad_per_s)


def _filtered_rate_tf(gain: float, coeff_s, T_f_s: float) -> list:
    """``gain c_i s / (1 + T_f s)`` per axis ``i``, as (num, den) in descending powers of s: the
    form of both compensation terms (the derivative filtered by ``T_f``)."""
    return [([gain * c, 0.0], [T_f_s, 1.0]) for c in np.asarray(coeff_s, float)]


def compensation_tf(gamma: float, tau, T_f_s: float) -> list:
    """``γ C_s = γ τ_i s / (1 + T_f s)`` per axis, as (num, den) in descending powers of s."""
    return _filtered_rate_tf(gamma, tau, T_f_s)


def reference_lag_s(wn_rad_per_s, zeta):
    """``T_r = 2ζ/ω_n`` (s): the first-order lag of the reference model ``G_r`` (Eq. 1); elementwise."""
    return 2.0 * np.asarray(zeta, float) / np.asarray(wn_rad_per_s, float)


def reference_lead_tf(rho: float, T_r_s, T_f_s: float, T_d_s=0.0) -> list:
    """``ρ C_r = ρ (T_r + T_d) s / (1 + T_f s)`` per axis, as (num, den): the lead on Eq. 11's
    ``K⁻¹ F_m`` (``T_d``: the servo's measured lag behind its reference model)."""
    return _filtered_rate_tf(rho, np.asarray(T_r_s, float) + np.asarray(T_d_s, float), T_f_s)


def tracking_lag_s(t_s, h, h_model, max_lag_s: float = 0.1, resolution_s: float = 5e-4) -> float:
    """The delay ``T_d`` (s) that best aligns the measured ``h(t)`` with ``h_model(t − T_d)``.

    The servo follows its reference model ``G_r H_d`` (Eq. 1) with a lag that ``G_r`` does not
    hold (the pneumatic link, the sample-and-hold); a step response measures it (least squares
    over a grid, the record's own signals only).
    """
    t_s, h, h_model = (np.asarray(a, float) for a in (t_s, h, h_model))
    lags = np.arange(0.0, max_lag_s + resolution_s / 2, resolution_s)
    err = [np.mean((h - np.interp(t_s - d, t_s, h_model)) ** 2) for d in lags]
    return float(lags[int(np.argmin(err))])


def r_with_compensation(L, K_axis: float, gamma: float, tau_axis: float, T_f_s: float, s,
                        rho: float = 0.0, T_r_s: float = 0.0, T_d_s: float = 0.0):
    """Eq. 12.b's entry with the compensation and the servo's lag ``T_d`` behind ``G_r``:
    ``1 / (e^(−s T_d) (K⁻¹ (1 + ρ C_r) − γ C_s) + L⁻¹)`` (N/m); ``T_d = 0`` is Eq. 12.b's own."""
    Cs = tau_axis * s / (1 + T_f_s * s)
    Cr = (T_r_s + T_d_s) * s / (1 + T_f_s * s)
    return 1.0 / (np.exp(-s * T_d_s) * ((1.0 + rho * Cr) / K_axis - gamma * Cs) + 1.0 / L)
