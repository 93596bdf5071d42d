"""Numba core of the simulated rig: right-hand side, valve schedule, integration over one period.

State vector ``x`` (SI):

====== ============================================================
0:3    position of the hand-vector origin (compliance centre), home frame, m
3:6    roll, pitch, yaw, rad
6:9    linear velocity of the origin, m/s
9:12   angular velocity, base frame, rad/s
12:18  air mass in each head chamber, kg
18:24  air temperature in each head chamber, K
24:30  LuGre bristle deflection of each piston seal, m
30:32  finger position along its line (inward, m) and velocity (m/s)
32:38  cumulative mass that entered from the supply port, kg
38:44  cumulative mass that left through the exhaust port, kg
====== ============================================================

Physics (one idea per function below):

- orifice flow by ISO 6358 with a laminar region near ``r = 1`` (:func:`iso6358_flow`),
- chamber mass and energy balance with wall heat transfer (open-system first law),
- single-acting cylinder: pressure force, return spring, LuGre friction, end stops,
- rigid platform (mass, inertia, centre of mass off the origin, gravity) driven by the
  six axial leg forces through ``J^T``, rod masses reflected through ``J`` (``J-dot``
  terms of the rods neglected: rods weigh 3% of the platform),
- a finger on a fixed line pressing the shell through a pad that only pushes.

Integration: the PWM period is split at every valve switching instant, so that no step
straddles a discontinuity of the valve state, and each segment is integrated by the
error-controlled Dormand-Prince 5(4) pair (:func:`dp54_period`; :func:`step_period` is
the whole period in one call).  The former fixed-step RK4 (:func:`advance_period`) is
kept for comparison.  Accuracy against a tight-tolerance reference
(:mod:`pncli.plant.reference`) and speed: docs/simulator-performance.md.
"""

import numpy as np
from numba import njit

from pncli.kinematics._kernels import rot_rpy

__all__ = ["NX", "NP", "iso6358_flow", "rhs", "schedule_period", "advance_period", "aux_outputs",
           "pack_params", "chamber_rates", "step_period", "make_workspace", "dp54_period",
           "RTOL", "ATOL", "STATE_SCALE"]

NX = 44
R_GAS = 287.05      # J/(kg K), dry air
GAMMA = 1.4
CV = R_GAS / (GAMMA - 1.0)
CP = GAMMA * CV
RHO0 = 1.185        # kg/m^3, ISO 6358 reference density
T0 = 293.15         # K, ISO 6358 reference temperature

# parameter vector indices
I_AREA, I_STROKE, I_MROD, I_VDEAD, I_WALLA, I_HT, I_TWALL = 0, 1, 2, 3, 4, 5, 6
I_F0, I_KS = 7, 8
I_FC, I_FCP, I_FSR, I_VS, I_BV, I_S0, I_S1 = 9, 10, 11, 12, 13, 14, 15
I_KSTOP, I_CSTOP = 16, 17
I_CS, I_BS, I_CE, I_BE, I_RLAM = 18, 19, 20, 21, 22
I_PS, I_PA, I_TS = 23, 24, 25
I_M, I_COMZ, I_IXX, I_IYY, I_IZZ, I_G = 26, 27, 28, 29, 30, 31
I_MF, I_BF, I_KPAD, I_K3PAD, I_BPAD = 32, 33, 34, 35, 36
NP = 37


def pack_params(rig):
    """Flatten :class:`~pncli.plant.params.RigParams` into the core's parameter vector."""
    c, s, f, e, ch, v, su, pl, fi = (rig.cylinder, rig.spring, rig.friction, rig.end_stop,
                                     rig.chamber, rig.valve, rig.supply, rig.platform, rig.finger)
    p = np.zeros(NP)
    p[I_AREA] = c.area_m2
    p[I_STROKE] = c.stroke_m
    p[I_MROD] = c.rod_piston_mass_kg
    p[I_VDEAD] = c.dead_volume_m3
    p[I_WALLA] = c.wall_area_m2
    p[I_HT] = ch.heat_transfer_W_per_m2_K
    p[I_TWALL] = ch.wall_temperature_K
    p[I_F0] = s.preload_N
    p[I_KS] = s.rate_N_per_m
    p[I_FC] = f.coulomb_N
    p[I_FCP] = f.coulomb_per_pressure_N_per_Pa
    p[I_FSR] = f.static_to_coulomb
    p[I_VS] = f.stribeck_velocity_m_per_s
    p[I_BV] = f.viscous_N_s_per_m
    p[I_S0] = f.bristle_stiffness_N_per_m
    p[I_S1] = f.bristle_damping_N_s_per_m
    p[I_KSTOP] = e.stiffness_N_per_m
    p[I_CSTOP] = e.damping_N_s_per_m
    p[I_CS] = v.supply_conductance_m3_per_s_Pa
    p[I_BS] = v.supply_critical_ratio
    p[I_CE] = v.exhaust_conductance_m3_per_s_Pa
    p[I_BE] = v.exhaust_critical_ratio
    p[I_RLAM] = v.laminar_ratio
    p[I_PS] = su.pressure_gauge_Pa + su.atmosphere_Pa
    p[I_PA] = su.atmosphere_Pa
    p[I_TS] = su.temperature_K
    p[I_M] = pl.mass_kg
    p[I_COMZ] = pl.com_above_centre_m
    p[I_IXX] = pl.inertia_xx_kg_m2
    p[I_IYY] = pl.inertia_yy_kg_m2
    p[I_IZZ] = pl.inertia_zz_kg_m2
    p[I_G] = pl.gravity_m_per_s2
    p[I_MF] = fi.mass_kg
    p[I_BF] = fi.damping_N_s_per_m
    p[I_KPAD] = fi.pad_stiffness_N_per_m
    p[I_K3PAD] = fi.pad_cubic_N_per_m3
    p[I_BPAD] = fi.pad_damping_N_s_per_m
    return p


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
        q, Tq = _port_flow(prm[I_PS], prm[I_TS], p, T, prm[I_CS], prm[I_BS], prm[I_RLAM])
        q_in, q_out = q, 0.0
    else:
        q, Tq = _port_flow(p, T, prm[I_PA], prm[I_TS], prm[I_CE], prm[I_BE], prm[I_RLAM])
        q = -q
        q_in, q_out = 0.0, -q
    Qw = prm[I_HT] * prm[I_WALLA] * (prm[I_TWALL] - T)
    if q > 0:
        e_in = q * (CP * Tq - CV * T)
    else:
        e_in = q * R_GAS * T
    dT = (e_in - p * Vd + Qw) / (m_air * CV)
    return q, dT, q_in, q_out


