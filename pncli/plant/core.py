"""Numba core of the simulated rig: right-hand side, valve schedule, RK4 over one period.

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

Integration: classic RK4 with a fixed maximum step, the PWM period split at every
valve switching instant so that no step straddles a discontinuity of the valve state.
"""

import numpy as np
from numba import njit

from pncli.kinematics._kernels import leg_vectors, leg_vectors_into, rot_rpy, twist_jacobian, twist_jacobian_into

__all__ = ["NX", "NP", "iso6358_flow", "rhs", "schedule_period", "advance_period", "aux_outputs",
           "pack_params"]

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


@njit(cache=True, fastmath=True)
def _chol_solve6(A, b, Lm, y, xo):
    """Cholesky solve ``A xo = b`` of the symmetric positive definite 6x6 mass matrix."""
    for i in range(6):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= Lm[i, k] * Lm[j, k]
            if i == j:
                Lm[i, i] = np.sqrt(s)
            else:
                Lm[i, j] = s / Lm[j, j]
    for i in range(6):
        s = b[i]
        for k in range(i):
            s -= Lm[i, k] * y[k]
        y[i] = s / Lm[i, i]
    for i in range(5, -1, -1):
        s = y[i]
        for k in range(i + 1, 6):
            s -= Lm[k, i] * xo[k]
        xo[i] = s / Lm[i, i]


def make_workspace():
    """Scratch arrays of :func:`rhs` (allocated once per period, not per evaluation)."""
    return (np.empty(6), np.empty((6, 3)), np.empty((6, 3)), np.empty((6, 6)), np.empty((3, 3)),
            np.empty((6, 6)), np.empty(6), np.empty(6), np.empty((6, 6)), np.empty(6), np.empty(6))


