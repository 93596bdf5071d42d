"""Compressible flow through a valve port: the ISO 6358 law, shared by plant and controller.

The simulated rig (:mod:`pncli.plant.chamber`) integrates it in every chamber; the
controller's nominal valve model (:mod:`pncli.control.valve`) inverts it with the
datasheet's conductance.  Both use this one implementation.

Air is an ideal gas with the constants below (SI).
"""

import numpy as np
from numba import njit

__all__ = ["R_GAS", "GAMMA", "CV", "CP", "RHO0", "T0", "iso6358_flow", "orifice_flow"]

R_GAS = 287.05      # J/(kg K), dry air
GAMMA = 1.4
CV = R_GAS / (GAMMA - 1.0)
CP = GAMMA * CV
RHO0 = 1.185        # kg/m^3, ISO 6358 reference density
T0 = 293.15         # K, ISO 6358 reference temperature


@njit(cache=True)
def iso6358_flow(p_up, p_dn, T_up, C, b, r_lam):
    """ISO 6358 mass flow (kg/s) from ``p_up`` to ``p_dn`` (absolute Pa), ``p_up >= p_dn``.

    Choked for ``r = p_dn/p_up <= b``: ``q = C rho0 p_up sqrt(T0/T_up)``; subsonic above,
    times ``sqrt(1 - ((r - b)/(1 - b))^2)``; linear in ``1 - r`` above ``r_lam`` so that the
    slope stays finite at ``r -> 1``.  Continuous at ``b`` and at ``r_lam``.
    """
    if p_up <= 0.0:
        return 0.0
    r = p_dn / p_up
    qc = C * RHO0 * p_up * np.sqrt(T0 / T_up)
    if r <= b:
        return qc
    if r < r_lam:
        x = (r - b) / (1.0 - b)
        return qc * np.sqrt(1.0 - x * x)
    x = (r_lam - b) / (1.0 - b)
    q_lam = qc * np.sqrt(1.0 - x * x)
    if r >= 1.0:
        return 0.0
    return q_lam * (1.0 - r) / (1.0 - r_lam)


@njit(cache=True, fastmath=True, error_model="numpy")
def orifice_flow(p_up, r, qc, b, inv_1mb, k_lam, r_lam):
    """:func:`iso6358_flow` given ``r = p_dn / p_up`` and the choked flow ``qc`` (fast form).

    ``inv_1mb = 1 / (1 - b)``, ``k_lam = sqrt(1 - ((r_lam - b)/(1 - b))^2) / (1 - r_lam)``
    are constants of the port (hoisted out of the plant's right-hand side).
    """
    if p_up <= 0.0:
        return 0.0
    if r <= b:
        return qc
    if r < r_lam:
        xx = (r - b) * inv_1mb
        return qc * np.sqrt(1.0 - xx * xx)
    if r >= 1.0:
        return 0.0
    return qc * k_lam * (1.0 - r)
