"""Watch a run while it runs: :class:`LiveView` streams it to rerun.

The same entities and blueprint as ``pncli replay`` (:mod:`pncli.recorder.replay`),
on the same ``device_time`` timeline, sent while the tick loop runs.  The session
(:class:`pncli.experiments.session.Session`) calls :meth:`LiveView.tick` every tick;
to cost the loop little:

- a tick is *sampled* every ``period_s`` of device time (default 40 ms, 25 Hz; a tick
  not sampled costs one comparison): its values are copied into row lists;
- the rows are *sent* every ``flush_s`` of wall time (default 0.5 s) with rerun's
  columnar API, one ``send_columns`` call per entity for all the rows gathered (rerun
  encodes and sends them on its own threads), one entity per tick (some 0.5-1 ms each,
  so that a real-time loop never waits for a whole batch, some 15 ms for the ~20
  entities); the gap to the next batch is stretched to keep the time spent sending
  within ``budget`` (default 1 %) of the wall time.  The first sample is sent at once.

``benchmarks/live_view.py`` measures what it costs a run (wall time with and without).
Events come through :attr:`pncli.recorder.Recorder.event_listeners`.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
import rerun as rr

from pncli.kinematics.rotations import rpy_to_quat
from pncli.recorder.replay import (_FORCE_COLOURS, _HAND_COLOURS, _HAND_UNITS, _LEG_COLOURS, LINKS,
                                   TIMELINE, blueprint, legs_columns, scene_static)
from pncli.recorder.scene import PoseTrack, leg_segments

__all__ = ["LiveView", "open_live_view"]

_HAND_SCALE = np.array([sc for _, _, sc in _HAND_UNITS])


class LiveView:
    """Stream a run to an open rerun recording stream while it runs.

    Parameters
    ----------
    rec : rerun.RecordingStream
        With its sink set (spawned viewer, gRPC connection or file).
    geometry : pncli.recorder.scene.Geometry or None
        The rig for the 3-D view (None: time series only).
    period_s : float
        Device time between two sampled ticks, s.
    flush_s : float
        Shortest wall time between two sends, s.
    budget : float
        Largest share of the wall time spent sending: after a send that took ``d`` s
        the next waits at least ``d / budget``.
    clock : callable
        Wall clock (``time.monotonic``).
    """

    def __init__(self, rec: rr.RecordingStream, geometry=None, period_s: float = 0.04,
                 flush_s: float = 0.5, budget: float = 0.01, clock=time.monotonic):
        self.rec = rec
        self.geom = geometry
        self.period_s = float(period_s)
        self.flush_s = float(flush_s)
        self.budget = float(budget)
        self._gap_s = self.flush_s
        self._clock = clock
        self._next_t = -np.inf
        self._last_flush = -np.inf  # the first sample starts a batch at once
        self._rows: dict[str, list] = {}
        self._events: list = []
        self._styled: set[str] = set()
        self._jobs: deque = deque()
        self._spent = 0.0
        self.samples = 0
        self.sends = 0
        self.first_send_t_s = None
        self.closed = False
        self._closing_sent = False
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if geometry is not None:
            for entity, arch in scene_static(geometry):
                rec.log(entity, arch, static=True)

    # -- called by the session --------------------------------------------------------
    def tick(self, t_s, sample, applied, h_ref, out, est, truth) -> None:
        """One tick: sends one entity's batch if a send is under way; sampled every
        :attr:`period_s`; a new send is started every :attr:`flush_s` of wall time at least."""
        if self._jobs:
            self._run_job()
        if t_s < self._next_t:
            return
        self._next_t = t_s + self.period_s - 1e-9
        rows = self._rows
        add = lambda key, value: rows.setdefault(key, []).append(value)  # noqa: E731
        add("t", t_s)
        add("rod", np.array(sample.rod_m, dtype=float))
        add("pressure", np.array(sample.pressure_Pa, dtype=float))
        add("force", float(sample.force_N))
        add("duties", np.array(applied.duties, dtype=float))
        if out is not None:
            add("h", np.array(out.h, dtype=float))
            add("h_ref", np.array(h_ref, dtype=float))
            add("h_model", np.array(out.h_model, dtype=float))
        if est is not None:
            add("t_est", t_s)
            add("est", float(est.get("force_norm_N", np.nan)))
        if truth is not None:
            add("h_true", np.array(truth["h"], dtype=float))
            add("f_true", float(truth["finger_force_N"]))
            add("contact", np.array(truth["contact_point_m"], dtype=float))
        self.samples += 1
        if not self._jobs:
            now = self._clock()
            if now - self._last_flush >= self._gap_s:
                self._jobs = self._batch()
                self._spent = self._clock() - now

    def _run_job(self) -> None:
        """Send one entity of the batch under way; at its end, set the gap to the next one."""
        t0 = self._clock()
        self._jobs.popleft()()
        done = self._clock()
        self._spent += done - t0
        if not self._jobs:
            self._last_flush = done
            self._gap_s = max(self.flush_s, self._spent / self.budget)

    def event(self, t_s: float, text: str, level: str = "info") -> None:
        """An event (a :attr:`pncli.recorder.Recorder.event_listeners` entry)."""
        self._events.append((t_s, str(text)))

    # -- sending ------------------------------------------------------------------------
    def flush(self) -> None:
        """Send the batch under way and every row gathered since, now."""
        jobs = self._jobs
        self._jobs = deque()
        jobs.extend(self._batch())
        while jobs:
            jobs.popleft()()

    def _batch(self) -> deque:
        """The rows gathered so far as one job per entity (each a ``send_columns`` call)."""
        rows, self._rows = self._rows, {}
        events, self._events = self._events, []
        jobs = deque()
        rec = self.rec

        def send(entity: str, t: np.ndarray, make, style=None) -> None:
            def job():
                if style is not None and entity not in self._styled:
                    self._styled.add(entity)
                    rec.log(entity, rr.SeriesLines(**style), static=True)
                rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t)], columns=make())
            jobs.append(job)

        if events:
            send("events", np.array([e[0] for e in events]),
                 lambda: [*rr.TextLog.columns(text=[e[1] for e in events])])
        if not rows.get("t"):
            return jobs
        self.sends += 1
        t = np.array(rows["t"])
        if self.first_send_t_s is None:
            self.first_send_t_s = float(t[-1])
        scal = lambda a: (lambda: [*rr.Scalars.columns(scalars=a)])  # noqa: E731
        u8 = lambda c: np.asarray(c, dtype=np.uint8)  # noqa: E731
        links = {"names": list(LINKS), "colors": _LEG_COLOURS}
        send("plots/links", t, scal(np.array(rows["rod"]) * 1e3), links)
        send("plots/pressure", t, scal(np.array(rows["pressure"]) * 1e-3), links)
        send("plots/duties", t, scal(np.array(rows["duties"])), links)
        send("plots/force/sensed", t, scal(np.array(rows["force"])[:, None]),
             {"names": ["sensed"], "colors": u8([_FORCE_COLOURS["sensed"]])})
        pose_h = None
        if rows.get("h"):
            hs = {k: np.array(rows[k]) for k in ("h", "h_ref", "h_model")}
            pose_h = hs["h"]
            style = {"names": list(hs), "colors": u8([_HAND_COLOURS[k] for k in hs])}
            for i, (c, _u, _sc) in enumerate(_HAND_UNITS):
                send(f"plots/hand/{c}", t, scal(np.stack([hs[k][:, i] for k in hs], 1) * _HAND_SCALE[i]), style)
        if rows.get("est"):
            send("plots/force/estimated", np.array(rows["t_est"]), scal(np.array(rows["est"])[:, None]),
                 {"names": ["estimated"], "colors": u8([_FORCE_COLOURS["estimated"]])})
        if rows.get("h_true"):
            ht = np.array(rows["h_true"])
            if pose_h is None:
                pose_h = ht
            for i, (c, _u, sc) in enumerate(_HAND_UNITS):
                send(f"plots/hand/{c}/truth", t, scal(ht[:, i:i + 1] * sc),
                     {"names": ["h_true"], "colors": u8([_HAND_COLOURS["h_true"]])})
            send("plots/force/true", t, scal(np.array(rows["f_true"])[:, None]),
                 {"names": ["true"], "colors": u8([_FORCE_COLOURS["true"]])})
            p = np.array(rows["contact"])
            send("world/contact/point", t,
                 lambda: [*rr.Points3D.columns(positions=p, radii=np.full(len(p), 0.0025))])
        if pose_h is not None:
            centre = self.geom.centre_height_m if self.geom is not None else 0.0
            tr = pose_h[:, :3] + [0.0, 0.0, centre]
            q = rpy_to_quat(pose_h[:, 3], pose_h[:, 4], pose_h[:, 5])
            send("world/platform", t, lambda: [*rr.Transform3D.columns(translation=tr, quaternion=q)])
            if self.geom is not None:
                send("world/legs", t, lambda: legs_columns(leg_segments(self.geom, PoseTrack(t, tr, q, "live"))))
        return jobs

    def stats(self) -> dict:
        """``samples`` (ticks sampled), ``sends`` (batches sent; all but the last one
        while the run ran), ``sends_during_run``, ``first_send_t_s`` (device time of the
        first batch sent), ``period_s``, ``flush_s``."""
        return {"samples": self.samples, "sends": self.sends,
                "sends_during_run": self.sends - (1 if self.closed and self._closing_sent else 0),
                "first_send_t_s": self.first_send_t_s, "period_s": self.period_s, "flush_s": self.flush_s,
                "budget": self.budget}

    def close(self) -> None:
        """Send what is left, flush rerun's buffers and disconnect."""
        if self.closed:
            return
        self.closed = True
        try:
            self._closing_sent = bool(self._rows.get("t")) or bool(self._jobs)
            self.flush()
            self.rec.flush()
        finally:
            self.rec.disconnect()


def open_live_view(*, spawn: bool = False, connect: str | None = None, save: str | None = None,
                   geometry=None, name: str = "pncli run", **kw) -> LiveView:
    """A :class:`LiveView` on a spawned viewer, a running one (``connect``, a gRPC URL such
    as ``rerun+http://127.0.0.1:9876/proxy``) or an .rrd file (``save``), with the replay's
    blueprint.

    Raises
    ------
    RuntimeError, OSError, ValueError
        The viewer could not be spawned or reached.
    """
    rec = rr.RecordingStream(application_id="pncli", send_properties=True)
    bp = blueprint()
    if save is not None:
        rec.save(save, default_blueprint=bp)
    elif connect is not None:
        rec.connect_grpc(connect, default_blueprint=bp)
    else:
        rec.spawn(default_blueprint=bp)
    rec.send_recording_name(name)
    return LiveView(rec, geometry, **kw)
