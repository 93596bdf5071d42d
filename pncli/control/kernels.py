"""Numba kernels of the Fig. 3 controller: one control period in one compiled call.

:func:`controller_step` is :meth:`pncli.control.position.PositionController.step` after
Eq. 11, block by block in the same order and with the same equations as the NumPy
implementation there (``PositionController(..., compiled=False)``), which stays the
reference: ``tests/test_control_compiled.py`` holds the two to round-off on the sensor
stream of a closed-loop run.  Each block of Fig. 3 is one small function below, named as
in :mod:`pncli.control.position` and docs/control.md.

The controller reads only the sensor sample (rods, pressures); the kernels are given
nothing else of the rig but the controller's own nominal numbers.  Matrix-vector products
go through BLAS (``np.dot``) as NumPy's ``@`` does, so they give NumPy's bits; the two
6x6 solves (Gaussian elimination with partial pivoting,
:func:`pncli.kinematics._kernels.solve_pivoted`, not LAPACK: numba compiles its binding in
seconds on a cold cache) and the sums written as loops agree with NumPy to round-off.

Array layouts (all float64, C order)
------------------------------------
``prm``
    the controller's scalars, packed by :func:`pack_controller` (indices ``P_*``).
``S, x`` of a block
    :attr:`pncli.control.blocks.DiagonalBlock.S` (the system matrix ``[[A, B], [C, D]]``
    of each channel) and its state, advanced in place (:func:`block_step`).
``state`` (3, 6)
    rows ``ST_H`` (the last pose, FK's warm start), ``ST_L_PREV`` (the last rod
    reading, for the velocity), ``ST_PI`` (the pressure loop's integrators).
``out`` (8, 6)
    rows ``OUT_*``: duties, ``H``, ``H_d``, the model ``G_r H_d``, ``sL_d``, ``sL``,
    ``P_d``, ``D_hat``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pncli.kinematics import _kernels as K
from pncli.pneumatics import iso6358_flow

__all__ = ["pack_controller", "block_step", "duty_for_pressure", "pressure_loop", "gravity_links",
           "known_force", "inertial_links", "clamp_to_stroke", "controller_step",
           "OUT_DUTY", "OUT_H", "OUT_H_D", "OUT_H_MODEL", "OUT_SL_D", "OUT_SL", "OUT_P_CMD", "OUT_DOB", "N_OUT"]

# -- the packed scalars (pack_controller) -------------------------------------------------
(P_PERIOD, P_AREA, P_PRELOAD, P_RATE, P_GAIN, P_TI, P_SUPPLY, P_ATM, P_TEMP, P_C_SUPPLY, P_B_SUPPLY,
 P_C_EXHAUST, P_B_EXHAUST, P_T_ON, P_T_OFF, P_FK_TOL, P_FK_ITER, P_MARGIN, P_STROKE, P_MASS, P_COM,
 P_GRAVITY, P_M_N, P_INERTIA_FF) = range(24)
N_PRM = 24
#: the ISO 6358 laminar limit of the controller's valve model (pncli.control.valve)
R_LAM = 0.995
#: gravity of the weight feed-forward, m/s^2 (PositionController._gravity_links)
GRAVITY_M_PER_S2 = 9.81

ST_H, ST_L_PREV, ST_PI = 0, 1, 2
OUT_DUTY, OUT_H, OUT_H_D, OUT_H_MODEL, OUT_SL_D, OUT_SL, OUT_P_CMD, OUT_DOB = range(8)
N_OUT = 8


def pack_controller(cp, stroke_m: float) -> np.ndarray:
    """The scalars of a :class:`~pncli.control.params.ControllerParams` the kernels read (``P_*``)."""
    p = np.zeros(N_PRM)
    p[P_PERIOD] = cp.period_s
    p[P_AREA] = cp.area_m2
    p[P_PRELOAD] = cp.spring_preload_N
    p[P_RATE] = cp.spring_rate_N_per_m
    p[P_GAIN] = cp.pressure_gain_per_Pa
    p[P_TI] = cp.pressure_integral_time_s
    p[P_SUPPLY] = cp.supply_gauge_Pa
    p[P_ATM] = cp.atmosphere_Pa
    p[P_TEMP] = cp.temperature_K
    p[P_C_SUPPLY] = cp.valve_supply_C_m3_per_s_Pa
    p[P_B_SUPPLY] = cp.valve_supply_b
    p[P_C_EXHAUST] = cp.valve_exhaust_C_m3_per_s_Pa
    p[P_B_EXHAUST] = cp.valve_exhaust_b
    p[P_T_ON] = cp.valve_opening_delay_s
    p[P_T_OFF] = cp.valve_closing_delay_s
    p[P_FK_TOL] = cp.fk_tolerance_m
    p[P_FK_ITER] = cp.fk_max_iterations
    p[P_MARGIN] = cp.stroke_margin_m
    p[P_STROKE] = stroke_m
    p[P_MASS] = cp.platform_mass_kg
    p[P_COM] = cp.platform_com_above_centre_m
    p[P_GRAVITY] = GRAVITY_M_PER_S2
    p[P_M_N] = cp.m_n_kg
    p[P_INERTIA_FF] = 1.0 if cp.inertia_feedforward else 0.0
    return p


# -- the blocks ---------------------------------------------------------------------------
@njit(cache=True)
def block_step(S, x, u, y):
    """One sample of a bank of SISO channels (:class:`~pncli.control.blocks.DiagonalBlock`).

    Per channel ``i``: ``y_i = C_i x_i + D_i u_i``, then ``x_i⁺ = A_i x_i + B_i u_i``, with
    ``S_i = [[A_i, B_i], [C_i, D_i]]``; ``x`` is advanced in place, ``y`` written.
    """
    n, m = x.shape
    tmp = np.empty(m)
    for i in range(n):
        acc = 0.0
        for j in range(m):
            acc += S[i, m, j] * x[i, j]
        y[i] = acc + S[i, m, m] * u[i]
        for j in range(m):
            a = 0.0
            for k in range(m):
                a += S[i, j, k] * x[i, k]
            tmp[j] = a + S[i, j, m] * u[i]
        for j in range(m):
            x[i, j] = tmp[j]


@njit(cache=True, inline="always")
def duty_for_pressure(p_gauge, prm):
    """The valve inverse (feed-forward duty, 0..1) for mean gauge pressure ``p_gauge`` (Pa).

    The PWM period's mass balance ``t_open q_in(p) = (T - t_open) q_out(p)``, ISO 6358 flows,
    ``d = (t_open + t_on - t_off) / T`` (:func:`pncli.control.valve.duty_for_pressure`).
    """
    pa = prm[P_ATM]
    ps = prm[P_SUPPLY] + pa
    T = prm[P_TEMP]
    p = min(max(p_gauge + pa, pa), ps)
    qi = iso6358_flow(ps, p, T, prm[P_C_SUPPLY], prm[P_B_SUPPLY], R_LAM)
    qo = iso6358_flow(p, pa, T, prm[P_C_EXHAUST], prm[P_B_EXHAUST], R_LAM)
    frac = qo / (qi + qo) if (qi + qo) > 0 else 0.0
    Tp = prm[P_PERIOD]
    d = (frac * Tp + prm[P_T_ON] - prm[P_T_OFF]) / Tp
    if frac <= 0.0:
        d = 0.0
    if frac >= 1.0:
        d = 1.0
    return min(max(d, 0.0), 1.0)


@njit(cache=True, inline="always")
def pressure_loop(p_cmd, p_meas, pi, prm, duty):
    """G_p: valve inverse feed-forward plus PI on the pressure error, anti-windup.

    ``duty = valve⁻¹(P_d) + g e + I``, ``I⁺ = I + g T/T_i e`` except while the duty is
    saturated in the direction of the error (frozen); ``pi`` (the integrators) in place.
    """
    g = prm[P_GAIN]
    gi = g * prm[P_PERIOD] / prm[P_TI]
    for i in range(p_cmd.shape[0]):
        e = p_cmd[i] - p_meas[i]
        base = duty_for_pressure(p_cmd[i], prm) + g * e
        trial = pi[i] + gi * e
        d = base + trial
        if not ((d > 1.0 and e > 0) or (d < 0.0 and e < 0)):
            pi[i] = trial
        duty[i] = min(max(base + pi[i], 0.0), 1.0)


@njit(cache=True, inline="always")
def gravity_links(h, prm, base, plat, f):
    """Axial link forces that carry the platform's weight at pose ``h``: ``f = J_t⁻ᵀ (−W_g)``.

    ``W_g``: the weight of the nominal mass about the compliance centre, its centre of mass
    ``P_COM`` above it in the platform frame (StewartGeometry.weight_link_forces).  Zero
    when the nominal mass is 0.
    """
    mass = prm[P_MASS]
    if mass <= 0:
        for i in range(6):
            f[i] = 0.0
        return
    _, n, r = K.leg_vectors(h, base, plat)
    Jt = K.twist_jacobian(n, r)
    R = K.rot_rpy(h[3], h[4], h[5])
    com = prm[P_COM]
    c0, c1, c2 = R[0, 2] * com, R[1, 2] * com, R[2, 2] * com
    fz = -mass * prm[P_GRAVITY]            # the weight (0, 0, fz), and its moment c x F_g
    w = np.empty(6)
    w[0] = -0.0
    w[1] = -0.0
    w[2] = -fz
    w[3] = -(c1 * fz - c2 * 0.0)
    w[4] = -(c2 * 0.0 - c0 * fz)
    w[5] = -(c0 * 0.0 - c1 * 0.0)
    JtT = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            JtT[i, j] = Jt[j, i]
    x, ok = K.solve_pivoted(JtT, w)
    if not ok:
        raise np.linalg.LinAlgError("Matrix is singular to machine precision.")
    for i in range(6):
        f[i] = x[i]


@njit(cache=True, inline="always")
def known_force(rod, h, prm, base, plat, f):
    """The link forces the controller knows, fed forward: return spring + the platform's weight."""
    gravity_links(h, prm, base, plat, f)
    for i in range(6):
        f[i] = prm[P_PRELOAD] + prm[P_RATE] * rod[i] + f[i]


