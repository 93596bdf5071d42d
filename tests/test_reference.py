"""The fast simulator against the tight-tolerance reference integrator (tests/plant_reference.py).

Both integrate the same right-hand side over the same valve switching segments; the
reference with DOP853 at rtol 1e-10.  Bounds and measured values:
docs/simulator-performance.md.
"""

import numpy as np
import pytest

from plant_reference import closed_loop_duties, impact_duties, integrate_reference, pose_errors, simulate_fast

from pncli.plant import core
from pncli.plant.rig import SimulatedRig

#: The integrator's accuracy requirement (pncli.plant.integrator.RTOL): within half a potentiometer
#: step of the reference, so that an integration error moves no reading by more than one count.
POS_BOUND_FRACTION_OF_POT_STEP = 0.5
ANGLE_BOUND_DEG = 0.01


def pos_bound_m(rig):
    return POS_BOUND_FRACTION_OF_POT_STEP * rig.sensors.pot_resolution_m


@pytest.fixture(scope="module")
def rig():
    """The light preset: its seals hold the platform, so an open-loop replay of closed-loop duties is
    well conditioned and the difference measures the integrator.  On the paper preset (0.05 N
    glass/graphite friction) the same replay drifts open loop: the difference grows after lift-off
    and grows further with a *tighter* tolerance (4.6 um at rtol 2e-6, 7.6 um at 2e-7), so it
    measures the replay's sensitivity, not the integrator (docs/simulator-performance.md)."""
    from pncli.plant.params import load_rig
    return load_rig("light")


@pytest.fixture(scope="module")
def closed_loop(rig):
    """Duties of a 2 s closed-loop run (lift from rest, x step, roll step), replayed open loop."""
    from pncli.config.presets import preset_paths
    from pncli.control.params import load_controller
    x0, duties, X_closed = closed_loop_duties(rig, 2.0, cp=load_controller(preset_paths("light").controller))
    return x0, duties, X_closed, integrate_reference(rig, duties, x0)


@pytest.fixture(scope="module")
def impacts(rig):
    x0 = SimulatedRig(rig, seed=0, initial="vented").x.copy()
    duties = impact_duties()
    return x0, duties, integrate_reference(rig, duties, x0)


def rod_history(rig, X):
    s = SimulatedRig(rig, seed=0, initial="vented")
    out = [core.aux_outputs(x, np.zeros(6, dtype=np.int64), 0.0, np.zeros(6), s.prm, s._base, s._plat,
                            s._L0, s._fing)[:2] for x in X]
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def test_open_loop_replay_reproduces_the_closed_loop(rig, closed_loop):
    x0, duties, X_closed, _ = closed_loop
    np.testing.assert_array_equal(simulate_fast(rig, duties, x0), X_closed)


def test_closed_loop_duties_match_the_reference_at_every_period_end(rig, closed_loop):
    x0, duties, _, X_ref = closed_loop
    X = simulate_fast(rig, duties, x0)
    e = pose_errors(X, X_ref)
    assert e["position_m"] < pos_bound_m(rig), e
    assert e["angle_deg"] < ANGLE_BOUND_DEG, e
    rod, _ = rod_history(rig, X)
    rod_ref, _ = rod_history(rig, X_ref)
    assert np.abs(rod - rod_ref).max() < pos_bound_m(rig)   # what the potentiometers read
    # the run is not trivial: the platform lifts off the stops and moves by millimetres
    assert np.ptp(X_ref[:, 2]) > 5e-3 and np.ptp(X_ref[:, 3]) > np.radians(2.0)


def test_end_stop_impacts_stay_within_the_documented_bound(rig, impacts):
    x0, duties, X_ref = impacts
    rod, rodv = rod_history(rig, X_ref)
    stroke = rig.cylinder.stroke_m
    assert rod.min() < 0.0 and rod.max() > stroke      # both stops hit ...
    assert np.abs(rodv).max() > 0.1                      # ... fast (rod speed at the period ends)
    e = pose_errors(simulate_fast(rig, duties, x0), X_ref)
    # measured 0.28 um and 1.8e-4 deg; the bound is the closed-loop one
    assert e["position_m"] < pos_bound_m(rig), e
    assert e["angle_deg"] < ANGLE_BOUND_DEG, e


def test_reference_is_converged(rig, impacts):
    """Loosening the reference by 100x moves it by far less than the bounds above."""
    x0, duties, X_ref = impacts
    X_loose = integrate_reference(rig, duties[:40], x0, rtol=1e-8)
    e = pose_errors(X_loose, X_ref[:40])
    assert e["position_m"] < 1e-8 and e["angle_deg"] < 1e-6, e


def test_integrator_counts_its_work(rig):
    s = SimulatedRig(rig, seed=0, initial="home")
    for _ in range(10):
        s.step(np.full(6, 0.4))
    accepted, rejected, evals = s.integrator_stats
    assert s.rk4_steps == accepted > 10
    assert evals >= 6 * (accepted + rejected)
