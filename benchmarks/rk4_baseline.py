"""The former fixed-step RK4 integrator of the simulated rig, kept as a benchmark baseline.

The simulator's integrator until version 0.1; :func:`pncli.plant.integrator.dp54_period`
replaced it (docs/simulator-performance.md, "Why not fixed-step RK4 any more").  Same
valve segments, same right-hand side (:func:`pncli.plant.rhs.rhs_body`, inlined at one
call site), each segment cut into ``ceil(len / max_step)`` equal steps.

Used by ``benchmarks/sim_rtf.py`` (its RTF and the accuracy table).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pncli.plant.integrator import FLAGS, eval_at
from pncli.plant.layout import NX
from pncli.plant.rhs import make_workspace
from pncli.plant.schedule import schedule_period

__all__ = ["advance_period", "simulate_rk4"]


@njit(cache=True, fastmath=FLAGS, error_model="numpy")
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
                eval_at(xt, tau, valve, fp0, fp1, fl0, fl1, Tp, prm, base, plat, L0, fing, K[st], fl, ws)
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
    """
    n = x.shape[0]
    return _rk4_period(x, nseg, seg_t, seg_v, Tp, fp0, fp1, fl0, fl1, prm, base, plat, L0, fing,
                       max_step, open_time, np.empty((4, n)), np.empty(n), np.empty(6),
                       np.empty(6, dtype=np.int64), make_workspace())


def simulate_rk4(rig_params, duties_sequence, x0, max_step_s: float = 2e-4, full_output: bool = False):
    """The simulator with RK4 at ``max_step_s`` from ``x0`` over the duties; states at the period ends.

    As ``simulate_fast`` of the reference harness: no finger, no link forces.
    ``full_output``: also return the number of right-hand-side evaluations.
    """
    from pncli.plant.rig import SimulatedRig

    D = np.asarray(duties_sequence, float).reshape(-1, 6)
    rig = SimulatedRig(rig_params, seed=0, initial="vented")
    rig.x[:] = x0
    X = np.empty((D.shape[0], NX))
    v = rig_params.valve
    z6 = np.zeros(6)
    steps = 0
    for k in range(D.shape[0]):
        nseg = schedule_period(np.clip(D[k], 0.0, 1.0), rig.period_s, v.opening_delay_s, v.closing_delay_s,
                               v.pwm_resolution_s, rig._coil_prev, rig._valve_now, rig._ev_t, rig._ev_s,
                               rig._ev_n, rig._seg_t, rig._seg_v)
        steps += advance_period(rig.x, nseg, rig._seg_t, rig._seg_v, rig.period_s, 0.0, 0.0, z6, z6,
                                rig.prm, rig._base, rig._plat, rig._L0, rig._fing, max_step_s, rig._open_time)
        X[k] = rig.x
    return (X, 4 * steps) if full_output else X
