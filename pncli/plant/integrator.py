"""The plant's integrator: error-controlled Dormand-Prince 5(4) over one PWM period.

The period is integrated segment by segment (constant valve state, boundaries from
:func:`pncli.plant.schedule.schedule_period`), so no step straddles a valve switching
instant; inside a segment the step follows the local error estimate with PI step-size
control.  Tolerances and accuracy against the DOP853 reference:
docs/simulator-performance.md.

The integrator calls the right-hand side at one call site only, so that its body
(:func:`pncli.plant.rhs.rhs_eval`, a function of its own that LLVM inlines: ``forceinline``)
is inlined once, with the constants that depend on the parameters only computed once per
period (:func:`pncli.plant.rhs.rhs_constants`) and each stage written to one scratch row
and copied to its own (a view per stage would cost two reference counts).  Its
floating-point flags (:data:`FLAGS`, those of :mod:`pncli.plant.rhs`) allow reassociation
and contraction but keep NaN and Inf semantics (the step-size control must see a NaN error
estimate as a rejection).
"""

import numpy as np
from numba import njit

from pncli.plant.layout import STATE_SCALE
from pncli.plant.rhs import FLAGS, rhs_constants, rhs_eval, valve_switch

__all__ = ["RTOL", "ATOL", "FIRST_STEP_S", "FLAGS", "GAVE_UP", "dp54_period", "eval_at", "eval_stage"]

#: The message of the ``RuntimeError`` :func:`dp54_period` raises when it cannot take a step.
GAVE_UP = "plant integrator: step size underflow"


@njit(cache=True, fastmath=FLAGS, error_model="numpy", inline="always")
def eval_at(x, tau, valve, fp0, fp1, fl0, fl1, Tp, prm, base, plat, L0, fing, out, fl, ws):
    """:func:`~pncli.plant.rhs.rhs` at ``tau`` s into the period (push and link forces linear over the period)."""
    eval_stage(x, tau, valve, fp0, fp1, fl0, fl1, Tp, prm, rhs_constants(prm), base, plat, L0, fing, out, fl, ws)


@njit(cache=True, fastmath=FLAGS, error_model="numpy", inline="always")
def eval_stage(x, tau, valve, fp0, fp1, fl0, fl1, Tp, prm, cst, base, plat, L0, fing, out, fl, ws):
    """:func:`eval_at` given ``cst = rhs_constants(prm)`` (inlined in numba IR into the caller, a few lines)."""
    a = tau / Tp
    for i in range(6):
        fl[i] = fl0[i] + (fl1[i] - fl0[i]) * a
    rhs_eval(x, valve, fp0 + (fp1 - fp0) * a, fl, prm, cst, base, plat, L0, fing, out, ws)


#: Relative tolerance of the Dormand-Prince 5(4) integrator, chosen from the sensors: it keeps
#: the rod lengths within half a potentiometer step (1.83 um of 3.66 um) of the DOP853
#: reference on every scenario measured (worst 1.6 um; pressures within 8 Pa of a 122 Pa
#: step), for 19 % fewer evaluations than 2e-6 (docs/simulator-performance.md).
RTOL = 1e-5
#: Absolute tolerance per state (``STATE_SCALE``: :mod:`pncli.plant.layout`).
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


@njit(cache=True, fastmath=FLAGS, error_model="numpy")
def dp54_period(x, nseg, seg_t, seg_v, Tp, fp0, fp1, fl0, fl1, prm, base, plat, L0, fing,
                max_step, rtol, atol, open_time, wk, fl, valve, ws, stats):
    """Integrate ``x`` over one PWM period with the error-controlled Dormand-Prince 5(4) pair.

    Segment by segment (constant valve state, boundaries ``seg_t``), so that no step
    straddles a valve switching instant; inside a segment the step follows the local
    error estimate (RMS over the states of ``err_i / (atol_i + rtol max(|x_i|, |x_new_i|))``
    <= 1) with PI step-size control, at most ``max_step``.  The step restarts at
    ``min(FIRST_STEP_S, max_step)`` every period, so the result depends on the state and
    the period's inputs only.  Finger push and link forces vary linearly across the
    period (``fp0 -> fp1``, ``fl0 -> fl1``).  At a valve edge inside the period the
    first stage is the last step's final one with the switched chambers' flows computed
    again (:func:`~pncli.plant.rhs.valve_switch`), not a whole evaluation.

    ``wk`` (9, n) scratch (the seven stages, the trial state, the stage being
    evaluated), ``fl`` (6,) scratch, ``valve`` (6,) int scratch, ``ws`` the
    :func:`~pncli.plant.rhs.make_workspace` array.  ``stats`` (3,) int accumulates
    accepted steps, rejected steps and right-hand-side evaluations (whole ones).
    ``open_time`` (6,) receives the time each valve spent open to supply.  Returns the
    number of accepted steps.
    """
    n = x.shape[0]
    k1, k2, k3, k4, k5, k6, k7, xt, kb = wk[0], wk[1], wk[2], wk[3], wk[4], wk[5], wk[6], wk[7], wk[8]
    cst = rhs_constants(prm)
    for i in range(6):
        open_time[i] = 0.0
    h = FIRST_STEP_S
    if h > max_step:
        h = max_step
    err_old = 1e-4
    accepted = 0
    have_k1 = False
    for s in range(nseg):
        t = seg_t[s]
        tb = seg_t[s + 1]
        switched = np.int64(0)   # not the literal 0: valve_switch would be compiled for that type too
        for i in range(6):
            if have_k1 and seg_v[s, i] != valve[i]:
                switched |= 1 << i
            valve[i] = seg_v[s, i]
            if valve[i] > 0:
                open_time[i] += tb - t
        if have_k1 and switched != 0:
            # a valve edge: the first stage of the next step is the last one's final stage
            # but for the switched chambers' flows (the workspace holds that evaluation)
            valve_switch(x, valve, switched, prm, cst, k1, ws)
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
                eval_stage(xt, tau, valve, fp0, fp1, fl0, fl1, Tp, prm, cst, base, plat, L0, fing, kb, fl, ws)
                for j in range(n):
                    wk[st, j] = kb[j]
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
                    raise RuntimeError(GAVE_UP)
            if h > max_step:
                h = max_step
    return accepted
