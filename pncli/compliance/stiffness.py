"""The stiffness of each axis from the desired stiffness K_d (paper Eq. 10, 13-16).

Eq. 13 fixes the ratio ``K_x : K_y : K_z = 1 : 1 : 4`` so that the three diagonal entries of
R (Eq. 12.b) have the same dynamics (``(JᵀJ)_zz ≈ 4.3 (JᵀJ)_xx``).  Two readings of the
magnitude are offered:

``paper-eq14``
    Eq. 10 literally: ``K_d = |K u|`` for the unit vector ``u(α, β)`` of the contact point,
    which is the force per unit displacement *along* ``u``; with Eq. 13 it gives Eq. 14-16,
    ``K_x = K_y = K_d / sqrt(1 + 15 sin² β)``, ``K_z = 4 K_x``.
``displacement-norm``
    Under Eq. 11 the platform does not move along ``u``: a force ``f u`` displaces it by
    ``K⁻¹ f u``.  The paper's own evaluation (Fig. 10(d): the desired force ``K_d |H_r − H|``
    against the sensor) asks ``K_d |K⁻¹ u| = 1``, i.e. with Eq. 13
    ``K_x = K_y = K_d sqrt(1 − (15/16) sin² β)``, ``K_z = 4 K_x``.  pncli's default
    (docs/compliance.md shows both).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["STIFFNESS_RULES", "axis_stiffness", "compliance_matrix", "unit_vector"]

STIFFNESS_RULES = ("displacement-norm", "paper-eq14")
RATIO = np.array([1.0, 1.0, 4.0])  # Eq. 13


def unit_vector(alpha_rad: float, beta_rad: float) -> np.ndarray:
    """Direction of the contact point (r, α, β) from the centre (Fig. 4)."""
    return np.array([math.cos(alpha_rad) * math.cos(beta_rad), math.sin(alpha_rad) * math.cos(beta_rad),
                     math.sin(beta_rad)])


def axis_stiffness(kd_N_per_m: float, beta_rad: float, rule: str = "displacement-norm") -> np.ndarray:
    """``[K_x, K_y, K_z]`` (N/m) for the desired stiffness ``K_d`` at elevation ``β``."""
    s2 = math.sin(beta_rad) ** 2
    if rule == "paper-eq14":
        k = kd_N_per_m / math.sqrt(1.0 + 15.0 * s2)          # Eq. 14, 15
    elif rule == "displacement-norm":
        k = kd_N_per_m * math.sqrt(1.0 - 15.0 / 16.0 * s2)
    else:
        raise ValueError(f"unknown stiffness rule {rule!r}; allowed: {', '.join(STIFFNESS_RULES)}")
    return k * RATIO                                           # Eq. 16: K_z = 4 K_x


def compliance_matrix(K_xyz: np.ndarray) -> np.ndarray:
    """``K⁻¹ = diag{K_x⁻¹, K_y⁻¹, K_z⁻¹, 0, 0, 0}`` of Eq. 11 (m/N)."""
    Kinv = np.zeros((6, 6))
    Kinv[0, 0], Kinv[1, 1], Kinv[2, 2] = 1.0 / np.asarray(K_xyz, float)
    return Kinv
