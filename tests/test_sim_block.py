"""The compiled blocks of ticks (pncli.experiments.sim_block) against the per-tick session loop.

A block must record, stop and fail exactly as the ticks it stands for: the same messages
(topic, log time, bytes) in the same order, the same error at the same tick, the backend,
rig and controller left in the same state.
"""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from pncli.backends.sim import SimBackend
from pncli.config.presets import preset_paths
from pncli.control import kernels as CK
from pncli.control.params import load_controller
from pncli.control.position import PositionController
from pncli.errors import KinematicsError, RunAborted, SimulationDiverged
from pncli.experiments import session as session_mod
from pncli.experiments.registry import get_experiment
from pncli.experiments.runner import RunOptions, run_experiment
from pncli.experiments.sim_block import SimBlockRunner
from pncli.plant.params import load_rig
from pncli.recorder import Recorder

ORIGIN_NS = 1_700_000_000_000_000_000


def _messages(path):
    with open(path, "rb") as f:
        return [(c.topic, m.sequence, m.log_time, m.publish_time, bytes(m.data))
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _per_tick(monkeypatch):
    monkeypatch.setattr(SimBlockRunner, "applies", staticmethod(lambda *a: False))


def _path(m, blocks: bool) -> list:
    """The blocks (``blocks``) or the per-tick loop for what runs under ``m``; the list of block calls."""
    if not blocks:
        _per_tick(m)
    calls = []
    real = SimBlockRunner.run
    m.setattr(SimBlockRunner, "run", lambda self, *a: calls.append(1) or real(self, *a))
    return calls


def _run(tmp_path, name, experiment, monkeypatch, blocks: bool):
    monkeypatch.setattr("pncli.recorder.writer.time.time_ns", lambda: ORIGIN_NS)
    with monkeypatch.context() as m:
        calls = _path(m, blocks)
        summary = run_experiment(get_experiment(experiment),
                                 RunOptions(experiment=experiment, out=tmp_path / name, force=True, progress=False,
                                            seed=0, rig="paper"))
    assert bool(calls) == blocks
    return summary, _messages(next((tmp_path / name).glob("*.mcap")))


@pytest.mark.parametrize("experiment", ["step-response", "identify", "open-loop"])
def test_a_run_in_blocks_records_what_its_ticks_record(tmp_path, monkeypatch, experiment):
    s_blocks, m_blocks = _run(tmp_path, "blocks", experiment, monkeypatch, blocks=True)
    s_ticks, m_ticks = _run(tmp_path, "ticks", experiment, monkeypatch, blocks=False)
    assert len(m_blocks) == len(m_ticks) > 1000
    topics = {t for t, *_ in m_ticks}
    assert {"/sensors", "/command", "/truth/legs"} <= topics
    if experiment != "open-loop":
        assert {"/controller", "/legs", "/tf"} <= topics
    for a, b in zip(m_blocks, m_ticks):
        assert a == b
    for key in ("status", "checks_passed", "metrics"):
        assert s_blocks.get(key) == s_ticks.get(key)


def _session(tmp_path, name, *, stroke_m=0.015, guard_m=2e-3):
    rig = load_rig("paper")
    cp = load_controller(preset_paths("paper").controller)
    backend = SimBackend(rig, seed=3, initial="home")
    backend.connect()
    ctl = PositionController(cp, backend.plant.geometry)
    rec = Recorder(tmp_path / f"{name}.mcap", time_origin_ns=ORIGIN_NS)
    return session_mod.Session(backend, ctl, rec, stroke_m=stroke_m, stroke_guard_m=guard_m), rec


def _ref(t):
    return np.array([0.004 * min(t, 1.0), 0.0, 0.002, 0.0, 0.03 * min(t, 1.0), 0.0])


def _both(tmp_path, monkeypatch, before=None, n=300, **kw):
    """Run ``n`` ticks both ways (after one tick and ``before(session)``); the error, the records,
    the sample and the state left."""
    out = {}
    for blocks in (True, False):
        with monkeypatch.context() as m:
            calls = _path(m, blocks)
            s, rec = _session(tmp_path, f"b{blocks}", **kw)
            err = None
            try:
                s.run(1, _ref)
                if before is not None:
                    before(s)
                s.run(n, _ref)
            except Exception as e:  # noqa: BLE001 - compared below
                err = e
            rec.finish(status="completed")
            assert bool(calls) == blocks
            be, rig = s.backend, s.backend.plant
            out[blocks] = (type(err), str(err), _messages(rec.path), s.sample.seq, s.sample.t_s,
                           s.sample.rod_m.tolist(), s.sample.applied_seq, s.exchanges, be._k, be._active.tolist(),
                           be._active_seq, be._pending_seq, rig.k, rig.rk4_steps, rig.sensors._i,
                           s.ctl._state.tolist())
    a, b = out[True], out[False]
    assert a[0] is b[0] and a[1] == b[1]
    assert a[2] == b[2]
    assert a[3:] == b[3:]
    return a


def test_blocks_leave_backend_rig_and_controller_as_ticks_do(tmp_path, monkeypatch):
    got = _both(tmp_path, monkeypatch, n=1500)   # across a sensor-noise block (1024) and several record batches
    assert got[0] is type(None) and got[3] == 1501


def test_a_rod_beyond_the_guard_stops_at_the_same_tick(tmp_path, monkeypatch):
    # the home pose holds the rods near mid-stroke: a guard of 2 mm above a 5 mm stroke trips as the platform moves
    got = _both(tmp_path, monkeypatch, stroke_m=0.0085, guard_m=0.0)
    assert got[0] is RunAborted and "rod reading outside the stroke" in got[1]


def test_a_non_finite_reading_stops_at_the_same_tick(tmp_path, monkeypatch):
    def nan_sample(s):
        s.sample = type(s.sample)(**{**s.sample.__dict__, "pressure_Pa": np.full(6, np.nan)})
    got = _both(tmp_path, monkeypatch, before=nan_sample)
    assert got[0] is RunAborted and "non-finite sensor reading" in got[1]


def test_forward_kinematics_failing_stops_at_the_same_tick(tmp_path, monkeypatch):
    def one_iteration(s):   # a tolerance no iteration meets: FK fails at the next tick
        s.ctl._prm[CK.P_FK_ITER] = 1
        s.ctl._prm[CK.P_FK_TOL] = 1e-300
    got = _both(tmp_path, monkeypatch, before=one_iteration)
    assert got[0] is KinematicsError and "did not converge" in got[1]


def test_a_diverging_plant_stops_at_the_same_tick(tmp_path, monkeypatch):
    def poison(s):
        s.backend.plant.x[12] = np.nan   # an air mass: the integrator can take no step
    got = _both(tmp_path, monkeypatch, before=poison)
    assert got[0] is SimulationDiverged and "diverged" in got[1]
