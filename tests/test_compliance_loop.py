"""The compliance loop as one block (pncli/compliance/loop.py), the simulator's capability
(PushCapable in pncli/backends/base.py) and the experiments' typed hooks (issue 15)."""

from __future__ import annotations

import inspect
import math
import re
from pathlib import Path

import numpy as np
import pytest

from pncli.backends.base import Backend, PushCapable, can_push, pusher, require_pusher
from pncli.backends.sim import SimBackend
from pncli.compliance.contact import ContactEstimator
from pncli.compliance.loop import ESTIMATE, ComplianceLoop, ForceTiming, SensorForce, StiffnessLaw
from pncli.compliance.stiffness import compliance_matrix, unit_vector
from pncli.control.params import load_controller
from pncli.control.position import PositionController
from pncli.errors import PncliError
from pncli.estimation.link_force import LinkForceEstimator
from pncli.experiments.base import Experiment
from pncli.experiments.registry import EXPERIMENTS
from pncli.kinematics.geometry import StewartGeometry
from pncli.plant.params import load_rig

ROOT = Path(__file__).resolve().parents[1]
K_XYZ = np.array([2e3, 2e3, 8e3])


@pytest.fixture(scope="module")
def rig_cp():
    rig = load_rig()
    return rig, load_controller(), StewartGeometry(rig.geometry, rig.cylinder.stroke_m)


def _loop_run(rig_cp, loop, n=80, link_force=None):
    """Step backend -> loop.reference -> controller -> loop.observe as the session does; return
    the H_d given to the controller, the estimates' f_m and the samples, per tick (the loop's
    outputs in ``loop.outputs``)."""
    rig, cp, geo = rig_cp
    backend = SimBackend(rig, seed=0)
    ctl = PositionController(cp, geo)
    hd, fm, samples = [], [], []
    loop.outputs = []
    with backend:
        if link_force is not None:
            backend.set_link_force(link_force)
        s = backend.arm()
        for _ in range(n):
            t = s.t_s
            h_d = loop.reference(t, s, np.zeros(6))
            out = ctl.step(s, h_d)
            backend.send_action(out.duties)
            o = loop.observe(t, s, out)
            loop.outputs.append(o)
            hd.append(np.array(h_d, float))
            fm.append(None if o is None else np.array(o.record["f_m"], float))
            samples.append(s)
            s = backend.get_observation()
    return np.array(hd), fm, samples


def _estimating_loop(rig_cp, timing):
    rig, cp, geo = rig_cp
    est = LinkForceEstimator(460.0, 0.047, 0.005, cp.period_s, geo)
    est.tare()
    loop = ComplianceLoop(cp.period_s, est, timing=timing)
    loop.set_stiffness(K_XYZ)
    loop.feed(ESTIMATE)
    return loop


def _push(t):
    return np.full(6, 5.0) if t > 0.1 else np.zeros(6)


def test_one_tick_late_feeds_eq11_with_the_last_ticks_estimate(rig_cp):
    loop = _estimating_loop(rig_cp, ForceTiming.ONE_TICK_LATE)
    assert loop.timing is ForceTiming.ONE_TICK_LATE   # the default
    hd, fm, _ = _loop_run(rig_cp, loop, link_force=_push)
    Kinv = compliance_matrix(K_XYZ)
    np.testing.assert_array_equal(hd[0], np.zeros(6))  # no estimate yet: H_d = H_r
    for k in range(1, len(hd)):
        np.testing.assert_allclose(hd[k], -Kinv @ fm[k - 1], rtol=0, atol=1e-15)
    assert np.max(np.abs(hd)) > 1e-4   # the push moved H_d: the test is not of zeros


def test_same_tick_feeds_eq11_with_this_ticks_estimate_from_the_sample(rig_cp):
    loop = _estimating_loop(rig_cp, ForceTiming.SAME_TICK)
    hd, fm, samples = _loop_run(rig_cp, loop, link_force=_push)
    Kinv = compliance_matrix(K_XYZ)
    for k in range(len(hd)):
        np.testing.assert_allclose(hd[k], -Kinv @ fm[k], rtol=0, atol=1e-15)
    assert np.max(np.abs(hd)) > 1e-4
    # the estimate of tick k is Eq. 3 of the newest sL_d (tick k-1) against sL of sample k
    late_hd, late_fm, _ = _loop_run(rig_cp, _estimating_loop(rig_cp, ForceTiming.ONE_TICK_LATE), link_force=_push)
    assert not np.allclose(np.array(fm[20:]), np.array(late_fm[20:]))


def test_the_sensor_feed_is_this_ticks_reading_along_the_push(rig_cp):
    rig, cp, geo = rig_cp
    u = tuple(unit_vector(0.3, 0.7))
    loop = ComplianceLoop(cp.period_s)
    loop.set_stiffness(K_XYZ)
    loop.feed(SensorForce(u))
    hd, fm, samples = _loop_run(rig_cp, loop, n=10, link_force=lambda t: np.full(6, 3.0))
    assert all(f is None for f in fm)   # no estimator, nothing recorded
    Kinv = compliance_matrix(K_XYZ)
    for h, s in zip(hd, samples):
        np.testing.assert_array_equal(h, -Kinv @ np.concatenate([s.force_N * np.asarray(u), np.zeros(3)]))
    loop.feed(None)
    assert loop.reference(0.0, samples[-1], np.ones(6)) is not None
    np.testing.assert_array_equal(loop.reference(0.0, samples[-1], np.ones(6)), np.ones(6))


