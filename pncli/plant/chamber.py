"""Head chambers and their 3-port valves: mass and energy balance, port flows.

Each cylinder's head chamber is filled from the supply when its valve is open and
vented to the atmosphere otherwise; the flow may reverse through either port.  The flow
law is ISO 6358 (:mod:`pncli.pneumatics`); the chamber obeys the open-system first law
for an ideal gas with heat transfer to the wall.

:func:`chamber_rates` is the readable form (tests, docs).  The right-hand side
(:mod:`pncli.plant.rhs`) uses the same physics in the fast form below: the port
constants hoisted out of the leg loop (:func:`port_constants`), the choked outflow
written with ``sqrt(T0 T)`` (no division).  Those helpers are inlined into their caller
and take its floating-point flags.
"""

import numpy as np
from numba import njit

from pncli.plant.layout import P
from pncli.pneumatics import CP, CV, R_GAS, RHO0, T0, iso6358_flow, orifice_flow

__all__ = ["chamber_rates", "port_constants", "valve_flow", "temperature_rate", "chamber_flows"]


@njit(cache=True)
def _port_flow(p1, T1, p2, T2, C, b, r_lam):
    """Signed mass flow from side 1 to side 2 and the temperature of the flowing gas."""
    if p1 >= p2:
        return iso6358_flow(p1, p2, T1, C, b, r_lam), T1
    return -iso6358_flow(p2, p1, T2, C, b, r_lam), T2


@njit(cache=True)
def chamber_rates(m_air, T, V, Vd, valve_open, prm):
    """Mass and energy balance of one head chamber (open-system first law, ideal gas).

    ``dm/dt = q``; ``m c_v dT/dt = q_in (c_p T_in - c_v T) - q_out R T - p dV/dt + h A_w (T_w - T)``
    with ``p = m R T / V``.  The 3-port valve connects the chamber to the supply when
    open, to the exhaust otherwise; flow may reverse through either port.

    Returns ``(q, dT/dt, q_in_supply, q_out_exhaust)`` (kg/s, K/s).
    """
    p = m_air * R_GAS * T / V
    if valve_open > 0:
        q, Tq = _port_flow(prm[P.PS], prm[P.TS], p, T, prm[P.CS], prm[P.BS], prm[P.RLAM])
        q_in, q_out = q, 0.0
    else:
        q, Tq = _port_flow(p, T, prm[P.PA], prm[P.TS], prm[P.CE], prm[P.BE], prm[P.RLAM])
        q = -q
        q_in, q_out = 0.0, -q
    Qw = prm[P.HT] * prm[P.WALLA] * (prm[P.TWALL] - T)
    if q > 0:
        e_in = q * (CP * Tq - CV * T)
    else:
        e_in = q * R_GAS * T
    dT = (e_in - p * Vd + Qw) / (m_air * CV)
    return q, dT, q_in, q_out


@njit(inline="always")
def port_constants(prm):
    """Constants of the supply and exhaust ports for :func:`valve_flow` (once per evaluation).

    Returns ``(bs, be, inv_1mbs, inv_1mbe, klam_s, klam_e, crho_s, crho_e, inv_ps, inv_pa,
    qc_supply, qc_atm)``: critical ratios, ``1 / (1 - b)``, the laminar slopes, ``C rho0``,
    the reciprocal supply and atmospheric pressures, and the choked inflows from the
    supply and from the atmosphere.
    """
    ps, pa, Ts, r_lam = prm[P.PS], prm[P.PA], prm[P.TS], prm[P.RLAM]
    bs, be = prm[P.BS], prm[P.BE]
    inv_1mbs = 1.0 / (1.0 - bs)
    inv_1mbe = 1.0 / (1.0 - be)
    xs = (r_lam - bs) * inv_1mbs
    xe = (r_lam - be) * inv_1mbe
    inv_1mrl = 1.0 / (1.0 - r_lam)
    klam_s = np.sqrt(1.0 - xs * xs) * inv_1mrl
    klam_e = np.sqrt(1.0 - xe * xe) * inv_1mrl
    crho_s = prm[P.CS] * RHO0
    crho_e = prm[P.CE] * RHO0
    qc_supply = crho_s * ps * np.sqrt(T0 / Ts)   # supply -> chamber, choked
    qc_atm = crho_e * pa * np.sqrt(T0 / Ts)      # atmosphere -> chamber, choked
    return bs, be, inv_1mbs, inv_1mbe, klam_s, klam_e, crho_s, crho_e, 1.0 / ps, 1.0 / pa, qc_supply, qc_atm


@njit(inline="always")
def valve_flow(is_open, p, mR_V, T, ps, pa, Ts, r_lam, pc):
    """Mass flow into one chamber at pressure ``p = mR_V T`` (as :func:`chamber_rates`).

    ``pc`` is the tuple of :func:`port_constants`.  The flow out of the chamber is choked
    at ``C rho0 p sqrt(T0 / T) = C rho0 (m R / V) sqrt(T0 T)``.  Returns ``(q, T_q,
    q_in_supply, q_out_exhaust)``: the net inflow (kg/s), the temperature of the gas
    that flows, and the flows through the supply and exhaust ports.
    """
    bs, be, inv_1mbs, inv_1mbe, klam_s, klam_e, crho_s, crho_e, inv_ps, inv_pa, qc_supply, qc_atm = pc
    if is_open > 0:
        if ps >= p:
            q = orifice_flow(ps, p * inv_ps, qc_supply, bs, inv_1mbs, klam_s, r_lam)
            Tq = Ts
        else:
            q = -orifice_flow(p, ps / p, crho_s * mR_V * np.sqrt(T0 * T), bs, inv_1mbs, klam_s, r_lam)
            Tq = T
        return q, Tq, q, 0.0
    if p >= pa:
        q = -orifice_flow(p, pa / p, crho_e * mR_V * np.sqrt(T0 * T), be, inv_1mbe, klam_e, r_lam)
        Tq = T
    else:
        q = orifice_flow(pa, p * inv_pa, qc_atm, be, inv_1mbe, klam_e, r_lam)
        Tq = Ts
    return q, Tq, 0.0, -q


@njit(inline="always")
def temperature_rate(q, Tq, T, p, Vdot, m_air, hA, Twall):
    """``dT/dt`` of a chamber (the energy balance of :func:`chamber_rates`), ``Vdot = dV/dt``."""
    Qw = hA * (Twall - T)
    if q > 0:
        e_in = q * (CP * Tq - CV * T)
    else:
        e_in = q * R_GAS * T
    return (e_in - p * Vdot + Qw) / (m_air * CV)


@njit(inline="always")
def chamber_flows(is_open, p, mR_V, T, m_air, Vdot, ps, pa, Ts, r_lam, pc, hA, Twall):
    """:func:`valve_flow` and :func:`temperature_rate` of one chamber: ``(q, dT/dt, q_in_supply, q_out_exhaust)``."""
    q, Tq, q_in, q_out = valve_flow(is_open, p, mR_V, T, ps, pa, Ts, r_lam, pc)
    return q, temperature_rate(q, Tq, T, p, Vdot, m_air, hA, Twall), q_in, q_out
