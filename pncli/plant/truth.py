"""The simulated rig's ground truth vectors of one period in one compiled call.

For the record and for evaluation only (:meth:`pncli.plant.rig.SimulatedRig.truth`): a
real rig has none of it, and no controller or estimator reads it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["truth_rows", "TRUTH_ROWS"]

#: the rows of :func:`truth_rows`, in order
TRUTH_ROWS = ("h", "h_dot", "rod_m", "rod_velocity_m_per_s", "pressure_Pa", "temperature_K", "air_mass_kg",
              "mdot_in_kg_per_s", "mdot_out_kg_per_s", "valve_open_fraction")


@njit(cache=True)
def truth_rows(x, rod, rodv, pg, flows_in, flows_out, open_time, period_s, out):
    """The truth vectors into ``out`` (10, 6), rows :data:`TRUTH_ROWS`, from the plant state ``x``.

    ``h_dot`` is ``[v, E⁻¹ ω]``: the roll-pitch-yaw rates of the world angular velocity
    ``ω = E [φ̇, θ̇, ψ̇]`` (:func:`pncli.kinematics._kernels.rpy_rate_matrix`), solved in
    closed form: ``cθ φ̇ = cψ ωx + sψ ωy``, ``θ̇ = −sψ ωx + cψ ωy``, ``ψ̇ = ωz + sθ φ̇``.
    """
    theta, psi = x[4], x[5]
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    wx, wy, wz = x[9], x[10], x[11]
    for i in range(6):
        out[0, i] = x[i]
    for i in range(3):
        out[1, i] = x[6 + i]
    phid = (cp * wx + sp * wy) / ct
    out[1, 3] = phid
    out[1, 4] = -sp * wx + cp * wy
    out[1, 5] = wz + st * phid
    for i in range(6):
        out[2, i] = rod[i]
        out[3, i] = rodv[i]
        out[4, i] = pg[i]
        out[5, i] = x[18 + i]
        out[6, i] = x[12 + i]
        out[7, i] = flows_in[i]
        out[8, i] = flows_out[i]
        out[9, i] = open_time[i] / period_s
