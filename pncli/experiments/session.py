"""The tick loop: backend -> controller -> backend, with the recorder listening.

:class:`Session` is what an experiment's ``execute`` drives: ``session.run(n, ref)``
advances ``n`` ticks with the reference ``ref(t) -> H_r``.  Each tick it takes one
sample, steps the controller, sends the duties, and records sensors, command,
controller internals and, on the simulator, the ground truth on its own topics, all in
one recorder call (the session's :meth:`~pncli.recorder.Recorder.tick_writer`).

``session.run(n, ref, loop)`` steps the compliance block of Fig. 6
(:class:`~pncli.compliance.loop.ComplianceLoop`: the force estimator, K(β), Eq. 11)
around the controller, in :meth:`Session._compliance_tick`, and records its estimate on
``/estimate`` and its contact estimate on ``/contact``.
"""

from __future__ import annotations

import copy
import math
import time
from operator import attrgetter, itemgetter
from typing import Callable

import numpy as np

from pncli.backends.base import Backend
from pncli.compliance.loop import ComplianceLoop, LoopOutput
from pncli.control.position import PositionController
from pncli.errors import RecordWriteFailed, RunAborted
from pncli.samples import SensorSample

__all__ = ["Session"]

#: The fields a tick records, by topic, in the order the session gives them; each is
#: the attribute of the same name of the controller's output (after ``h_ref``, the
#: reference), of the sensor sample and of the applied command, or the item of the
#: same name of the simulator's ground truth.
_CONTROLLER = ("h_d", "h_model", "h", "sl_d_m_per_s", "p_cmd_Pa", "dob_N", "fk_iterations",
               "fk_residual_m")
_SENSORS = ("seq", "rod_m", "pressure_Pa", "force_N", "faults", "applied_seq")
_COMMAND = ("seq", "duties", "armed")
_TRUTH = {
    "/truth/pose": ("h", "h_dot"),
    "/truth/legs": ("rod_m", "rod_velocity_m_per_s", "pressure_Pa", "temperature_K", "air_mass_kg",
                    "mdot_in_kg_per_s", "mdot_out_kg_per_s", "valve_open_fraction"),
    "/truth/external": ("finger_force_N", "contact_point_m", "link_force_N"),
}
#: The messages of a tick, logged in one call (:meth:`~pncli.recorder.Recorder.tick_writer`).
_TICK = (("/controller", ("h_ref", *_CONTROLLER)), ("/tf", ("h",)), ("/sensors", _SENSORS),
         ("/command", _COMMAND), *_TRUTH.items())
_controller_values, _sensor_values = attrgetter(*_CONTROLLER), attrgetter(*_SENSORS)
_command_values = attrgetter(*_COMMAND)
_truth_pose, _truth_legs, _truth_external = (itemgetter(*names) for names in _TRUTH.values())


def warm_up_controller(controller: PositionController) -> None:
    """Step a deep copy of ``controller`` once on a rest reading (the original is untouched)."""
    rest = SensorSample(seq=0, t_s=0.0, rod_m=np.zeros(6), pressure_Pa=np.zeros(6), force_N=0.0)
    try:
        copy.deepcopy(controller).step(rest, np.zeros(6), None)
    except Exception:  # noqa: BLE001 - a warm-up must never stop a run
        pass