@njit(cache=True, inline="always")
def inertial_links(J, acc, M, m_n, f):
    """Adds the platform's inertia for the model's acceleration, less C2's share: ``J⁻ᵀ M a − m_n J a``."""
    Ma = np.dot(M, acc)
    Ja = np.dot(J, acc)
    JT = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            JT[i, j] = J[j, i]
    a, ok = K.solve_pivoted(JT, Ma)
    if not ok:
        raise np.linalg.LinAlgError("Matrix is singular to machine precision.")
    for i in range(6):
        f[i] += a[i] - m_n * Ja[i]


@njit(cache=True, inline="always")
def _in_stroke(h, s, prm, base, plat, L0):
    """Every rod of pose ``s h`` inside the stroke by the margin."""
    hs = np.empty(6)
    for i in range(6):
        hs[i] = h[i] * s
    L, _, _ = K.leg_vectors(hs, base, plat)
    m = prm[P_MARGIN]
    hi = prm[P_STROKE] - m
    for i in range(6):
        li = L[i] - L0[i]
        if not (li >= m and li <= hi):
            return False
    return True


@njit(cache=True, inline="always")
def clamp_to_stroke(h_d, prm, base, plat, L0):
    """The factor (≤ 1) that pulls ``h_d`` toward home until every rod is inside the stroke.

    1 when it already is; else 30 bisections of the ray from home (StewartGeometry.ray_limit).
    """
    if _in_stroke(h_d, 1.0, prm, base, plat, L0):
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if _in_stroke(h_d, mid, prm, base, plat, L0):
            lo = mid
        else:
            hi = mid
    return lo