def test_the_estimate_is_gated_from_a_time_on(rig_cp):
    rig, cp, geo = rig_cp
    loop = _estimating_loop(rig_cp, ForceTiming.ONE_TICK_LATE)
    loop.feed(ESTIMATE, from_s=0.3)
    hd, fm, samples = _loop_run(rig_cp, loop, link_force=_push)
    t = np.array([s.t_s for s in samples])
    prev_t = np.concatenate([[-1.0], t[:-1]])
    assert np.all(hd[prev_t < 0.3 - 1e-9] == 0.0)
    assert np.any(hd[prev_t >= 0.3 - 1e-9] != 0.0)


def test_a_valid_contact_sets_K_of_beta_and_the_contact_point(rig_cp):
    rig, cp, geo = rig_cp
    est = ContactEstimator(geo, lambda sample, servo: np.full(6, 10.0), threshold_N=2.0)
    est.start_tare()
    est.end_tare()   # nothing averaged: tare 0
    law = StiffnessLaw(5e3, "paper-eq14")
    loop = ComplianceLoop(cp.period_s, est, stiffness=law, shell_radius_m=0.06)
    _, _, samples = _loop_run(rig_cp, loop, n=3)
    last = est.last
    assert last.valid
    np.testing.assert_array_equal(loop.Kinv, compliance_matrix(law(last.beta_rad)))
    point, force = loop.outputs[-1].contact
    np.testing.assert_allclose(point, 0.06 * unit_vector(last.alpha_rad, last.beta_rad))
    np.testing.assert_allclose(force, -last.force_norm_N * unit_vector(last.alpha_rad, last.beta_rad))


def test_feeding_the_estimate_needs_an_estimator():
    with pytest.raises(ValueError, match="estimator"):
        ComplianceLoop(0.01).feed(ESTIMATE)


class _Rig(Backend):
    name = "bench"

    def connect(self): ...

    def disconnect(self): ...

    def get_observation(self): ...

    def send_action(self, duties): ...


def test_pushing_is_the_simulators_capability_only():
    from pncli.backends.serial.host import SerialBackend
    assert issubclass(SimBackend, PushCapable) and can_push(SimBackend)
    assert not can_push(SerialBackend) and not can_push(_Rig())
    assert pusher(_Rig()) is None
    with pytest.raises(PncliError, match="compliance-frequency needs a backend that can push.*the bench backend "
                                         "cannot: a person cannot push a multisine"):
        require_pusher(_Rig(), "compliance-frequency", "a person cannot push a multisine")
    assert _Rig().link_metrics() is None and _Rig().timing() is None and _Rig().ground_truth() is None


def test_an_experiment_that_needs_pushing_is_refused_on_a_serial_backend(tmp_path, monkeypatch, capsys):
    from pncli.app.cli import main
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["run", "compliance-frequency", "--backend", "serial", "--port", "/dev/nonexistent-tty"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: compliance-frequency runs on the simulated rig only") and "multisine" in err
    assert not (tmp_path / "logs").exists()


def test_the_hooks_are_declared_on_the_base_and_not_probed():
    base = inspect.signature(Experiment.figures).parameters
    for cls in EXPERIMENTS.values():
        assert list(inspect.signature(cls.figures).parameters) == list(base), cls.name
        assert isinstance(cls.sweep_metrics, tuple) and isinstance(cls.needs_pushing, str)
        assert cls.total_ticks is not Experiment.total_ticks, cls.name   # every experiment knows its length
    src = "\n".join(p.read_text() for p in (ROOT / "pncli").rglob("*.py") if "plant" not in p.parts)
    assert not re.search(r"getattr\([^)]*[\"']plant[\"']", src)
    for sub in ("experiments", "sweep", "compliance"):
        for p in (ROOT / "pncli" / sub).rglob("*.py"):
            assert "hasattr(" not in p.read_text(), p


def test_checks_are_typed_objects(tmp_path):
    from pncli.experiments.base import load_experiment_file
    from pncli.experiments.compliance_display import ComplianceDisplay
    from pncli.experiments.link import link_checks
    f = ROOT / "pncli" / "data" / "experiments" / "compliance-display.toml"
    ef = load_experiment_file(f, ComplianceDisplay.Params, {}, ComplianceDisplay.Checks)
    assert isinstance(ef.checks, ComplianceDisplay.Checks) and ef.checks.alpha_err_deg == 5.0
    link = {"not_applied_pct": 0.0, "late_pct": 6.0, "frames_lost_pct": 0.0, "duplicates_pct": 0.0,
            "reconnects": 0, "rearms": 0}
    assert [c.passed for c in link_checks(link, ef.checks)] == [True, False, True, True, True, True]
    assert math.isclose([c.limit for c in link_checks(link, ef.checks)][1], ef.checks.link_late_pct)