class Session:
    """Runs ticks and records them.

    Parameters
    ----------
    backend, controller, recorder
        The device, the Fig. 3 controller and the run's :class:`~pncli.recorder.Recorder`.
    progress : callable or None
        Called with the number of ticks done after each tick.
    stroke_guard_m : float
        Abort (valves vented) if any measured rod goes beyond the stroke by more than this.
    viewer : LiveView or None
        A live view (:class:`pncli.recorder.live.LiveView`) fed every tick.
    """

    def __init__(self, backend: Backend, controller: PositionController, recorder, progress=None,
                 stroke_m: float = 0.015, stroke_guard_m: float = 2e-3, viewer=None):
        self.backend = backend
        self.ctl = controller
        self.rec = recorder
        self.progress = progress
        self.stroke_m = stroke_m
        self.stroke_guard_m = stroke_guard_m
        self.sample: SensorSample | None = None
        self.t0_s: float | None = None
        self.seq0: int | None = None
        self.exchanges = 0            # samples answered (fewer than ticks if frames were lost)
        self.device_events: list[str] = []   # what the backend reported (arming, trips, reconnections)
        #: A live view (:class:`pncli.recorder.live.LiveView`) fed every tick, or None.
        self.viewer = viewer
        self.wall_control_s = 0.0
        self._log = recorder.tick_writer(_TICK)

    @property
    def t_s(self) -> float:
        """Time since the session's first sample, s (device ticks times the period)."""
        return 0.0 if self.sample is None else self.sample.t_s - self.t0_s

    def first(self) -> SensorSample:
        """Arm the backend (the device confirms ARM) and take the session's first sample.

        The controller is warmed up first on a throw-away copy: its first step costs tens
        of ms (lazy initialisation), which on a rig would starve the device's watchdog
        (3 periods) right after ARM.
        """
        warm_up_controller(self.ctl)
        self.sample = self.backend.arm()
        self.t0_s, self.seq0 = self.sample.t_s, self.sample.seq
        self.write_events()
        return self.sample

    @property
    def ticks(self) -> int:
        """Device ticks since the session's first sample."""
        return 0 if self.sample is None else self.sample.seq - self.seq0

    def write_events(self) -> None:
        """Write the backend's device events (trips, re-arms, reconnections) on ``/events``."""
        for _seq, text in self.backend.pop_events():
            self.rec.event(self.t_s, text)
            self.device_events.append(text)

    def _ticks(self, n_ticks: int):
        """Samples until ``n_ticks`` device ticks have passed: the length is simulated time,
        whatever frames were lost on the way (one tick per sample on the simulator)."""
        if self.sample is None:
            self.first()
        end = self.sample.seq + int(n_ticks)
        while self.sample.seq < end:
            yield self.sample

    def run(self, n_ticks: int, ref: Callable[[float], np.ndarray], loop: ComplianceLoop | None = None) -> None:
        """Advance ``n_ticks`` device ticks with ``H_r = ref(t)`` (t since the session start, s).

        ``loop``: the compliance block stepped around the controller (:meth:`_compliance_tick`);
        None: position control, ``H_d = H_r``.
        """
        lo_m, hi_m = -self.stroke_guard_m, self.stroke_m + self.stroke_guard_m
        for s in self._ticks(n_ticks):
            t = s.t_s - self.t0_s
            rod = np.asarray(s.rod_m).tolist()   # 12 floats: Python's own checks are the cheapest
            if not all(map(math.isfinite, rod + np.asarray(s.pressure_Pa).tolist())):
                raise RunAborted(f"non-finite sensor reading at t = {t:.2f} s: valves vented")
            if min(rod) < lo_m or max(rod) > hi_m:
                raise RunAborted(f"rod reading outside the stroke at t = {t:.2f} s: valves vented")
            c0 = time.perf_counter()
            h_ref = ref(t)
            if loop is None:
                out = self.ctl.step(s, h_ref)
                applied = self.backend.send_action(out.duties)
                est = None
            else:
                out, applied, est = self._compliance_tick(loop, s, t, h_ref)
            self.wall_control_s += time.perf_counter() - c0
            truth = self._log_tick(s, t, applied, h_ref, out)
            record = None if est is None else est.record
            if record is not None:
                self.rec.log("/estimate", t, **record)
            if self.viewer is not None:
                self.viewer.tick(t, s, applied, h_ref, out, record, truth)
            if est is not None and est.contact is not None:
                self.rec.log_contact(t, *est.contact)
            if loop is not None:
                loop.check(t, s, out)   # the display's stroke guard, once the tick is recorded
            self._advance()

    def _compliance_tick(self, loop: ComplianceLoop, s: SensorSample, t: float, h_ref: np.ndarray):
        """One tick of Fig. 6, top to bottom: Eq. 11 -> the Fig. 3 controller -> the device -> the estimate.

        ``F_m`` in Eq. 11 is the loop's force feed; the estimator's reaches it one tick late
        unless the loop was built with ``ForceTiming.SAME_TICK`` (:mod:`pncli.compliance.loop`).
        Returns the controller's output, the applied command and the loop's output (or None).
        """
        h_d = loop.reference(t, s, h_ref)              # Eq. 11: H_d = H_r - K^-1 F_m (+ gamma C_s F_m)
        out = self.ctl.step(s, h_d)                     # Fig. 3: H_d -> duties (stroke clamp, Eq. 1-2)
        applied = self.backend.send_action(out.duties)
        est: LoopOutput | None = loop.observe(t, s, out)   # Eq. 3, 5, 7, 8; K(beta) for the next tick
        return out, applied, est

    def run_duties(self, n_ticks: int, duties: Callable[[float], np.ndarray]) -> None:
        """Open loop: advance ``n_ticks`` device ticks applying ``duties(t)`` (no controller)."""
        for s in self._ticks(n_ticks):
            t = s.t_s - self.t0_s
            applied = self.backend.send_action(np.asarray(duties(t), float))
            truth = self._log_tick(s, t, applied)
            if self.viewer is not None:
                self.viewer.tick(t, s, applied, None, None, None, truth)
            self._advance()

    def _advance(self) -> None:
        if self.rec.write_failure is not None:   # a full disk: stop at the first failed write
            raise RecordWriteFailed(f"record write failed at t = {self.t_s:.2f} s: {self.rec.write_failure}")
        self.exchanges += 1
        prev = self.sample.seq
        self.sample = self.backend.get_observation()
        if self.progress is not None:
            self.progress(max(1, self.sample.seq - prev))
        self.write_events()

    def _log_tick(self, s: SensorSample, t: float, applied, h_ref=None, out=None):
        """Record, in one call, what the device measured and was sent, the controller's
        internals and pose (when ``out`` is given) and, on the simulator, the truth
        (returned: the simulator's ground truth, None on hardware)."""
        controller = pose = None
        if out is not None:
            controller, pose = (h_ref, *_controller_values(out)), (out.h,)
        truth = self.backend.ground_truth()
        truths = (None, None, None) if truth is None else (
            _truth_pose(truth), _truth_legs(truth), _truth_external(truth))
        self._log(t, controller, pose, _sensor_values(s), _command_values(applied), *truths)
        return truth