# -- one period ----------------------------------------------------------------------------
@njit(cache=True)
def controller_step(prm, base, plat, L0, M, S_gr, x_gr, S_c1, x_c1, S_acc, x_acc, S_q, x_q, S_qn, x_qn,
                    S_c2, x_c2, state, rod, pressure, h_d_wanted, out):
    """One period of Fig. 3 after Eq. 11: the sensor sample and ``H_d`` in, the duties out.

    1. Newton-Raphson FK of the measured rods, warm-started from ``state[ST_H]`` (§3.2).
    2. ``H_d`` kept inside the stroke (:func:`clamp_to_stroke`).
    3. The model ``G_r H_d`` (Eq. 1); ``sH_d = C1 (H_d − H)``.
    4. ``sL_d = J(H) sH_d`` (Eq. 2); ``sL`` the backward difference of the rods.
    5. DOB ``D̂ = Q (A P − F_known) − Q (m_n s + b_n) sL``; ``F_known`` the spring and weight
       (+ the inertia of ``s² G_r H_d``); phase lead ``P_d = C2 sL_d + (D̂ + F_known)/A``,
       clipped to 0..supply.
    6. Pressure loop G_p (:func:`pressure_loop`) -> duties.

    Writes ``out`` (rows ``OUT_*``) and advances every block and ``state`` in place.
    Returns ``(fk_iterations, fk_residual_m, converged, clamp_factor)``; when FK does not
    converge nothing is advanced.
    """
    T = prm[P_PERIOD]
    area = prm[P_AREA]
    Lt = np.empty(6)
    for i in range(6):
        Lt[i] = rod[i] + L0[i]
    h, it, res, ok = K.fk_newton(Lt, state[ST_H], base, plat, prm[P_FK_TOL], int(prm[P_FK_ITER]))
    if not ok:
        return it, res, False, 1.0
    for i in range(6):   # element by element: a slice assignment compiles numba's shape-error messages
        state[ST_H, i] = h[i]
        out[OUT_H, i] = h[i]
    # Eq. 11's H_d, inside the stroke
    s = clamp_to_stroke(h_d_wanted, prm, base, plat, L0)
    h_d = out[OUT_H_D]
    n_w = 0.0
    n_d = 0.0
    for i in range(6):
        h_d[i] = h_d_wanted[i] if s == 1.0 else h_d_wanted[i] * s
        n_w += h_d_wanted[i] * h_d_wanted[i]
        n_d += h_d[i] * h_d[i]
    clamp = np.sqrt(n_d) / np.sqrt(n_w) if n_w > 0 else 1.0
    # G_r (Eq. 1) and C1
    block_step(S_gr, x_gr, h_d, out[OUT_H_MODEL])
    e = np.empty(6)
    for i in range(6):
        e[i] = h_d[i] - h[i]
    shd = np.empty(6)
    block_step(S_c1, x_c1, e, shd)
    # Eq. 2 and the measured link velocity
    J = K.hand_jacobian(h, base, plat)
    sld = out[OUT_SL_D]
    v = out[OUT_SL]
    l_prev = state[ST_L_PREV]
    sld_J = np.dot(J, shd)
    for i in range(6):
        sld[i] = sld_J[i]
    for i in range(6):
        v[i] = (rod[i] - l_prev[i]) / T
        l_prev[i] = rod[i]
    # the known link forces, the observer and the phase lead
    f_known = np.empty(6)
    known_force(rod, h, prm, base, plat, f_known)
    acc = np.empty(6)
    block_step(S_acc, x_acc, h_d, acc)
    if prm[P_INERTIA_FF] != 0.0:
        inertial_links(J, acc, M, prm[P_M_N], f_known)
    u = np.empty(6)
    for i in range(6):
        u[i] = area * pressure[i] - f_known[i]
    q = np.empty(6)
    block_step(S_q, x_q, u, q)
    qn = np.empty(6)
    block_step(S_qn, x_qn, v, qn)
    dob = out[OUT_DOB]
    for i in range(6):
        dob[i] = q[i] - qn[i]
    p_ff = np.empty(6)
    block_step(S_c2, x_c2, sld, p_ff)
    p_cmd = out[OUT_P_CMD]
    for i in range(6):
        p_cmd[i] = min(max(p_ff[i] + (dob[i] + f_known[i]) / area, 0.0), prm[P_SUPPLY])
    # G_p
    pressure_loop(p_cmd, pressure, state[ST_PI], prm, out[OUT_DUTY])
    return it, res, True, clamp
