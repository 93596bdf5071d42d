"""The plant's right-hand side: ``dx/dt`` of the 44-state model (layout: :mod:`pncli.plant.layout`).

Per leg: the leg's length and rate from the pose (``leg_vectors`` and ``twist_jacobian``
of :mod:`pncli.kinematics._kernels`, one leg at a time), the chamber's mass and energy
balance through its valve (:mod:`pncli.plant.chamber`), the seal's LuGre friction and
the end stops (:mod:`pncli.plant.friction`), and the axial leg force.  Then the platform
(:mod:`pncli.plant.platform`): the wrench, the finger's pad, the mass matrix solved for
the accelerations, and the roll-pitch-yaw rates.

:func:`rhs` is the callable form (Python, the reference integrator, tests);
:func:`rhs_body` is inlined (numba IR) into the integrator's single call site.
"""

import numpy as np
from numba import njit

from pncli.kinematics._kernels import rot_rpy_into
from pncli.plant.chamber import port_constants, temperature_rate, valve_flow
from pncli.plant.friction import end_stop_force, lugre
from pncli.plant.layout import P, X
from pncli.plant.platform import (inertia_about_origin, pad_force, platform_wrench, rpy_rates,
                                  solve_accelerations)
from pncli.pneumatics import R_GAS

__all__ = ["rhs", "rhs_body", "make_workspace"]


@njit(cache=True)
def make_workspace():
    """Scratch arrays of :func:`rhs`: ``(J_t (6, 6), R (3, 3), wrench (6), leg forces (6), accelerations (6))``.

    Callable from Python and from numba (allocated once per period, not per evaluation).
    """
    return np.empty((6, 6)), np.empty((3, 3)), np.empty(6), np.empty(6), np.empty(6)


@njit(cache=True, fastmath=True, error_model="numpy")
def rhs(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws):
    """Time derivative of the state; fills ``out`` (NX,), returns the pad force (N).

    ``valve`` (6,) 1 = coil-side open to supply, 0 = open to exhaust; ``fpush`` the
    finger's push force (N); ``flink`` (6,) compressive forces along the links (N);
    ``fing`` (10,) finger line origin (3, home frame), inward unit direction (3),
    contact point in the platform frame (3), 1.0 if the finger is present; ``ws`` the
    scratch arrays of :func:`make_workspace`.
    """
    return rhs_body(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws)


