"""Each discrete block against its continuous transfer function, up to 0.3 x Nyquist."""

import numpy as np
import pytest

from pncli.control import blocks as B
from pncli.control.params import load_controller
from pncli.control.position import DISCRETISATION

DT = 0.01
F = np.linspace(0.05, 0.3 * 0.5 / DT, 60)  # Hz, up to 0.3 x Nyquist
#: bilinear (Tustin) maps s = j w to z = e^{j w_d T} with w_d = (2/T) tan(w T / 2): at 0.3 x
#: Nyquist the frequency axis is stretched by tan(x)/x - 1 = 7.9 %; the response of a block
#: whose corner lies in the band errs by at most about that much.
WARP = np.tan(0.3 * np.pi / 2) / (0.3 * np.pi / 2) - 1


def _compare(num, den, method, mag_tol, phase_tol_deg, extra_delay_s=0.0):
    blk = B.DiagonalBlock([(num, den)], DT, method)
    Hd = blk.freqresp(F)
    Hc = B.DiagonalBlock.continuous_freqresp(num, den, F) * np.exp(-2j * np.pi * F * extra_delay_s)
    mag = np.abs(np.abs(Hd) / np.abs(Hc) - 1)
    ph = np.degrees(np.abs(np.angle(Hd / Hc)))
    assert mag.max() < mag_tol, mag.max()
    assert ph.max() < phase_tol_deg, ph.max()


@pytest.fixture(scope="module")
def cp():
    return load_controller()


def test_reference_model_Gr_zoh(cp):
    # ZOH (step invariant) adds the hold's half-sample delay and sinc droop
    for wn, z in zip(cp.wn_rad_per_s, cp.zeta):
        num, den = B.tf_second_order(wn, z)
        _compare(num, den, DISCRETISATION["G_r"], 0.05, 3.0, extra_delay_s=DT / 2)


def test_c1_bilinear(cp):
    for wn, z in zip(cp.wn_rad_per_s, cp.zeta):
        _compare(*B.tf_c1(wn, z), DISCRETISATION["C1"], WARP + 0.01, 6.0)


def test_q_and_nominal_path_bilinear(cp):
    _compare(*B.tf_q(cp.T_q_s), DISCRETISATION["Q"], WARP + 0.01, 6.0)
    _compare(*B.tf_q_nominal(cp.T_q_s, cp.m_n_kg, cp.b_n_N_s_per_m), DISCRETISATION["Q_nominal"], WARP + 0.01, 6.0)


def test_c2_phase_lead_bilinear(cp):
    num, den = B.tf_c2(cp.m_n_kg, cp.b_n_N_s_per_m, cp.area_m2, cp.T_p_s, cp.T_c_s)
    _compare(num, den, DISCRETISATION["C2"], 2 * WARP + 0.01, 8.0)
    # a phase lead: positive phase across the band
    Hc = B.DiagonalBlock.continuous_freqresp(num, den, F)
    assert np.all(np.angle(Hc) > 0)


def test_step_response_of_zoh_model_is_exact_at_samples(cp):
    from scipy import signal
    num, den = B.tf_second_order(8.0, 1.0)
    blk = B.DiagonalBlock([(num, den)], DT, "zoh")
    y = np.array([blk.step([1.0])[0] for _ in range(100)])
    t = np.arange(100) * DT
    _, yc = signal.step((num, den), T=t)
    np.testing.assert_allclose(y, yc, atol=1e-9)


def test_valve_inverse_is_monotonic_and_spans_the_duty_range(cp):
    from pncli.control.valve import duty_for_pressure
    p = np.linspace(0, cp.supply_gauge_Pa, 200)
    d = duty_for_pressure(p, cp)
    assert d[0] == 0.0 and d[-1] == 1.0
    assert np.all(np.diff(d) >= 0)
