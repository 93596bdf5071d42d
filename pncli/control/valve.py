"""The controller's nominal model of the PWM valve: duty <-> mean chamber pressure.

A 3-port on-off valve driven by PWM has no "hold" position: within each period the
chamber is charged for the effective open time and exhausted for the rest.  At a
steady mean pressure ``p`` the mass in balances the mass out::

    t_open q_in(p) = (T - t_open) q_out(p),   d = (t_open + t_on - t_off) / T

(``q`` by ISO 6358 with the datasheet's C and b, ``t_on``/``t_off`` the valve delays).
Its inverse is the valve nonlinearity that the pressure loop (G_p) compensates.  The
numbers are the controller's own (datasheet values), not the simulator's.
"""

from __future__ import annotations

import numpy as np

from pncli.pneumatics import iso6358_flow

__all__ = ["duty_for_pressure"]


def duty_for_pressure(p_gauge, cp) -> np.ndarray:
    """Feed-forward duty (0..1) that holds mean gauge pressure ``p_gauge`` (array, Pa).

    ``cp`` is a :class:`~pncli.control.params.ControllerParams`.
    """
    pa = cp.atmosphere_Pa
    ps = cp.supply_gauge_Pa + pa
    T = cp.temperature_K
    p = np.clip(np.asarray(p_gauge, float) + pa, pa, ps)
    out = np.empty(p.shape)
    for i, pi in enumerate(p.ravel()):
        qi = iso6358_flow(ps, pi, T, cp.valve_supply_C_m3_per_s_Pa, cp.valve_supply_b, 0.995)
        qo = iso6358_flow(pi, pa, T, cp.valve_exhaust_C_m3_per_s_Pa, cp.valve_exhaust_b, 0.995)
        frac = qo / (qi + qo) if (qi + qo) > 0 else 0.0
        out.ravel()[i] = frac
    Tp = cp.period_s
    d = (out * Tp + cp.valve_opening_delay_s - cp.valve_closing_delay_s) / Tp
    d = np.where(out <= 0.0, 0.0, d)
    d = np.where(out >= 1.0, 1.0, d)
    return np.clip(d, 0.0, 1.0)
