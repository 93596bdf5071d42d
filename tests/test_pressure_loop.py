"""The pressure loop G_p: its measured step response against the nominal T_p used by C2 and Eq. 4."""

import numpy as np
from scipy.optimize import least_squares

from pncli.backends.sim import SimBackend
from pncli.control.params import load_controller
from pncli.control.position import PositionController


def measure_pressure_step(rig, cp):
    be = SimBackend(rig, seed=0)
    ctl = PositionController(cp, be.plant.geometry)
    be.plant.set_link_force(lambda t: np.full(6, 25.0))  # rods held on the retracted stop
    P, T = [], []
    with be:
        s = be.get_observation()
        for k in range(150):
            t = k * 0.01
            pc = np.full(6, 40e3 if t < 0.5 else 80e3)
            be.send_action(ctl._pressure_loop(pc, s.pressure_Pa))
            P.append(s.pressure_Pa.mean())
            T.append(t)
            s = be.get_observation()
    P, T = np.array(P), np.array(T)
    w = T >= 0.5
    tt, y = T[w] - 0.5, (P[w] - P[w][0]) / (80e3 - P[w][0])
    fit = least_squares(lambda p: (1 - np.exp(-tt / p[0])) - y, [0.01], bounds=([1e-4], [0.5]))
    return tt, y, float(fit.x[0])


def test_pressure_loop_reaches_its_command_and_matches_nominal_Tp(rig):
    cp = load_controller()
    tt, y, T_fit = measure_pressure_step(rig, cp)
    assert abs(np.mean(y[-20:]) - 1) < 0.01        # integral action: G_p(0) = 1
    assert abs(T_fit - cp.T_p_s) / cp.T_p_s < 0.2   # the nominal T_p is the measured one
    assert y.max() < 1.6                            # overshoot bounded (2-sample loop delay)
