"""The compiled tick against its NumPy reference: the controller (pncli.control.kernels against
``PositionController(compiled=False)``), the blocks, the valve inverse, the sensors, the truth and
the backend's duty cleaning."""

import dataclasses

import numpy as np
import pytest

from pncli.backends.base import SensorSample
from pncli.backends.sim import SimBackend, clean_duties
from pncli.config.presets import preset_paths
from pncli.control import blocks as B
from pncli.control import kernels as CK
from pncli.control.params import load_controller
from pncli.control.position import PositionController
from pncli.control.valve import duty_for_pressure
from pncli.errors import KinematicsError
from pncli.experiments.phases import lift_reference
from pncli.kinematics._kernels import rpy_rate_matrix
from pncli.plant.params import load_rig
from pncli.plant.rig import SimulatedRig
from pncli.plant.sensors import SensorModel

FIELDS = ("duties", "h", "h_d", "h_model", "sl_d_m_per_s", "sl_m_per_s", "p_cmd_Pa", "dob_N", "fk_residual_m",
          "clamp_factor")
#: round-off: the two paths sum in different orders (loops against BLAS, LAPACK's LU)
RTOL = 1e-12


def _closed_loop(preset, compliance=False, seconds=3.0):
    """A closed loop driven by the compiled controller, the reference fed the same samples; yields
    both outputs every period.  Lift, an x step, a roll step, a z reference beyond the stroke
    (clamped), and with ``compliance`` Eq. 11 with a force."""
    rig = load_rig(preset)
    cp = load_controller(preset_paths(preset).controller)
    be = SimBackend(rig, seed=3)
    geo = be.plant.geometry
    fast, ref_ctl = PositionController(cp, geo), PositionController(cp, geo, compiled=False)
    assert fast.compiled and not ref_ctl.compiled
    Kinv = np.diag([1 / 2720.0, 1 / 2720.0, 1 / 10880.0, 0.0, 0.0, 0.0])
    with be:
        s = be.get_observation()
        lift = lift_reference(geo.forward(s.rod_m).h, 1.0)

        def ref(t):
            if t < 1.0:
                return lift(t)
            h = np.zeros(6)
            h[0] = 0.003 if t >= 1.5 else 0.0
            h[3] = 0.05 if t >= 2.0 else 0.0
            if 2.5 <= t < 2.7:
                h[2] = 0.05          # far beyond the stroke
            return h

        t0 = s.t_s
        for k in range(int(round(seconds / be.period_s))):
            t = s.t_s - t0
            h_d = ref(t)
            if compliance:   # Eq. 11's H_d = H_r - K^-1 F_m with a moving force, as the block gives it
                h_d = h_d - Kinv @ np.array([3.0 * np.sin(3 * t), -2.0, 4.0 * t, 0.0, 0.0, 0.0])
            a = fast.step(s, h_d)
            b = ref_ctl.step(s, h_d)
            yield a, b
            be.send_action(a.duties)
            s = be.get_observation()


@pytest.mark.parametrize("preset,compliance", [("paper", False), ("light", False), ("paper", True)])
def test_compiled_controller_equals_the_numpy_reference_to_round_off(preset, compliance):
    cp = load_controller(preset_paths(preset).controller)
    assert cp.inertia_feedforward == (preset == "paper")     # both branches of F_known
    worst = dict.fromkeys(FIELDS, 0.0)
    clamped = 0
    for a, b in _closed_loop(preset, compliance):
        assert a.fk_iterations == b.fk_iterations
        for f in FIELDS:
            va, vb = np.asarray(getattr(a, f), float), np.asarray(getattr(b, f), float)
            scale = float(np.max(np.abs(vb))) or 1.0
            worst[f] = max(worst[f], float(np.max(np.abs(va - vb))) / scale)
        clamped += b.clamp_factor < 0.999
    assert clamped >= 10, "the stroke clamp was not exercised"
    assert max(worst.values()) < RTOL, worst


def test_compiled_controller_state_stays_the_controllers():
    """h, the rod memory and the pressure integrators are the controller's attributes in both paths."""
    rig = load_rig("light")
    cp = load_controller(preset_paths("light").controller)
    ctl = PositionController(cp, SimulatedRig(rig).geometry)
    rest = SensorSample(seq=0, t_s=0.0, rod_m=np.zeros(6), pressure_Pa=np.zeros(6), force_N=0.0)
    out = ctl.step(rest, np.zeros(6))
    np.testing.assert_array_equal(ctl.h, out.h)
    np.testing.assert_array_equal(ctl._l_prev, np.zeros(6))
    pi0 = ctl._pi.copy()
    ctl._pressure_loop(np.full(6, 5e4), np.zeros(6))       # the NumPy loop advances the same integrators
    assert np.all(ctl._pi > pi0)