@njit(cache=True, fastmath=True)
def rhs(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws):
    """Time derivative of the state; fills ``out`` (44,), returns the pad force (N).

    ``valve`` (6,) 1 = coil-side open to supply, 0 = open to exhaust; ``fpush`` the
    finger's push force (N); ``flink`` (6,) compressive forces along the links (N);
    ``fing`` (10,) finger line origin (3, home frame), inward unit direction (3),
    contact point in the platform frame (3), 1.0 if the finger is present; ``ws`` the
    scratch arrays of :func:`make_workspace`.
    """
    L, n, r, Jt, R, Mm, W, f_leg, Lm, yv, acc = ws
    leg_vectors_into(x, base, plat, R, L, n, r)
    twist_jacobian_into(n, r, Jt)
    A = prm[I_AREA]
    pa = prm[I_PA]
    ps = prm[I_PS]
    for i in range(6):
        l = L[i] - L0[i]
        ld = (Jt[i, 0] * x[6] + Jt[i, 1] * x[7] + Jt[i, 2] * x[8]
              + Jt[i, 3] * x[9] + Jt[i, 4] * x[10] + Jt[i, 5] * x[11])
        m_air = x[12 + i]
        T = x[18 + i]
        V = prm[I_VDEAD] + A * l
        if V < 0.05 * prm[I_VDEAD]:
            V = 0.05 * prm[I_VDEAD]
        p = m_air * R_GAS * T / V
        # valve ports
        if valve[i] > 0:
            q, Tq = _port_flow(ps, prm[I_TS], p, T, prm[I_CS], prm[I_BS], prm[I_RLAM])
            out[32 + i] = q
            out[38 + i] = 0.0
        else:
            q, Tq = _port_flow(p, T, pa, prm[I_TS], prm[I_CE], prm[I_BE], prm[I_RLAM])
            q = -q
            out[32 + i] = 0.0
            out[38 + i] = -q
        # chamber: mass and energy (q > 0 into the chamber)
        Vd = A * ld
        Qw = prm[I_HT] * prm[I_WALLA] * (prm[I_TWALL] - T)
        if q > 0:
            e_in = q * (CP * Tq - CV * T)
        else:
            e_in = q * R_GAS * T
        out[12 + i] = q
        out[18 + i] = (e_in - p * Vd + Qw) / (m_air * CV)
        # LuGre friction on the seal
        fc = prm[I_FC] + prm[I_FCP] * max(p - pa, 0.0)
        fs = fc * prm[I_FSR]
        vr = ld / prm[I_VS]
        g = fc + (fs - fc) * np.exp(-vr * vr)
        z = x[24 + i]
        zd = ld - prm[I_S0] * abs(ld) * z / g
        out[24 + i] = zd
        ff = prm[I_S0] * z + prm[I_S1] * zd + prm[I_BV] * ld
        # end stops: penalty spring-damper that only pushes
        fstop = 0.0
        if l < 0.0:
            fstop = -prm[I_KSTOP] * l - prm[I_CSTOP] * ld
            if fstop < 0.0:
                fstop = 0.0
        elif l > prm[I_STROKE]:
            fstop = -prm[I_KSTOP] * (l - prm[I_STROKE]) - prm[I_CSTOP] * ld
            if fstop > 0.0:
                fstop = 0.0
        f_leg[i] = A * (p - pa) - (prm[I_F0] + prm[I_KS] * l) - ff + fstop - flink[i]
    # platform: rigid body about the origin with its centre of mass at c
    M = prm[I_M]
    cz = prm[I_COMZ]
    c0, c1, c2 = R[0, 2] * cz, R[1, 2] * cz, R[2, 2] * cz
    cc = c0 * c0 + c1 * c1 + c2 * c2
    cv = (c0, c1, c2)
    for a in range(3):
        for bb in range(a, 3):
            v = (R[a, 0] * prm[I_IXX] * R[bb, 0] + R[a, 1] * prm[I_IYY] * R[bb, 1]
                 + R[a, 2] * prm[I_IZZ] * R[bb, 2]) - M * cv[a] * cv[bb]
            if a == bb:
                v += M * cc
            Mm[3 + a, 3 + bb] = v
            Mm[3 + bb, 3 + a] = v
    for a in range(3):
        for bb in range(3):
            Mm[a, bb] = M if a == bb else 0.0
    # M [c]x blocks: Mm[0:3, 3:6] = -M [c]x, Mm[3:6, 0:3] = M [c]x
    Mm[0, 3] = 0.0
    Mm[0, 4] = M * c2
    Mm[0, 5] = -M * c1
    Mm[1, 3] = -M * c2
    Mm[1, 4] = 0.0
    Mm[1, 5] = M * c0
    Mm[2, 3] = M * c1
    Mm[2, 4] = -M * c0
    Mm[2, 5] = 0.0
    for a in range(3):
        for bb in range(3):
            Mm[3 + a, bb] = Mm[bb, 3 + a]
    mr = prm[I_MROD]
    for a in range(6):
        s = 0.0
        for i in range(6):
            s += Jt[i, a] * f_leg[i]
        W[a] = s
        for bb in range(a, 6):
            s = 0.0
            for i in range(6):
                s += Jt[i, a] * Jt[i, bb]
            Mm[a, bb] += mr * s
            if bb != a:
                Mm[bb, a] += mr * s
    w0, w1, w2 = x[9], x[10], x[11]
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
    I0 = 0.0
    I1 = 0.0
    I2 = 0.0
    for bb in range(3):
        wb = x[9 + bb]
        I0 += (R[0, 0] * prm[I_IXX] * R[bb, 0] + R[0, 1] * prm[I_IYY] * R[bb, 1]
               + R[0, 2] * prm[I_IZZ] * R[bb, 2] - M * c0 * cv[bb] + (M * cc if bb == 0 else 0.0)) * wb
        I1 += (R[1, 0] * prm[I_IXX] * R[bb, 0] + R[1, 1] * prm[I_IYY] * R[bb, 1]
               + R[1, 2] * prm[I_IZZ] * R[bb, 2] - M * c1 * cv[bb] + (M * cc if bb == 1 else 0.0)) * wb
        I2 += (R[2, 0] * prm[I_IXX] * R[bb, 0] + R[2, 1] * prm[I_IYY] * R[bb, 1]
               + R[2, 2] * prm[I_IZZ] * R[bb, 2] - M * c2 * cv[bb] + (M * cc if bb == 2 else 0.0)) * wb
    W[3] -= w1 * I2 - w2 * I1
    W[4] -= w2 * I0 - w0 * I2
    W[5] -= w0 * I1 - w1 * I0
    # finger through its pad
    fpad = 0.0
    if fing[9] > 0.5:
        rc0 = R[0, 0] * fing[6] + R[0, 1] * fing[7] + R[0, 2] * fing[8]
        rc1 = R[1, 0] * fing[6] + R[1, 1] * fing[7] + R[1, 2] * fing[8]
        rc2 = R[2, 0] * fing[6] + R[2, 1] * fing[7] + R[2, 2] * fing[8]
        d0, d1, d2 = fing[3], fing[4], fing[5]
        s_surf = d0 * (x[0] + rc0 - fing[0]) + d1 * (x[1] + rc1 - fing[1]) + d2 * (x[2] + rc2 - fing[2])
        vc0 = x[6] + w1 * rc2 - w2 * rc1
        vc1 = x[7] + w2 * rc0 - w0 * rc2
        vc2 = x[8] + w0 * rc1 - w1 * rc0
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
    _chol_solve6(Mm, W, Lm, yv, acc)
    # pose kinematics: roll-pitch-yaw rates from the angular velocity (inverse of E)
    ct, st = np.cos(x[4]), np.sin(x[4])
    cps, sps = np.cos(x[5]), np.sin(x[5])
    phid = (cps * w0 + sps * w1) / ct
    out[3] = phid
    out[4] = -sps * w0 + cps * w1
    out[5] = w2 + st * phid
    for a in range(3):
        out[a] = x[6 + a]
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


