"""The plant's right-hand side: ``dx/dt`` of the 44-state model (layout: :mod:`pncli.plant.layout`).

Per leg: the leg's length and rate from the pose (``leg_vectors`` and ``twist_jacobian``
of :mod:`pncli.kinematics._kernels`, written out per leg), the chamber's mass and energy
balance through its valve (:mod:`pncli.plant.chamber`), the seal's LuGre friction and
the end stops (:mod:`pncli.plant.friction`), and the axial leg force.  Then the platform
(:mod:`pncli.plant.platform`): the wrench, the finger's pad, the mass matrix solved for
the accelerations, and the roll-pitch-yaw rates.

The evaluation runs in passes over the six legs so that the processor can overlap the
legs' long chains of divisions, square roots and ``exp`` (a single loop left them
waiting on one another): the geometry and the chamber pressures of every leg, the
Stribeck factors, the mass matrix's factorisation (it depends on the pose only, so it
overlaps the chambers' flows), then the flows, friction and leg forces, then the
platform.  Wrenches and accelerations are scalars; the per-leg quantities between the
passes live in the workspace (:func:`make_workspace`), so an evaluation touches no
reference count (docs/simulator-performance.md).

:func:`rhs` is the callable form (Python, the reference integrator, tests); :func:`rhs_body`
is its body, inlined (numba IR) into its callers.  :func:`rhs_eval` (the same with the
parameter-only constants given) and :func:`valve_switch` are compiled once, as functions of
their own, with the integrator's flags (:data:`FLAGS`), and marked ``forceinline`` (LLVM's
``alwaysinline``): LLVM inlines them into the integrator's single call site of each, where
numba's reference-count pruning removes the increfs and decrefs of their array arguments
(the same count of reference-count calls in ``dp54_period`` as with the body inlined in numba
IR; an ordinary, not inlined, call cost about 0.2 us, more than half the body).  Inlining
them in numba IR instead (``inline="always"``, until issue 16c) made numba copy and type the
~300-line body inside ``dp54_period``: 1.3-2 s more of a cold compile.  The small helpers of
:mod:`pncli.plant.chamber`, :mod:`pncli.plant.friction` and :mod:`pncli.plant.platform` stay
inlined in numba IR into :func:`rhs_eval` (and take its flags): as functions of their own they
compiled no faster (one pipeline, wrapper and cache entry each).
"""

import numpy as np
from numba import njit

from pncli.plant.chamber import chamber_flows, port_constants
from pncli.plant.friction import end_stop_force, lugre, stribeck
from pncli.plant.layout import P, X
from pncli.plant.platform import (factor_mass_matrix, inertia_about_origin, pad_force, platform_wrench,
                                  rotation_from_trig, rpy_rates, solve_factored)
from pncli.pneumatics import R_GAS

__all__ = ["FLAGS", "rhs", "rhs_body", "rhs_constants", "rhs_eval", "valve_switch", "make_workspace", "WS_ROWS"]

#: Floating-point flags of the right-hand side and the integrator (all fast-math flags except
#: nnan and ninf: the step-size control must see a NaN error estimate as a rejection).
FLAGS = {"nsz", "arcp", "contract", "afn", "reassoc"}

# rows of the workspace after J^T's six: per leg, the rod displacement and rate, m R / V,
# the pressure, the Stribeck factor, the axial force
_L, _LD, _MRV, _P, _STR, _F = 6, 7, 8, 9, 10, 11
#: Rows of the workspace array.
WS_ROWS = 12


@njit(cache=True)
def make_workspace():
    """Scratch of :func:`rhs`: one ``(WS_ROWS, 6)`` array.

    Rows 0-5 are ``J^T`` (row ``i``: leg ``i``'s unit vector and moment arm), the rest
    per-leg quantities between the passes of an evaluation (column = leg).  Callable
    from Python and from numba (allocated once per period, not per evaluation).
    """
    return np.empty((WS_ROWS, 6))


@njit(cache=True, fastmath=FLAGS, error_model="numpy")
def rhs(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws):
    """Time derivative of the state; fills ``out`` (NX,), returns the pad force (N).

    ``valve`` (6,) 1 = coil-side open to supply, 0 = open to exhaust; ``fpush`` the
    finger's push force (N); ``flink`` (6,) compressive forces along the links (N);
    ``fing`` (10,) finger line origin (3, home frame), inward unit direction (3),
    contact point in the platform frame (3), 1.0 if the finger is present; ``ws`` the
    scratch array of :func:`make_workspace`.
    """
    return rhs_body(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws)


