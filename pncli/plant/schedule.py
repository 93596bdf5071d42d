"""The valve schedule: one PWM period's duties turned into valve switching segments.

Each valve's coil is on from the period start for the duty times the period (at the
PWM resolution); the valve follows its coil after the opening or closing delay; a pulse
shorter than the delays is swallowed; edges past the period end wait for the next
period.  The integrator (:mod:`pncli.plant.integrator`) cuts the period at every valve
edge, so the valve state is constant inside each segment.
"""

import numpy as np
from numba import njit

__all__ = ["schedule_period"]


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
        # this period's coil edges (at most two), valve edge time and state
        ne = 0
        te0 = te1 = 0.0
        se0 = se1 = 0
        if on > 0.0 and coil_prev[i] == 0:
            te0, se0, ne = 0.0 + t_on, 1, 1
        if on <= 0.0 and coil_prev[i] == 1:
            te0, se0, ne = 0.0 + t_off, 0, 1
        if 0.0 < on < T:
            if ne == 0:
                te0, se0 = on + t_off, 0
            else:
                te1, se1 = on + t_off, 0
            ne += 1
        coil_prev[i] = 1 if on >= T else 0
        for k in range(ne):
            te, se = (te0, se0) if k == 0 else (te1, se1)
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
    # insertion sort of the few edge times (np.sort would cost seconds of compilation)
    for j in range(1, nt):
        tj = times[j]
        k = j - 1
        while k >= 0 and times[k] > tj:
            times[k + 1] = times[k]
            k -= 1
        times[k + 1] = tj
    ts = times
    nseg = 0
    seg_t[0] = 0.0
    prev_t = 0.0
    for j in range(nt + 1):
        tb = ts[j] if j < nt else T
        if tb > prev_t + 1e-12:
            for i in range(6):
                seg_v[nseg, i] = valve_now[i]
            seg_t[nseg + 1] = tb
            nseg += 1
            prev_t = tb
        if j < nt:
            for i in range(6):
                # apply every queued edge of leg i at time <= tb
                kk = 0
                while kk < ev_n[i] and ev_t[i, kk] <= tb + 1e-12:
                    valve_now[i] = ev_s[i, kk]   # valve_now advances with the segments
                    kk += 1
                if kk > 0:
                    for m in range(kk, ev_n[i]):
                        ev_t[i, m - kk] = ev_t[i, m]
                        ev_s[i, m - kk] = ev_s[i, m]
                    ev_n[i] -= kk
    for i in range(6):
        for k in range(ev_n[i]):
            ev_t[i, k] -= T
    return nseg