@njit(cache=True)
def _rk4(x, dt, valve, fp0, fp1, fl0, fl1, tau0, Tp, prm, base, plat, L0, fing, k1, k2, k3, k4, xt, ws):
    n = x.shape[0]
    fl = np.empty(6)
    a0 = tau0 / Tp
    a1 = (tau0 + 0.5 * dt) / Tp
    a2 = (tau0 + dt) / Tp
    for i in range(6):
        fl[i] = fl0[i] + (fl1[i] - fl0[i]) * a0
    rhs(x, valve, fp0 + (fp1 - fp0) * a0, fl, prm, base, plat, L0, fing, k1, ws)
    for j in range(n):
        xt[j] = x[j] + 0.5 * dt * k1[j]
    for i in range(6):
        fl[i] = fl0[i] + (fl1[i] - fl0[i]) * a1
    rhs(xt, valve, fp0 + (fp1 - fp0) * a1, fl, prm, base, plat, L0, fing, k2, ws)
    for j in range(n):
        xt[j] = x[j] + 0.5 * dt * k2[j]
    rhs(xt, valve, fp0 + (fp1 - fp0) * a1, fl, prm, base, plat, L0, fing, k3, ws)
    for j in range(n):
        xt[j] = x[j] + dt * k3[j]
    for i in range(6):
        fl[i] = fl0[i] + (fl1[i] - fl0[i]) * a2
    rhs(xt, valve, fp0 + (fp1 - fp0) * a2, fl, prm, base, plat, L0, fing, k4, ws)
    for j in range(n):
        x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(cache=True)
def advance_period(x, nseg, seg_t, seg_v, Tp, fp0, fp1, fl0, fl1, prm, base, plat, L0, fing,
                   max_step, open_time):
    """Integrate ``x`` over one PWM period, segment by segment, with RK4 steps.

    Each segment (constant valve state) is cut into ``ceil(len / max_step)`` equal
    steps.  ``open_time`` (6,) receives the time each valve spent open to supply.
    Finger push and link forces vary linearly across the period (``fp0 -> fp1``,
    ``fl0 -> fl1``).  Returns the number of RK4 steps taken.
    """
    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xt = np.empty(n)
    valve = np.empty(6, dtype=np.int64)
    ws = (np.empty(6), np.empty((6, 3)), np.empty((6, 3)), np.empty((6, 6)), np.empty((3, 3)),
          np.empty((6, 6)), np.empty(6), np.empty(6), np.empty((6, 6)), np.empty(6), np.empty(6))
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
            _rk4(x, dt, valve, fp0, fp1, fl0, fl1, t_a + j * dt, Tp, prm, base, plat, L0, fing,
                 k1, k2, k3, k4, xt, ws)
            steps += 1
    return steps


@njit(cache=True)
def aux_outputs(x, valve, fpush, flink, prm, base, plat, L0, fing):
    """Measurable and true quantities at state ``x``.

    Returns rod displacements (6), rod velocities (6), gauge pressures (6), the pad
    (finger) force, and the contact point in the home frame (3).
    """
    h = x[0:6]
    L, n, r = leg_vectors(h, base, plat)
    Jt = twist_jacobian(n, r)
    rod = np.empty(6)
    rodv = np.empty(6)
    pg = np.empty(6)
    for i in range(6):
        rod[i] = L[i] - L0[i]
        s = 0.0
        for k in range(6):
            s += Jt[i, k] * x[6 + k]
        rodv[i] = s
        V = prm[I_VDEAD] + prm[I_AREA] * rod[i]
        if V < 0.05 * prm[I_VDEAD]:
            V = 0.05 * prm[I_VDEAD]
        pg[i] = x[12 + i] * R_GAS * x[18 + i] / V - prm[I_PA]
    out = np.empty(x.shape[0])
    ws = (np.empty(6), np.empty((6, 3)), np.empty((6, 3)), np.empty((6, 6)), np.empty((3, 3)),
          np.empty((6, 6)), np.empty(6), np.empty(6), np.empty((6, 6)), np.empty(6), np.empty(6))
    fpad = rhs(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws)
    R = rot_rpy(h[3], h[4], h[5])
    rc = R @ fing[6:9]
    cp = np.array([h[0] + rc[0], h[1] + rc[1], h[2] + rc[2]])
    return rod, rodv, pg, fpad, cp
