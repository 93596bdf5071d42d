"""The display's servo-compliance compensation (pncli.compliance.servo): model and controller."""

from types import SimpleNamespace

import numpy as np
import pytest

from pncli.compliance.frequency import eq17, r_model
from pncli.compliance.servo import (compensation_tf, r_with_compensation, reference_lag_s, reference_lead_tf,
                                   servo_compliance_rate, tracking_lag_s)
from pncli.compliance.loop import ComplianceLoop, SensorForce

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


def _ramp_through(loop, u, rate_N_per_s, ticks=200):
    """Feed the block a sensor force ``rate t`` along ``u`` for ``ticks`` periods; the last ``H_d``."""
    loop.feed(SensorForce(tuple(u)))
    for k in range(ticks):                    # 2 s of a force ramp: the filters settled
        h_d = loop.reference(k * loop.period_s, SimpleNamespace(force_N=rate_N_per_s * k * loop.period_s),
                             np.zeros(6))
    return h_d, rate_N_per_s * (ticks - 1) * loop.period_s * np.asarray(u)


U = np.array([5.0, -3.0, 2.0]) / np.linalg.norm([5.0, -3.0, 2.0])
KINV = np.diag([1 / 2720.0, 1 / 2720.0, 1 / 10880.0])


def test_compliance_block_adds_gamma_tau_times_the_force_rate():
    loop = ComplianceLoop(0.01)
    loop.set_stiffness([2720.0, 2720.0, 10880.0])
    tau = np.array([4e-4, 5e-4, 1e-4])
    loop.set_compensation(compensation_tf(0.8, tau, 0.1))
    h_d, f = _ramp_through(loop, U, 6.0)
    assert np.allclose(h_d[:3] + KINV @ f, 0.8 * tau * 6.0 * U, rtol=1e-3)
    loop.set_compensation(None)
    h_d, f = _ramp_through(loop, U, 6.0)
    assert np.allclose(h_d[:3], -KINV @ f)   # the paper's Eq. 11


def _display_compliance_slope(gamma, rho, T_d_s, K=2720.0):
    """``(H/F − K⁻¹)/s`` at a low frequency: the displayed compliance's first-order term (s)."""
    f = np.array([1e-3])
    s = 2j * np.pi * f
    R = r_model(f, IMP, 0.955, 8.0, 1.0, K, gamma, 0.1, rho, T_d_s)
    G_r = 64.0 / (s * s + 16.0 * s + 64.0)
    return ((G_r / R - 1 / K) / s)[0]


@pytest.mark.parametrize("T_d_s", [0.0, 0.03])
def test_gamma_and_rho_one_cancel_the_displayed_compliance_to_first_order(T_d_s):
    K = 2720.0
    tau = servo_compliance_rate(IMP[0], 0.955, 8.0, 1.0)
    T_r = reference_lag_s(8.0, 1.0)
    assert T_r == pytest.approx(0.25)
    # the paper's Eq. 11: the servo's compliance softens, the lag behind H_d stiffens
    assert _display_compliance_slope(0.0, 0.0, T_d_s, K).real == pytest.approx(tau - (T_r + T_d_s) / K, rel=0.02)
    # gamma alone leaves the lag: stiff whatever tau
    assert _display_compliance_slope(1.0, 0.0, T_d_s, K).real == pytest.approx(-(T_r + T_d_s) / K, rel=0.02)
    # both: what is left is small beside either term
    assert abs(_display_compliance_slope(1.0, 1.0, T_d_s, K)) < 0.02 * tau


def test_compliance_block_leads_the_displacement_by_rho_T_r_plus_T_d():
    loop = ComplianceLoop(0.01)
    loop.set_stiffness([2720.0, 2720.0, 10880.0])
    T_r, T_d = np.full(3, 0.25), np.array([0.028, 0.03, 0.032])
    loop.set_compensation(None, reference_lead_tf(1.0, T_r, 0.1, T_d))
    h_d, f = _ramp_through(loop, U, 6.0)
    assert np.allclose(h_d[:3] + KINV @ f, -(T_r + T_d) * (KINV @ (6.0 * U)), rtol=1e-3)


def test_tracking_lag_recovers_a_known_delay():
    t = np.arange(0.0, 3.0, 0.01)
    h_model = 1.0 - np.exp(-np.clip(t - 0.5, 0.0, None) / 0.2) * (t > 0.5)
    h = np.interp(t - 0.027, t, h_model) + 1e-4 * np.random.default_rng(0).standard_normal(t.size)
    assert tracking_lag_s(t, h, h_model) == pytest.approx(0.027, abs=1e-3)
    assert tracking_lag_s(t, h_model, h_model) == 0.0