@njit(inline="always")
def rhs_body(x, valve, fpush, flink, prm, base, plat, L0, fing, out, ws):
    """The body of :func:`rhs`, inlined (numba IR) into each caller: :func:`rhs_eval` with the
    constants of :func:`rhs_constants` (those take the caller's flags; :func:`rhs_eval` has its own)."""
    return rhs_eval(x, valve, fpush, flink, prm, rhs_constants(prm), base, plat, L0, fing, out, ws)


@njit(inline="always")
def rhs_constants(prm):
    """What an evaluation needs that depends on the parameters only: ``(port constants, 1 / v_s)``.

    The ports' constants are those of :func:`~pncli.plant.chamber.port_constants` (six
    divisions and four square roots); the integrator computes them once per period.
    """
    return port_constants(prm), 1.0 / prm[P.VS]


@njit(cache=True, fastmath=FLAGS, error_model="numpy", forceinline=True)
def rhs_eval(x, valve, fpush, flink, prm, cst, base, plat, L0, fing, out, ws):
    """:func:`rhs_body` given ``cst = rhs_constants(prm)``.

    Compiled once with :data:`FLAGS`, and inlined by LLVM (``forceinline``) into the
    integrator's single call site (the module docstring says why not in numba IR).
    """
    pc, inv_vs = cst
    # one sine and cosine per angle, for the rotation and the roll-pitch-yaw rates
    cf, sf = np.cos(x[X.RPY]), np.sin(x[X.RPY])
    ct, st = np.cos(x[X.RPY + 1]), np.sin(x[X.RPY + 1])
    cps, sps = np.cos(x[X.RPY + 2]), np.sin(x[X.RPY + 2])
    Rt = rotation_from_trig(cf, sf, ct, st, cps, sps)
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = Rt
    h0, h1, h2 = x[X.POS], x[X.POS + 1], x[X.POS + 2]
    v0, v1, v2 = x[X.VEL], x[X.VEL + 1], x[X.VEL + 2]
    w0, w1, w2 = x[X.OMEGA], x[X.OMEGA + 1], x[X.OMEGA + 2]
    A = prm[P.AREA]
    pa, ps, Ts = prm[P.PA], prm[P.PS], prm[P.TS]
    vdead = prm[P.VDEAD]
    vmin = 0.05 * vdead
    for i in range(6):
        # the leg: length, unit vector n, moment arm r x n (row i of J^T), rate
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
        ws[i, 0] = nx
        ws[i, 1] = ny
        ws[i, 2] = nz
        ws[i, 3] = j3
        ws[i, 4] = j4
        ws[i, 5] = j5
        l = Li - L0[i]
        ws[_L, i] = l
        ws[_LD, i] = nx * v0 + ny * v1 + nz * v2 + j3 * w0 + j4 * w1 + j5 * w2
        # the chamber's pressure
        V = vdead + A * l
        if V < vmin:
            V = vmin
        mR_V = x[X.MASS + i] * R_GAS / V
        p = mR_V * x[X.TEMP + i]
        ws[_MRV, i] = mR_V
        ws[_P, i] = p
    for i in range(6):
        ws[_STR, i] = stribeck(ws[_LD, i], inv_vs)
    M = prm[P.M]
    ci = inertia_about_origin(Rt, M, prm[P.COMZ], prm[P.IXX], prm[P.IYY], prm[P.IZZ])
    F = factor_mass_matrix(ws, prm[P.MROD], M, ci)
    stroke = prm[P.STROKE]
    kstop, cstop = prm[P.KSTOP], prm[P.CSTOP]
    s0, s1, bv = prm[P.S0], prm[P.S1], prm[P.BV]
    fc0, fcp, fsr = prm[P.FC], prm[P.FCP], prm[P.FSR]
    f0, ks = prm[P.F0], prm[P.KS]
    r_lam = prm[P.RLAM]
    hA = prm[P.HT] * prm[P.WALLA]
    Twall = prm[P.TWALL]
    for i in range(6):
        l, ld, p = ws[_L, i], ws[_LD, i], ws[_P, i]
        # the chamber through its valve
        q, dT, q_in, q_out = chamber_flows(valve[i], p, ws[_MRV, i], x[X.TEMP + i], x[X.MASS + i], A * ld,
                                           ps, pa, Ts, r_lam, pc, hA, Twall)
        out[X.MASS + i] = q
        out[X.TEMP + i] = dT
        out[X.M_IN + i] = q_in
        out[X.M_OUT + i] = q_out
        # the seal and the stops
        zd, ff = lugre(ld, x[X.BRISTLE + i], p - pa, fc0, fcp, fsr, ws[_STR, i], s0, s1, bv)
        out[X.BRISTLE + i] = zd
        fstop = end_stop_force(l, ld, stroke, kstop, cstop)
        ws[_F, i] = A * (p - pa) - (f0 + ks * l) - ff + fstop - flink[i]
    # J^T f, the leg forces on the platform, one component at a time (out of the loop above:
    # six sums carried through it slowed it by 6 %)
    jf0 = jf1 = jf2 = jf3 = jf4 = jf5 = 0.0
    for i in range(6):
        jf0 += ws[i, 0] * ws[_F, i]
    for i in range(6):
        jf1 += ws[i, 1] * ws[_F, i]
    for i in range(6):
        jf2 += ws[i, 2] * ws[_F, i]
    for i in range(6):
        jf3 += ws[i, 3] * ws[_F, i]
    for i in range(6):
        jf4 += ws[i, 4] * ws[_F, i]
    for i in range(6):
        jf5 += ws[i, 5] * ws[_F, i]
    # the platform
    W0, W1, W2, W3, W4, W5 = platform_wrench((jf0, jf1, jf2, jf3, jf4, jf5), M, prm[P.G], ci, w0, w1, w2)
    # the finger (no array is read or written inside the branch: that would cost reference counts)
    line = (fing[0], fing[1], fing[2], fing[3], fing[4], fing[5], fing[6], fing[7], fing[8])
    s_f, v_f = x[X.FING_S], x[X.FING_V]
    kpad, k3pad, bpad, bf, mf = prm[P.KPAD], prm[P.K3PAD], prm[P.BPAD], prm[P.BF], prm[P.MF]
    fpad = ds_f = dv_f = 0.0
    if fing[9] > 0.5:
        fpad, rc0, rc1, rc2 = pad_force(Rt, h0, h1, h2, v0, v1, v2, w0, w1, w2, line, s_f, v_f, kpad, k3pad, bpad)
        Fx, Fy, Fz = fpad * line[3], fpad * line[4], fpad * line[5]
        W0 += Fx
        W1 += Fy
        W2 += Fz
        W3 += rc1 * Fz - rc2 * Fy
        W4 += rc2 * Fx - rc0 * Fz
        W5 += rc0 * Fy - rc1 * Fx
        ds_f = v_f
        dv_f = (fpush - fpad - bf * v_f) / mf
    out[X.FING_S] = ds_f
    out[X.FING_V] = dv_f
    a0, a1, a2, a3, a4, a5 = solve_factored(F, (W0, W1, W2, W3, W4, W5))
    # pose kinematics
    phid, thetad, psid = rpy_rates(ct, st, cps, sps, w0, w1, w2)
    out[X.POS] = v0
    out[X.POS + 1] = v1
    out[X.POS + 2] = v2
    out[X.RPY] = phid
    out[X.RPY + 1] = thetad
    out[X.RPY + 2] = psid
    out[X.VEL] = a0
    out[X.VEL + 1] = a1
    out[X.VEL + 2] = a2
    out[X.OMEGA] = a3
    out[X.OMEGA + 1] = a4
    out[X.OMEGA + 2] = a5
    return fpad


