"""The live view: what a run streams while it runs, and what it costs the loop."""

from __future__ import annotations

import numpy as np

from pncli.backends.sim import SimBackend
from pncli.control.params import load_controller
from pncli.control.position import PositionController
from pncli.experiments.session import Session
from pncli.plant.params import load_rig
from pncli.recorder import Recorder, open_record
from pncli.recorder.live import LiveView
from pncli.recorder.replay import TIMELINE, build_streams
from pncli.recorder.scene import Geometry


class _FakeStream:
    """Stands in for a rerun RecordingStream: notes what is sent, and when."""

    def __init__(self, clock):
        self.static, self.sends, self.clock = [], [], clock
        self.flushed = self.disconnected = False

    def log(self, entity, arch, static=False):
        self.static.append(entity)

    def send_columns(self, entity, indexes, columns):
        (tc,) = indexes
        assert tc.timeline_name() == TIMELINE
        t = np.asarray(tc.as_arrow_array().to_numpy(zero_copy_only=False)).astype("timedelta64[ns]")
        self.sends.append((self.clock(), entity, t.astype(float) * 1e-9))

    def flush(self):
        self.flushed = True

    def disconnect(self):
        self.disconnected = True


def _geometry(g) -> Geometry:
    return Geometry(g.base + [0, 0, g.centre_height_m], g.plat, g.centre_height_m, 0.06, np.zeros(3))


def test_live_view_streams_during_the_run_the_replays_entities(tmp_path):
    rig, cp = load_rig(), load_controller()
    backend = SimBackend(rig, seed=0)
    g = backend.plant.geometry
    now = [0.0]
    stream = _FakeStream(lambda: now[0])
    view = LiveView(stream, _geometry(g), period_s=0.04, flush_s=0.5, clock=lambda: now[0])
    path = tmp_path / "r.mcap"
    rec = Recorder(path, {"run": {"experiment": "live"}}, centre_height_m=g.centre_height_m)
    rec.event_listeners.append(view.event)
    def tick_done(n):  # the wall clock advances 10 ms a tick (real time)
        now[0] += 0.01 * n
    session = Session(backend, PositionController(cp, g), rec, progress=tick_done, viewer=view)
    with backend:
        session.first()
        rec.event(0.0, "start")
        session.run(500, lambda t: np.array([0, 0, 2e-3, 0, 0, 0]))
    sends_during_run = len({w for w, _, _ in stream.sends})
    view.close()
    rec.finish()
    assert stream.flushed and stream.disconnected
    # sent while the run ran: batches at 0.5 s of wall time apart, not only at the end, and
    # one entity per tick (a real-time loop never waits for a whole batch)
    assert sends_during_run >= 5
    times = [w for w, e, _ in stream.sends if e == "plots/links"]
    assert len(times) >= 5 and all(b - a >= 0.5 - 1e-9 for a, b in zip(times[:-2], times[1:-1]))
    per_tick = {}
    for w, e, _ in stream.sends[:-40]:  # the last batch is sent at once by close()
        per_tick[round(w, 6)] = per_tick.get(round(w, 6), 0) + 1
    assert max(per_tick.values()) <= 2  # the events' and one entity's
    # ticks sampled at 25 Hz of device time, every one sent once
    legs = np.concatenate([t for _, e, t in stream.sends if e == "world/legs"])
    np.testing.assert_allclose(np.diff(legs), 0.04, atol=1e-6)
    assert len(legs) == view.samples == len(np.unique(legs))
    # the replay's entities (of a record without /estimate and /contact): all streamed live
    rd = open_record(path)
    static, streams, _ = build_streams(rd)
    sent = {e for _, e, _ in stream.sends}
    want = {s.entity for s in streams} - {"world/contact/force"}
    assert want <= sent, want - sent
    assert {e for e, _ in static} <= set(stream.static)  # the 3-D scene and every plot's style
    assert "events" in sent and view.stats()["sends_during_run"] >= 5


def test_sending_is_kept_within_its_budget():
    now = [0.0]

    class SlowStream(_FakeStream):
        def send_columns(self, entity, indexes, columns):
            now[0] += 0.005  # each send_columns call costs 5 ms of wall time
            super().send_columns(entity, indexes, columns)

    stream = SlowStream(lambda: now[0])
    view = LiveView(stream, None, period_s=0.01, flush_s=0.1, budget=0.02, clock=lambda: now[0])

    class S:
        rod_m = np.zeros(6)
        pressure_Pa = np.zeros(6)
        force_N = 0.0

    class A:
        duties = np.zeros(6)
    for k in range(20000):
        now[0] += 0.001  # the loop itself: 1 ms a tick
        view.tick(k * 0.01, S, A, None, None, None, None)
    spent = 0.005 * len(stream.sends)
    assert spent / now[0] <= 0.02 + 1e-3
    assert len({w for w, _, _ in stream.sends}) >= 5