def test_compiled_controller_raises_when_fk_does_not_converge():
    rig = load_rig("light")
    cp = dataclasses.replace(load_controller(preset_paths("light").controller), fk_max_iterations=1)
    ctl = PositionController(cp, SimulatedRig(rig).geometry)
    s0 = SensorSample(seq=0, t_s=0.0, rod_m=np.full(6, 0.0075), pressure_Pa=np.zeros(6), force_N=0.0)
    ctl.step(s0, np.zeros(6))
    h = ctl.h.copy()
    far = SensorSample(seq=1, t_s=0.01, rod_m=np.array([0.0, 0.015, 0.0, 0.015, 0.0, 0.015]),
                       pressure_Pa=np.zeros(6), force_N=0.0)
    with pytest.raises(KinematicsError, match="did not converge"):
        ctl.step(far, np.zeros(6))
    np.testing.assert_array_equal(ctl.h, h)          # nothing advanced


def test_block_step_equals_the_einsum_recursion():
    rng = np.random.default_rng(0)
    tfs = [B.tf_second_order(8.0, 1.0), B.tf_c1(8.0, 2.0), B.tf_c2(1.0, 30.0, 5e-4, 0.02, 0.004),
           B.tf_q_nominal(0.05, 1.0, 20.0)]
    fast, ref = B.DiagonalBlock(tfs, 0.01, "bilinear"), B.DiagonalBlock(tfs, 0.01, "bilinear")
    fast.reset(np.ones(4))
    ref.reset(np.ones(4))
    for _ in range(200):
        u = rng.normal(size=4)
        np.testing.assert_allclose(fast.step(u), ref.step_reference(u), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(fast.x, ref.x, rtol=1e-13, atol=1e-13)


def test_valve_inverse_kernel_equals_the_numpy_one():
    cp = load_controller()
    prm = CK.pack_controller(cp, 0.015)
    p = np.concatenate([np.linspace(-2e4, cp.supply_gauge_Pa + 2e4, 400), [0.0, cp.supply_gauge_Pa]])
    np.testing.assert_array_equal(np.array([CK.duty_for_pressure(v, prm) for v in p]), duty_for_pressure(p, cp))


def test_sensor_kernel_reads_the_same_stream_as_numpy():
    rig = load_rig()
    a = SensorModel(rig.sensors, np.random.default_rng(7))
    b = SensorModel(rig.sensors, np.random.default_rng(7))
    rng = np.random.default_rng(1)
    for _ in range(1500):                                 # past one block of 1024 draws
        rod, p, f = rng.uniform(0, 0.015, 6), rng.uniform(0, 2e5, 6), float(rng.normal(0, 5))
        ra, rb = a.read(rod, p, f), b.read_reference(rod, p, f)
        np.testing.assert_array_equal(ra[0], rb[0])
        np.testing.assert_array_equal(ra[1], rb[1])
        assert ra[2] == rb[2]


def test_truth_rates_and_shared_aux():
    r = SimulatedRig(load_rig(), seed=0, initial="vented")
    for k in range(60):
        r.step(np.array([0.5, 0.3, 0.45, 0.3, 0.5, 0.35]))
    t = r.truth()
    x = r.x
    hd = np.concatenate([x[6:9], np.linalg.solve(rpy_rate_matrix(x[3], x[4], x[5]), x[9:12])])
    np.testing.assert_allclose(t["h_dot"], hd, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(t["h"], x[0:6])
    np.testing.assert_array_equal(t["air_mass_kg"], x[12:18])
    # the aux outputs are shared only while nothing they read changed
    rod0 = t["rod_m"].copy()
    r.x[0] += 1e-3
    assert not np.array_equal(r.truth()["rod_m"], rod0)


def test_clean_duties_is_clip_of_nan_to_num():
    x = np.array([np.nan, np.inf, -np.inf, -0.0, 0.5, 1.2, -3.0, 0.0, 1.0, 2e-300])
    out = np.empty_like(x)
    clean_duties(x, out)
    assert out.tobytes() == np.clip(np.nan_to_num(x, nan=0.0), 0.0, 1.0).tobytes()
