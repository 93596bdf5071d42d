"""The pressure loop G_p: its blocked-rod step response against the controller file's T_p_blocked_s."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from pncli.backends.sim import SimBackend
from pncli.config.presets import preset_paths
from pncli.control.params import load_controller
from pncli.control.position import PositionController
from pncli.plant.params import load_rig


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


@pytest.mark.parametrize("preset", ["paper", "light"])
def test_pressure_loop_reaches_its_command_and_matches_the_blocked_rod_Tp(preset):
    """The blocked-rod step is one of the two time constants of the loop (docs/control.md); the
    controller file's ``T_p_blocked_s`` must be this measurement.  ``T_p_s`` (C2's lead, Eq. 4's
    ``G_p``) is the loop's lag with the link moving, measured by ``pncli identify`` (test_identify)."""
    choice = preset_paths(preset)
    rig, cp = load_rig(choice.rig), load_controller(choice.controller)
    tt, y, T_fit = measure_pressure_step(rig, cp)
    assert abs(np.mean(y[-20:]) - 1) < 0.01        # integral action: G_p(0) = 1
    assert abs(T_fit - cp.T_p_blocked_s) / cp.T_p_blocked_s < 0.2   # the file's value is the measured one
    assert y.max() < 1.6                            # overshoot bounded (2-sample loop delay)
