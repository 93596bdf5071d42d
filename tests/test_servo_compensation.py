"""The display's servo-compliance compensation (pncli.compliance.servo): model and controller."""

import numpy as np
import pytest

from pncli.compliance.frequency import eq17, r_model
from pncli.compliance.servo import compensation_tf, r_with_compensation, servo_compliance_rate
from pncli.control.params import load_controller
from pncli.control.position import PositionController
from pncli.plant.rig import SimulatedRig

IMP = (626.0, 0.0416, 0.005)   # an identified Eq. 17 (K_i N/m, T_2 s, T_1 s)


def test_without_compensation_r_is_eq12b():
    f = np.logspace(-2, 0.5, 20)
    s = 2j * np.pi * f
    L = eq17(s, *IMP) * 0.955 * 64.0 / (s + 16.0)
    assert np.allclose(r_with_compensation(L, 2720.0, 0.0, 1e-3, 0.1, s), L / (1 + L / 2720.0))


@pytest.mark.parametrize("gamma", [0.0, 0.5, 0.8])
def test_compensation_removes_its_fraction_of_the_servo_compliance_at_low_frequency(gamma):
    K = 2720.0
    f = np.array([1e-3, 3e-3])
    R = r_model(f, IMP, 0.955, 8.0, 1.0, K, gamma, 0.1)
    s = 2j * np.pi * f
    tau = servo_compliance_rate(IMP[0], 0.955, 8.0, 1.0)
    assert tau == pytest.approx(2.0 / (626.0 * 0.955 * 8.0))
    # 1/R - 1/K is the servo's compliance left: (1 - gamma) tau s at low frequency
    left = (1 / R - 1 / K) / (tau * s)
    assert np.allclose(left, 1 - gamma, atol=0.02)
    assert np.allclose(np.abs(R[0]), K, rtol=1e-3)   # the static gain stays K


def test_controller_adds_gamma_tau_times_the_force_rate(rig):
    cp = load_controller()
    ctl = PositionController(cp, SimulatedRig(rig, seed=0).geometry)
    Kinv = np.diag([1 / 2720.0, 1 / 2720.0, 1 / 10880.0, 0, 0, 0])
    ctl.set_compliance(Kinv)
    tau = np.array([4e-4, 5e-4, 1e-4])
    ctl.set_compensation(compensation_tf(0.8, tau, 0.1))
    rate = np.array([5.0, -3.0, 2.0, 0.0, 0.0, 0.0])    # N/s
    for k in range(200):                                 # 2 s of a force ramp: filter settled
        f = rate * k * cp.period_s
        h_d = ctl.compliance_step(np.zeros(6), f)
    assert np.allclose(h_d[:3] + Kinv[:3, :3] @ f[:3], 0.8 * tau * rate[:3], rtol=1e-3)
    ctl.set_compensation(None)
    assert np.allclose(ctl.compliance_step(np.zeros(6), f), -Kinv @ f)   # the paper's Eq. 11