@njit(inline="always")
def rhs_body(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws):
    """The body of :func:`rhs`, inlined (numba IR) into each caller; takes the caller's flags.

    Inlining matters: an ordinary call cost about 0.2 us, more than half the body
    (measured; the reference counting of its ~20 array arguments is the likely cause).
    """
    Jt, R, W, f_leg, acc = ws
    rot_rpy_into(x[X.RPY], x[X.RPY + 1], x[X.RPY + 2], R)
    Rt = (R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2])
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = Rt
    h0, h1, h2 = x[X.POS], x[X.POS + 1], x[X.POS + 2]
    v0, v1, v2 = x[X.VEL], x[X.VEL + 1], x[X.VEL + 2]
    w0, w1, w2 = x[X.OMEGA], x[X.OMEGA + 1], x[X.OMEGA + 2]
    A = prm[P.AREA]
    pa, ps, Ts = prm[P.PA], prm[P.PS], prm[P.TS]
    vdead = prm[P.VDEAD]
    vmin = 0.05 * vdead
    stroke = prm[P.STROKE]
    kstop, cstop = prm[P.KSTOP], prm[P.CSTOP]
    s0, s1, bv = prm[P.S0], prm[P.S1], prm[P.BV]
    fc0, fcp, fsr = prm[P.FC], prm[P.FCP], prm[P.FSR]
    inv_vs = 1.0 / prm[P.VS]
    f0, ks = prm[P.F0], prm[P.KS]
    r_lam = prm[P.RLAM]
    pc = port_constants(prm)
    hA = prm[P.HT] * prm[P.WALLA]
    Twall = prm[P.TWALL]
    for i in range(6):
        # the leg: length, unit vector n, moment arm r x n, rate
        px, py, pz = plat[i, 0], plat[i, 1], plat[i, 2]
        rx = R00 * px + R01 * py + R02 * pz
        ry = R10 * px + R11 * py + R12 * pz
        rz = R20 * px + R21 * py + R22 * pz
        dx = h0 + rx - base[i, 0]
        dy = h1 + ry - base[i, 1]
        dz = h2 + rz - base[i, 2]
        Li = np.sqrt(dx * dx + dy * dy + dz * dz)
        iL = 1.0 / Li
        nx, ny, nz = dx * iL, dy * iL, dz * iL
        j3 = ry * nz - rz * ny
        j4 = rz * nx - rx * nz
        j5 = rx * ny - ry * nx
        Jt[i, 0] = nx
        Jt[i, 1] = ny
        Jt[i, 2] = nz
        Jt[i, 3] = j3
        Jt[i, 4] = j4
        Jt[i, 5] = j5
        l = Li - L0[i]
        ld = nx * v0 + ny * v1 + nz * v2 + j3 * w0 + j4 * w1 + j5 * w2
        # the chamber through its valve
        m_air = x[X.MASS + i]
        T = x[X.TEMP + i]
        V = vdead + A * l
        if V < vmin:
            V = vmin
        mR_V = m_air * R_GAS / V
        p = mR_V * T
        q, Tq, q_in, q_out = valve_flow(valve[i], p, mR_V, T, ps, pa, Ts, r_lam, pc)
        out[X.MASS + i] = q
        out[X.TEMP + i] = temperature_rate(q, Tq, T, p, A * ld, m_air, hA, Twall)
        out[X.M_IN + i] = q_in
        out[X.M_OUT + i] = q_out
        # the seal and the stops
        zd, ff = lugre(ld, x[X.BRISTLE + i], p - pa, fc0, fcp, fsr, inv_vs, s0, s1, bv)
        out[X.BRISTLE + i] = zd
        fstop = end_stop_force(l, ld, stroke, kstop, cstop)
        f_leg[i] = A * (p - pa) - (f0 + ks * l) - ff + fstop - flink[i]
    # the platform
    M = prm[P.M]
    ci = inertia_about_origin(Rt, M, prm[P.COMZ], prm[P.IXX], prm[P.IYY], prm[P.IZZ])
    platform_wrench(Jt, f_leg, M, prm[P.G], ci, w0, w1, w2, W)
    fpad = 0.0
    if fing[9] > 0.5:
        fpad, rc0, rc1, rc2 = pad_force(Rt, h0, h1, h2, v0, v1, v2, w0, w1, w2, fing, x[X.FING_S],
                                        x[X.FING_V], prm[P.KPAD], prm[P.K3PAD], prm[P.BPAD])
        d0, d1, d2 = fing[3], fing[4], fing[5]
        Fx, Fy, Fz = fpad * d0, fpad * d1, fpad * d2
        W[0] += Fx
        W[1] += Fy
        W[2] += Fz
        W[3] += rc1 * Fz - rc2 * Fy
        W[4] += rc2 * Fx - rc0 * Fz
        W[5] += rc0 * Fy - rc1 * Fx
        out[X.FING_S] = x[X.FING_V]
        out[X.FING_V] = (fpush - fpad - prm[P.BF] * x[X.FING_V]) / prm[P.MF]
    else:
        out[X.FING_S] = 0.0
        out[X.FING_V] = 0.0
    solve_accelerations(Jt, prm[P.MROD], M, ci, W, acc)
    # pose kinematics
    phid, thetad, psid = rpy_rates(x[X.RPY + 1], x[X.RPY + 2], w0, w1, w2)
    out[X.POS] = v0
    out[X.POS + 1] = v1
    out[X.POS + 2] = v2
    out[X.RPY] = phid
    out[X.RPY + 1] = thetad
    out[X.RPY + 2] = psid
    for a in range(6):
        out[X.VEL + a] = acc[a]
    return fpad