def make_workspace():
    """Scratch arrays of :func:`rhs` (allocated once per period, not per evaluation)."""
    return (np.empty(6), np.empty((6, 3)), np.empty((6, 3)), np.empty((6, 6)), np.empty((3, 3)),
            np.empty((6, 6)), np.empty(6), np.empty(6), np.empty((6, 6)), np.empty(6), np.empty(6))


@njit(cache=True, fastmath=True, error_model="numpy")
def _orifice(p_up, r, qc, b, inv_1mb, k_lam, r_lam):
    """:func:`iso6358_flow` given ``r = p_dn / p_up`` and the choked flow ``qc``.

    ``inv_1mb = 1 / (1 - b)``, ``k_lam = sqrt(1 - ((r_lam - b)/(1 - b))^2) / (1 - r_lam)``
    are constants of the port (hoisted out of the right-hand side).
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


@njit(cache=True, fastmath=True, error_model="numpy")
def rhs(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws):
    """Time derivative of the state; fills ``out`` (44,), returns the pad force (N).

    ``valve`` (6,) 1 = coil-side open to supply, 0 = open to exhaust; ``fpush`` the
    finger's push force (N); ``flink`` (6,) compressive forces along the links (N);
    ``fing`` (10,) finger line origin (3, home frame), inward unit direction (3),
    contact point in the platform frame (3), 1.0 if the finger is present; ``ws`` the
    scratch arrays of :func:`make_workspace`.

    The physics is that of :func:`chamber_rates` and :func:`iso6358_flow` per chamber,
    with :func:`pncli.kinematics._kernels.leg_vectors` and ``twist_jacobian`` for the
    legs; see :func:`_rhs_body` for how it is written for speed.
    """
    return _rhs_body(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws)


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _rhs_body(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws):
    """The body of :func:`rhs`, inlined (numba IR) into each integrator's single call site.

    Inlining matters: an ordinary call cost about 0.2 us, more than half the body
    (measured; the reference counting of its ~20 array arguments is the likely cause).
    Written for speed: one sine and
    cosine per angle (shared by the rotation and the roll-pitch-yaw rates), one
    reciprocal per leg length, the port constants computed once per call, no ``exp``
    where the Stribeck term is below 1e-26 of the friction level, and an unrolled
    square-root-free LDL^T solve of the 6x6 mass matrix.  The inlined copy takes the
    floating-point flags of the caller.
    """
    Jt, W, f_leg, acc = ws[3], ws[6], ws[7], ws[10]
    # rotation R = Rz(psi) Ry(theta) Rx(phi) (as rot_rpy_into)
    cf, sf = np.cos(x[3]), np.sin(x[3])
    ct, st = np.cos(x[4]), np.sin(x[4])
    cps, sps = np.cos(x[5]), np.sin(x[5])
    R00 = cps * ct
    R01 = cps * st * sf - sps * cf
    R02 = cps * st * cf + sps * sf
    R10 = sps * ct
    R11 = sps * st * sf + cps * cf
    R12 = sps * st * cf - cps * sf
    R20 = -st
    R21 = ct * sf
    R22 = ct * cf
    h0, h1, h2 = x[0], x[1], x[2]
    v0, v1, v2 = x[6], x[7], x[8]
    w0, w1, w2 = x[9], x[10], x[11]
    A = prm[I_AREA]
    pa = prm[I_PA]
    ps = prm[I_PS]
    Ts = prm[I_TS]
    vdead = prm[I_VDEAD]
    vmin = 0.05 * vdead
    stroke = prm[I_STROKE]
    kstop, cstop = prm[I_KSTOP], prm[I_CSTOP]
    s0, s1, bv = prm[I_S0], prm[I_S1], prm[I_BV]
    fc0, fcp, fsr = prm[I_FC], prm[I_FCP], prm[I_FSR]
    inv_vs = 1.0 / prm[I_VS]
    f0, ks = prm[I_F0], prm[I_KS]
    r_lam = prm[I_RLAM]
    # port constants (ISO 6358)
    bs, be = prm[I_BS], prm[I_BE]
    inv_1mbs = 1.0 / (1.0 - bs)
    inv_1mbe = 1.0 / (1.0 - be)
    xs = (r_lam - bs) * inv_1mbs
    xe = (r_lam - be) * inv_1mbe
    inv_1mrl = 1.0 / (1.0 - r_lam)
    klam_s = np.sqrt(1.0 - xs * xs) * inv_1mrl
    klam_e = np.sqrt(1.0 - xe * xe) * inv_1mrl
    crho_s = prm[I_CS] * RHO0
    crho_e = prm[I_CE] * RHO0
    inv_ps = 1.0 / ps
    inv_pa = 1.0 / pa
    qc_supply = crho_s * ps * np.sqrt(T0 / Ts)   # supply -> chamber, choked
    qc_atm = crho_e * pa * np.sqrt(T0 / Ts)      # atmosphere -> chamber, choked
    hA = prm[I_HT] * prm[I_WALLA]
    Twall = prm[I_TWALL]
    for i in range(6):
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
        m_air = x[12 + i]
        T = x[18 + i]
        V = vdead + A * l
        if V < vmin:
            V = vmin
        mR_V = m_air * R_GAS / V
        p = mR_V * T
        # chamber: mass and energy balance (as chamber_rates); flow out of the chamber is
        # choked at C rho0 p sqrt(T0 / T) = C rho0 (m R / V) sqrt(T0 T)
        if valve[i] > 0:
            if ps >= p:
                q = _orifice(ps, p * inv_ps, qc_supply, bs, inv_1mbs, klam_s, r_lam)
                Tq = Ts
            else:
                q = -_orifice(p, ps / p, crho_s * mR_V * np.sqrt(T0 * T), bs, inv_1mbs, klam_s, r_lam)
                Tq = T
            q_in = q
            q_out = 0.0
        else:
            if p >= pa:
                q = -_orifice(p, pa / p, crho_e * mR_V * np.sqrt(T0 * T), be, inv_1mbe, klam_e, r_lam)
                Tq = T
            else:
                q = _orifice(pa, p * inv_pa, qc_atm, be, inv_1mbe, klam_e, r_lam)
                Tq = Ts
            q_in = 0.0
            q_out = -q
        Qw = hA * (Twall - T)
        if q > 0:
            e_in = q * (CP * Tq - CV * T)
        else:
            e_in = q * R_GAS * T
        out[12 + i] = q
        out[18 + i] = (e_in - p * (A * ld) + Qw) / (m_air * CV)
        out[32 + i] = q_in
        out[38 + i] = q_out
        # LuGre friction on the seal
        fc = fc0 + fcp * max(p - pa, 0.0)
        vr = ld * inv_vs
        vr2 = vr * vr
        if vr2 < 60.0:
            g = fc + (fc * fsr - fc) * np.exp(-vr2)
        else:
            g = fc   # exp(-60) < 1e-26
        z = x[24 + i]
        zd = ld - s0 * abs(ld) * z / g
        out[24 + i] = zd
        ff = s0 * z + s1 * zd + bv * ld
        # end stops: penalty spring-damper that only pushes
        fstop = 0.0
        if l < 0.0:
            fstop = -kstop * l - cstop * ld
            if fstop < 0.0:
                fstop = 0.0
        elif l > stroke:
            fstop = -kstop * (l - stroke) - cstop * ld
            if fstop > 0.0:
                fstop = 0.0
        f_leg[i] = A * (p - pa) - (f0 + ks * l) - ff + fstop - flink[i]
    # platform: rigid body about the origin with its centre of mass at c
    M = prm[I_M]
    cz = prm[I_COMZ]
    Ixx, Iyy, Izz = prm[I_IXX], prm[I_IYY], prm[I_IZZ]
    c0, c1, c2 = R02 * cz, R12 * cz, R22 * cz
    Mcc = M * (c0 * c0 + c1 * c1 + c2 * c2)
    # inertia about the origin, base frame: R I_c R^T - M c c^T + M |c|^2 1
    I00 = R00 * Ixx * R00 + R01 * Iyy * R01 + R02 * Izz * R02 - M * c0 * c0 + Mcc
    I01 = R00 * Ixx * R10 + R01 * Iyy * R11 + R02 * Izz * R12 - M * c0 * c1
    I02 = R00 * Ixx * R20 + R01 * Iyy * R21 + R02 * Izz * R22 - M * c0 * c2
    I11 = R10 * Ixx * R10 + R11 * Iyy * R11 + R12 * Izz * R12 - M * c1 * c1 + Mcc
    I12 = R10 * Ixx * R20 + R11 * Iyy * R21 + R12 * Izz * R22 - M * c1 * c2
    I22 = R20 * Ixx * R20 + R21 * Iyy * R21 + R22 * Izz * R22 - M * c2 * c2 + Mcc
    # mass matrix, lower triangle m<row><col>: rigid platform about the origin ...
    m00 = M
    m10 = 0.0
    m11 = M
    m20 = 0.0
    m21 = 0.0
    m22 = M
    m30 = 0.0            # M [c]x block (rows 3:6, columns 0:3)
    m31 = -M * c2
    m32 = M * c1
    m40 = M * c2
    m41 = 0.0
    m42 = -M * c0
    m50 = -M * c1
    m51 = M * c0
    m52 = 0.0
    m33 = I00
    m43 = I01
    m44 = I11
    m53 = I02
    m54 = I12
    m55 = I22
    # ... and the leg forces through J^T
    for a in range(6):
        s = 0.0
        for i in range(6):
            s += Jt[i, a] * f_leg[i]
        W[a] = s
    # gravity at the centre of mass: F = (0, 0, -M g), tau = c x F
    Fgz = -M * prm[I_G]
    W[2] += Fgz
    W[3] += c1 * Fgz
    W[4] -= c0 * Fgz
    # bias: -M w x (w x c), -w x (I_O w)
    wc0 = w1 * c2 - w2 * c1
    wc1 = w2 * c0 - w0 * c2
    wc2 = w0 * c1 - w1 * c0
    W[0] -= M * (w1 * wc2 - w2 * wc1)
    W[1] -= M * (w2 * wc0 - w0 * wc2)
    W[2] -= M * (w0 * wc1 - w1 * wc0)
    Iw0 = I00 * w0 + I01 * w1 + I02 * w2
    Iw1 = I01 * w0 + I11 * w1 + I12 * w2
    Iw2 = I02 * w0 + I12 * w1 + I22 * w2
    W[3] -= w1 * Iw2 - w2 * Iw1
    W[4] -= w2 * Iw0 - w0 * Iw2
    W[5] -= w0 * Iw1 - w1 * Iw0
    # finger through its pad
    fpad = 0.0
    if fing[9] > 0.5:
        rc0 = R00 * fing[6] + R01 * fing[7] + R02 * fing[8]
        rc1 = R10 * fing[6] + R11 * fing[7] + R12 * fing[8]
        rc2 = R20 * fing[6] + R21 * fing[7] + R22 * fing[8]
        d0, d1, d2 = fing[3], fing[4], fing[5]
        s_surf = d0 * (h0 + rc0 - fing[0]) + d1 * (h1 + rc1 - fing[1]) + d2 * (h2 + rc2 - fing[2])
        vc0 = v0 + w1 * rc2 - w2 * rc1
        vc1 = v1 + w2 * rc0 - w0 * rc2
        vc2 = v2 + w0 * rc1 - w1 * rc0
        delta = x[30] - s_surf
        ddelta = x[31] - (d0 * vc0 + d1 * vc1 + d2 * vc2)
        if delta > 0.0:
            fpad = prm[I_KPAD] * delta + prm[I_K3PAD] * delta * delta * delta + prm[I_BPAD] * ddelta
            if fpad < 0.0:
                fpad = 0.0
        Fx, Fy, Fz = fpad * d0, fpad * d1, fpad * d2
        W[0] += Fx
        W[1] += Fy
        W[2] += Fz
        W[3] += rc1 * Fz - rc2 * Fy
        W[4] += rc2 * Fx - rc0 * Fz
        W[5] += rc0 * Fy - rc1 * Fx
        out[30] = x[31]
        out[31] = (fpush - fpad - prm[I_BF] * x[31]) / prm[I_MF]
    else:
        out[30] = 0.0
        out[31] = 0.0
    # ... plus the rod masses reflected through J: m_r J^T J (J-dot terms neglected)
    g00 = g10 = g11 = g20 = g21 = g22 = g30 = g31 = g32 = g33 = g40 = 0.0
    g41 = g42 = g43 = g44 = g50 = g51 = g52 = g53 = g54 = g55 = 0.0
    for i in range(6):
        j0, j1, j2, j3, j4, j5 = Jt[i, 0], Jt[i, 1], Jt[i, 2], Jt[i, 3], Jt[i, 4], Jt[i, 5]
        g00 += j0 * j0
        g10 += j1 * j0
        g11 += j1 * j1
        g20 += j2 * j0
        g21 += j2 * j1
        g22 += j2 * j2
        g30 += j3 * j0
        g31 += j3 * j1
        g32 += j3 * j2
        g33 += j3 * j3
        g40 += j4 * j0
        g41 += j4 * j1
        g42 += j4 * j2
        g43 += j4 * j3
        g44 += j4 * j4
        g50 += j5 * j0
        g51 += j5 * j1
        g52 += j5 * j2
        g53 += j5 * j3
        g54 += j5 * j4
        g55 += j5 * j5
    mr = prm[I_MROD]
    m00 += mr * g00
    m10 += mr * g10
    m11 += mr * g11
    m20 += mr * g20
    m21 += mr * g21
    m22 += mr * g22
    m30 += mr * g30
    m31 += mr * g31
    m32 += mr * g32
    m33 += mr * g33
    m40 += mr * g40
    m41 += mr * g41
    m42 += mr * g42
    m43 += mr * g43
    m44 += mr * g44
    m50 += mr * g50
    m51 += mr * g51
    m52 += mr * g52
    m53 += mr * g53
    m54 += mr * g54
    m55 += mr * g55
    # LDL^T factorisation (unit lower L, no square roots) and the two triangular solves
    d0 = m00
    id0 = 1.0 / d0
    u10 = m10
    l10 = u10 * id0
    u20 = m20
    l20 = u20 * id0
    u30 = m30
    l30 = u30 * id0
    u40 = m40
    l40 = u40 * id0
    u50 = m50
    l50 = u50 * id0
    d1 = m11 - l10 * u10
    id1 = 1.0 / d1
    u21 = m21 - l20 * u10
    l21 = u21 * id1
    u31 = m31 - l30 * u10
    l31 = u31 * id1
    u41 = m41 - l40 * u10
    l41 = u41 * id1
    u51 = m51 - l50 * u10
    l51 = u51 * id1
    d2 = m22 - l20 * u20 - l21 * u21
    id2 = 1.0 / d2
    u32 = m32 - l30 * u20 - l31 * u21
    l32 = u32 * id2
    u42 = m42 - l40 * u20 - l41 * u21
    l42 = u42 * id2
    u52 = m52 - l50 * u20 - l51 * u21
    l52 = u52 * id2
    d3 = m33 - l30 * u30 - l31 * u31 - l32 * u32
    id3 = 1.0 / d3
    u43 = m43 - l40 * u30 - l41 * u31 - l42 * u32
    l43 = u43 * id3
    u53 = m53 - l50 * u30 - l51 * u31 - l52 * u32
    l53 = u53 * id3
    d4 = m44 - l40 * u40 - l41 * u41 - l42 * u42 - l43 * u43
    id4 = 1.0 / d4
    u54 = m54 - l50 * u40 - l51 * u41 - l52 * u42 - l53 * u43
    l54 = u54 * id4
    d5 = m55 - l50 * u50 - l51 * u51 - l52 * u52 - l53 * u53 - l54 * u54
    id5 = 1.0 / d5
    y0 = W[0]
    y1 = W[1] - l10 * y0
    y2 = W[2] - l20 * y0 - l21 * y1
    y3 = W[3] - l30 * y0 - l31 * y1 - l32 * y2
    y4 = W[4] - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3
    y5 = W[5] - l50 * y0 - l51 * y1 - l52 * y2 - l53 * y3 - l54 * y4
    a5 = y5 * id5
    a4 = y4 * id4 - l54 * a5
    a3 = y3 * id3 - l43 * a4 - l53 * a5
    a2 = y2 * id2 - l32 * a3 - l42 * a4 - l52 * a5
    a1 = y1 * id1 - l21 * a2 - l31 * a3 - l41 * a4 - l51 * a5
    a0 = y0 * id0 - l10 * a1 - l20 * a2 - l30 * a3 - l40 * a4 - l50 * a5
    acc[0] = a0
    acc[1] = a1
    acc[2] = a2
    acc[3] = a3
    acc[4] = a4
    acc[5] = a5
    # pose kinematics: roll-pitch-yaw rates from the angular velocity (inverse of E)
    phid = (cps * w0 + sps * w1) / ct
    out[0] = v0
    out[1] = v1
    out[2] = v2
    out[3] = phid
    out[4] = -sps * w0 + cps * w1
    out[5] = w2 + st * phid
    for a in range(6):
        out[6 + a] = acc[a]
    return fpad


@njit(cache=True)
def schedule_period(duties, T, t_on, t_off, res, coil_prev, valve_now, ev_t, ev_s, ev_n,
                    seg_t, seg_v):
    """Turn this period's duties into valve switching segments.

    The coil of each valve is on from the period start for ``round(d T / res) res``; the
    valve follows the coil ``t_on`` after a rising and ``t_off`` after a falling edge.  A
    pulse or gap shorter than the delays swallow is dropped (the two valve edges would
    cross).  Valve edges falling after the period end stay queued in ``ev_*`` (times
    relative to the next period start after the shift done here).

    Fills ``seg_t`` (boundaries, relative s) and ``seg_v`` (valve state per segment),
    updates ``coil_prev``, ``valve_now`` (state at the period end) and the queues.
    Returns the number of segments.
    """
    for i in range(6):
        d = duties[i]
        if d < 0.0:
            d = 0.0
        if d > 1.0:
            d = 1.0
        on = np.floor(d * T / res + 0.5) * res
        if on > T:
            on = T
        edges_t = np.empty(2)
        edges_s = np.empty(2, dtype=np.int64)
        ne = 0
        if on > 0.0 and coil_prev[i] == 0:
            edges_t[ne] = 0.0 + t_on
            edges_s[ne] = 1
            ne += 1
        if on <= 0.0 and coil_prev[i] == 1:
            edges_t[ne] = 0.0 + t_off
            edges_s[ne] = 0
            ne += 1
        if 0.0 < on < T:
            edges_t[ne] = on + t_off
            edges_s[ne] = 0
            ne += 1
        coil_prev[i] = 1 if on >= T else 0
        for k in range(ne):
            te, se = edges_t[k], edges_s[k]
            n_q = ev_n[i]
            if n_q > 0 and te <= ev_t[i, n_q - 1]:
                ev_n[i] = n_q - 1  # edges cross: the pulse (or gap) is swallowed
                continue
            last = ev_s[i, n_q - 1] if n_q > 0 else valve_now[i]
            if se == last:
                continue
            ev_t[i, n_q] = te
            ev_s[i, n_q] = se
            ev_n[i] = n_q + 1
    # collect the edges inside this period
    times = np.empty(24)
    nt = 0
    for i in range(6):
        for k in range(ev_n[i]):
            if ev_t[i, k] < T:
                times[nt] = ev_t[i, k]
                nt += 1
    ts = np.sort(times[:nt])
    nseg = 0
    seg_t[0] = 0.0
    cur = valve_now.copy()
    prev_t = 0.0
    for j in range(nt + 1):
        tb = ts[j] if j < nt else T
        if tb > prev_t + 1e-12:
            for i in range(6):
                seg_v[nseg, i] = cur[i]
            seg_t[nseg + 1] = tb
            nseg += 1
            prev_t = tb
        if j < nt:
            for i in range(6):
                # apply every queued edge of leg i at time <= tb
                kk = 0
                while kk < ev_n[i] and ev_t[i, kk] <= tb + 1e-12:
                    cur[i] = ev_s[i, kk]
                    kk += 1
                if kk > 0:
                    for m in range(kk, ev_n[i]):
                        ev_t[i, m - kk] = ev_t[i, m]
                        ev_s[i, m - kk] = ev_s[i, m]
                    ev_n[i] -= kk
    for i in range(6):
        valve_now[i] = cur[i]
        for k in range(ev_n[i]):
            ev_t[i, k] -= T
    return nseg


# -- integrators ----------------------------------------------------------------------
#
# Each integrator calls the right-hand side at one call site only, so that the body
# (_rhs_body, ~300 lines) is inlined once.  Their floating-point flags allow
# reassociation and contraction but keep NaN and Inf semantics (the step-size
# control must see a NaN error estimate as a rejection).

_FLAGS = {"nsz", "arcp", "contract", "afn", "reassoc"}


@njit(cache=True, fastmath=_FLAGS, error_model="numpy", inline="always")
def _eval(x, tau, valve, fp0, fp1, fl0, fl1, Tp, prm, base, plat, L0, fing, out, fl, ws):
    """:func:`rhs` at ``tau`` s into the period (push and link forces linear over the period)."""
    a = tau / Tp
    for i in range(6):
        fl[i] = fl0[i] + (fl1[i] - fl0[i]) * a
    _rhs_body(x, valve, fp0 + (fp1 - fp0) * a, fl, prm, base, plat, L0, fing, out, ws)


@njit(cache=True, fastmath=_FLAGS, error_model="numpy")
def _rk4_period(x, nseg, seg_t, seg_v, Tp, fp0, fp1, fl0, fl1, prm, base, plat, L0, fing,
                max_step, open_time, K, xt, fl, valve, ws):
    n = x.shape[0]
    k1, k2, k3, k4 = K[0], K[1], K[2], K[3]
    steps = 0
    for i in range(6):
        open_time[i] = 0.0
    for s in range(nseg):
        t_a = seg_t[s]
        t_b = seg_t[s + 1]
        span = t_b - t_a
        m = int(np.ceil(span / max_step - 1e-9))
        if m < 1:
            m = 1
        dt = span / m
        for i in range(6):
            valve[i] = seg_v[s, i]
            if valve[i] > 0:
                open_time[i] += span
        for j in range(m):
            tau0 = t_a + j * dt
            for st in range(4):
                if st == 0:
                    for q in range(n):
                        xt[q] = x[q]
                    tau = tau0
                elif st == 3:
                    for q in range(n):
                        xt[q] = x[q] + dt * k3[q]
                    tau = tau0 + dt
                else:
                    kp = K[st - 1]
                    for q in range(n):
                        xt[q] = x[q] + 0.5 * dt * kp[q]
                    tau = tau0 + 0.5 * dt
                _eval(xt, tau, valve, fp0, fp1, fl0, fl1, Tp, prm, base, plat, L0, fing, K[st], fl, ws)
            c = dt / 6.0
            for q in range(n):
                x[q] += c * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
            steps += 1
    return steps


@njit(cache=True)
def advance_period(x, nseg, seg_t, seg_v, Tp, fp0, fp1, fl0, fl1, prm, base, plat, L0, fing,
                   max_step, open_time):
    """Integrate ``x`` over one PWM period, segment by segment, with fixed-step RK4.

    Each segment (constant valve state) is cut into ``ceil(len / max_step)`` equal
    steps.  ``open_time`` (6,) receives the time each valve spent open to supply.
    Finger push and link forces vary linearly across the period (``fp0 -> fp1``,
    ``fl0 -> fl1``).  Returns the number of RK4 steps taken.

    The simulator's integrator until version 0.1; kept for comparison
    (docs/simulator-performance.md).  :func:`dp54_period` replaced it.
    """
    n = x.shape[0]
    ws = (np.empty(6), np.empty((6, 3)), np.empty((6, 3)), np.empty((6, 6)), np.empty((3, 3)),
          np.empty((6, 6)), np.empty(6), np.empty(6), np.empty((6, 6)), np.empty(6), np.empty(6))
    return _rk4_period(x, nseg, seg_t, seg_v, Tp, fp0, fp1, fl0, fl1, prm, base, plat, L0, fing,
                       max_step, open_time, np.empty((4, n)), np.empty(n), np.empty(6),
                       np.empty(6, dtype=np.int64), ws)


# -- error-controlled integrator: Dormand-Prince 5(4) ----------------------------------

#: Relative tolerance of the Dormand-Prince 5(4) integrator (docs/simulator-performance.md).
RTOL = 2e-6
#: Typical magnitude of each state; the absolute tolerance is ``RTOL * STATE_SCALE``.  The
#: bristle scale is ten times its Coulomb-level deflection so that its tolerance in force
#: terms (s0 * atol ~ 1e-5 N) matches that of the chamber masses (about 3e-5 N of
#: pressure force); at 2e-5 m it alone set the step, for 30 % more evaluations and no
#: measurable gain in pose accuracy.
STATE_SCALE = np.concatenate((
    np.full(3, 1e-2),    # position, m
    np.full(3, 1e-1),    # angles, rad
    np.full(3, 1e-1),    # velocity, m/s
    np.full(3, 1.0),     # angular velocity, rad/s
    np.full(6, 5e-9),    # air mass, kg
    np.full(6, 300.0),   # temperature, K
    np.full(6, 2e-4),    # bristle deflection, m
    np.array([1e-3, 1e-1]),   # finger position (m) and velocity (m/s)
    np.full(12, 1e-8),   # cumulative port masses, kg
))
#: Absolute tolerance per state.
ATOL = RTOL * STATE_SCALE
#: First trial step of every period (s), capped by the maximum step.
FIRST_STEP_S = 5e-4

# Dormand & Prince (1980) tableau; the 5th-order solution is propagated (FSAL)
_C2, _C3, _C4, _C5 = 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0
_A21 = 1.0 / 5.0
_A31, _A32 = 3.0 / 40.0, 9.0 / 40.0
_A41, _A42, _A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
_A51, _A52, _A53, _A54 = 19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0
_A61, _A62, _A63, _A64, _A65 = (9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0,
                                -5103.0 / 18656.0)
_B1, _B3, _B4, _B5, _B6 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0
_E1, _E3, _E4, _E5, _E6, _E7 = (71.0 / 57600.0, -71.0 / 16695.0, 71.0 / 1920.0, -17253.0 / 339200.0,
                                22.0 / 525.0, -1.0 / 40.0)
# step-size control (Hairer, Norsett & Wanner, Solving ODEs I, II.4: PI control of DOPRI5)
_SAFE, _BETA = 0.9, 0.04
_ALPHA = 0.2 - 0.75 * _BETA
_FAC_MIN, _FAC_MAX = 0.2, 5.0


@njit(cache=True, fastmath=_FLAGS, error_model="numpy")
def dp54_period(x, nseg, seg_t, seg_v, Tp, fp0, fp1, fl0, fl1, prm, base, plat, L0, fing,
                max_step, rtol, atol, open_time, wk, fl, valve, ws, stats):
    """Integrate ``x`` over one PWM period with the error-controlled Dormand-Prince 5(4) pair.

    Segment by segment (constant valve state, boundaries ``seg_t``), so that no step
    straddles a valve switching instant; inside a segment the step follows the local
    error estimate (RMS over the states of ``err_i / (atol_i + rtol max(|x_i|, |x_new_i|))``
    <= 1) with PI step-size control, at most ``max_step``.  The step restarts at
    ``min(FIRST_STEP_S, max_step)`` every period, so the result depends on the state and
    the period's inputs only.  Finger push and link forces vary linearly across the
    period (``fp0 -> fp1``, ``fl0 -> fl1``).

    ``wk`` (9, n) scratch, ``fl`` (6,) scratch, ``valve`` (6,) int scratch, ``ws`` the
    :func:`make_workspace` tuple.  ``stats`` (3,) int accumulates accepted steps,
    rejected steps and right-hand-side evaluations.  ``open_time`` (6,) receives the
    time each valve spent open to supply.  Returns the number of accepted steps.
    """
    n = x.shape[0]
    k1, k2, k3, k4, k5, k6, k7, xt = wk[0], wk[1], wk[2], wk[3], wk[4], wk[5], wk[6], wk[7]
    for i in range(6):
        open_time[i] = 0.0
    h = FIRST_STEP_S
    if h > max_step:
        h = max_step
    err_old = 1e-4
    accepted = 0
    for s in range(nseg):
        t = seg_t[s]
        tb = seg_t[s + 1]
        for i in range(6):
            valve[i] = seg_v[s, i]
            if valve[i] > 0:
                open_time[i] += tb - t
        have_k1 = False      # new valve state: the first stage of the last step is stale
        rejected = False
        while tb - t > 1e-13:
            rest = tb - t
            hs = h
            truncated = False
            if 1.01 * hs >= rest:
                hs = rest
                truncated = True
            st = 1 if have_k1 else 0
            while st < 7:
                # the argument of stage st (one rhs call site below)
                if st == 0:
                    for j in range(n):
                        xt[j] = x[j]
                    tau = t
                elif st == 1:
                    for j in range(n):
                        xt[j] = x[j] + hs * _A21 * k1[j]
                    tau = t + _C2 * hs
                elif st == 2:
                    for j in range(n):
                        xt[j] = x[j] + hs * (_A31 * k1[j] + _A32 * k2[j])
                    tau = t + _C3 * hs
                elif st == 3:
                    for j in range(n):
                        xt[j] = x[j] + hs * (_A41 * k1[j] + _A42 * k2[j] + _A43 * k3[j])
                    tau = t + _C4 * hs
                elif st == 4:
                    for j in range(n):
                        xt[j] = x[j] + hs * (_A51 * k1[j] + _A52 * k2[j] + _A53 * k3[j] + _A54 * k4[j])
                    tau = t + _C5 * hs
                elif st == 5:
                    for j in range(n):
                        xt[j] = x[j] + hs * (_A61 * k1[j] + _A62 * k2[j] + _A63 * k3[j] + _A64 * k4[j]
                                             + _A65 * k5[j])
                    tau = t + hs
                else:
                    # the 5th-order solution itself; its derivative is the next step's k1
                    for j in range(n):
                        xt[j] = x[j] + hs * (_B1 * k1[j] + _B3 * k3[j] + _B4 * k4[j] + _B5 * k5[j]
                                             + _B6 * k6[j])
                    tau = t + hs
                _eval(xt, tau, valve, fp0, fp1, fl0, fl1, Tp, prm, base, plat, L0, fing, wk[st], fl, ws)
                stats[2] += 1
                st += 1
            have_k1 = True
            acc = 0.0
            for j in range(n):
                e = hs * (_E1 * k1[j] + _E3 * k3[j] + _E4 * k4[j] + _E5 * k5[j] + _E6 * k6[j]
                          + _E7 * k7[j])
                sc = atol[j] + rtol * max(abs(x[j]), abs(xt[j]))
                q = e / sc
                acc += q * q
            err = np.sqrt(acc / n)
            if err <= 1.0:
                # accept; PI control of the next step
                t = tb if truncated else t + hs
                for j in range(n):
                    x[j] = xt[j]
                    k1[j] = k7[j]
                accepted += 1
                stats[0] += 1
                e1 = err if err > 1e-10 else 1e-10
                fac = _SAFE * e1 ** (-_ALPHA) * err_old ** _BETA
                if fac < _FAC_MIN:
                    fac = _FAC_MIN
                if fac > _FAC_MAX:
                    fac = _FAC_MAX
                if rejected and fac > 1.0:
                    fac = 1.0
                rejected = False
                err_old = err if err > 1e-4 else 1e-4
                if not truncated or fac < 1.0:
                    h = hs * fac
            else:
                # reject (a NaN too: a trial stage left the physical domain); k1 stays valid
                stats[1] += 1
                rejected = True
                fac = _FAC_MIN
                if err == err:
                    fac = _SAFE * err ** -0.2
                    if fac < _FAC_MIN:
                        fac = _FAC_MIN
                h = hs * fac
                if h < 1e-12:
                    raise RuntimeError("plant integrator: step size underflow")
            if h > max_step:
                h = max_step
    return accepted


@njit(cache=True)
def step_period(x, duties, T, t_on, t_off, res, coil_prev, valve_now, ev_t, ev_s, ev_n, seg_t, seg_v,
                fp0, fp1, fl0, fl1, prm, base, plat, L0, fing, max_step, atol, open_time, d_out,
                flows_in, flows_out, stats):
    """One PWM period in one call: :func:`schedule_period`, then :func:`dp54_period`.

    ``duties`` (6,) are clipped to [0, 1] into ``d_out``; ``flows_in`` / ``flows_out``
    receive the mean supply and exhaust mass flows over the period (kg/s); ``atol`` (n,)
    is the absolute tolerance (``RTOL * STATE_SCALE``); ``stats`` (3,) int accumulates
    accepted steps, rejected steps and right-hand-side evaluations.  The other arguments
    are those of the two functions.  Returns the number of accepted steps.
    """
    for i in range(6):
        d = duties[i]
        if d < 0.0:
            d = 0.0
        elif d > 1.0:
            d = 1.0
        d_out[i] = d
    nseg = schedule_period(d_out, T, t_on, t_off, res, coil_prev, valve_now, ev_t, ev_s, ev_n,
                           seg_t, seg_v)
    n = x.shape[0]
    m_in0 = np.empty(6)
    m_out0 = np.empty(6)
    for i in range(6):
        m_in0[i] = x[32 + i]
        m_out0[i] = x[38 + i]
    ws = (np.empty(6), np.empty((6, 3)), np.empty((6, 3)), np.empty((6, 6)), np.empty((3, 3)),
          np.empty((6, 6)), np.empty(6), np.empty(6), np.empty((6, 6)), np.empty(6), np.empty(6))
    steps = dp54_period(x, nseg, seg_t, seg_v, T, fp0, fp1, fl0, fl1, prm, base, plat, L0, fing,
                        max_step, RTOL, atol, open_time, np.empty((9, n)), np.empty(6),
                        np.empty(6, dtype=np.int64), ws, stats)
    for i in range(6):
        flows_in[i] = (x[32 + i] - m_in0[i]) / T
        flows_out[i] = (x[38 + i] - m_out0[i]) / T
    return steps


@njit(cache=True, error_model="numpy")
def aux_outputs(x, valve, fpush, flink, prm, base, plat, L0, fing):
    """Measurable and true quantities at state ``x``.

    Returns rod displacements (6), rod velocities (6), gauge pressures (6), the pad
    (finger) force, and the contact point in the home frame (3).
    """
    R = rot_rpy(x[3], x[4], x[5])
    rod = np.empty(6)
    rodv = np.empty(6)
    pg = np.empty(6)
    for i in range(6):
        # leg_vectors and twist_jacobian, one leg at a time
        rx = R[0, 0] * plat[i, 0] + R[0, 1] * plat[i, 1] + R[0, 2] * plat[i, 2]
        ry = R[1, 0] * plat[i, 0] + R[1, 1] * plat[i, 1] + R[1, 2] * plat[i, 2]
        rz = R[2, 0] * plat[i, 0] + R[2, 1] * plat[i, 1] + R[2, 2] * plat[i, 2]
        dx = x[0] + rx - base[i, 0]
        dy = x[1] + ry - base[i, 1]
        dz = x[2] + rz - base[i, 2]
        Li = np.sqrt(dx * dx + dy * dy + dz * dz)
        nx, ny, nz = dx / Li, dy / Li, dz / Li
        rod[i] = Li - L0[i]
        rodv[i] = (nx * x[6] + ny * x[7] + nz * x[8] + (ry * nz - rz * ny) * x[9]
                   + (rz * nx - rx * nz) * x[10] + (rx * ny - ry * nx) * x[11])
        V = prm[I_VDEAD] + prm[I_AREA] * rod[i]
        if V < 0.05 * prm[I_VDEAD]:
            V = 0.05 * prm[I_VDEAD]
        pg[i] = x[12 + i] * R_GAS * x[18 + i] / V - prm[I_PA]
    fpad = 0.0
    if fing[9] > 0.5:
        out = np.empty(x.shape[0])
        ws = (np.empty(6), np.empty((6, 3)), np.empty((6, 3)), np.empty((6, 6)), np.empty((3, 3)),
              np.empty((6, 6)), np.empty(6), np.empty(6), np.empty((6, 6)), np.empty(6), np.empty(6))
        fpad = rhs(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws)
    cp = np.empty(3)
    for a in range(3):
        cp[a] = x[a] + R[a, 0] * fing[6] + R[a, 1] * fing[7] + R[a, 2] * fing[8]
    return rod, rodv, pg, fpad, cp