@njit(cache=True, fastmath=FLAGS, error_model="numpy", forceinline=True)
def valve_switch(x, valve, switched, prm, cst, out, ws):
    """The derivative ``out`` at ``x`` after the valves of bit mask ``switched`` changed (inlined by LLVM, as :func:`rhs_eval`).

    ``out`` and ``ws`` must hold the last evaluation (:func:`rhs_eval`), at this ``x``.  A
    valve changes nothing but its chamber's port flows and temperature rate, so only
    those are computed again, by the same code, for the chambers whose valve switched
    (``valve`` is the new state); the integrator uses it at a valve edge inside a period
    instead of a whole evaluation.
    """
    pc = cst[0]
    A = prm[P.AREA]
    pa, ps, Ts, r_lam = prm[P.PA], prm[P.PS], prm[P.TS], prm[P.RLAM]
    hA = prm[P.HT] * prm[P.WALLA]
    Twall = prm[P.TWALL]
    for i in range(6):
        if (switched >> i) & 1:
            q, dT, q_in, q_out = chamber_flows(valve[i], ws[_P, i], ws[_MRV, i], x[X.TEMP + i], x[X.MASS + i],
                                               A * ws[_LD, i], ps, pa, Ts, r_lam, pc, hA, Twall)
            out[X.MASS + i] = q
            out[X.TEMP + i] = dT
            out[X.M_IN + i] = q_in
            out[X.M_OUT + i] = q_out
