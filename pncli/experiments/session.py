"""The tick loop: backend -> controller -> backend, with the recorder listening.

:class:`Session` is what an experiment's ``execute`` drives: ``session.run(n, ref)``
advances ``n`` ticks with the reference ``ref(t) -> H_r``.  Each tick it takes one
sample, steps the controller, sends the duties, and records sensors, command,
controller internals and, on the simulator, the ground truth on its own topics, all in
one recorder call (the session's :meth:`~pncli.recorder.Recorder.tick_writer`).

On the simulator, position control (no compliance loop) and open loop run as compiled blocks
of :data:`BLOCK_TICKS` ticks (:mod:`pncli.experiments.sim_block`, :meth:`Session._run_blocks`):
the same ticks, records, checks and errors, with no Python per tick but the reference
``ref(t)`` (or the duties).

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
from pncli.control import kernels as CK
from pncli.control.position import PositionController
from pncli.errors import RecordWriteFailed, RunAborted, signals_deferred
from pncli.experiments.sim_block import NON_FINITE_READING, OK, OUTSIDE_STROKE, BlockOutput, SimBlockRunner
from pncli.samples import SensorSample

__all__ = ["Session", "TICK_MESSAGES", "block_values", "BLOCK_TICKS"]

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
TICK_MESSAGES = (("/controller", ("h_ref", *_CONTROLLER)), ("/tf", ("h",)), ("/sensors", _SENSORS),
                 ("/command", _COMMAND), *_TRUTH.items())
_controller_values, _sensor_values = attrgetter(*_CONTROLLER), attrgetter(*_SENSORS)
_command_values = attrgetter(*_COMMAND)
_truth_pose, _truth_legs, _truth_external = (itemgetter(*names) for names in _TRUTH.values())
#: Ticks of a compiled block (:meth:`Session._run_blocks`): a record's batch, 1.28 s of device time, some 10 ms of wall time.
BLOCK_TICKS = 128
_GUARDS = {NON_FINITE_READING: "non-finite sensor reading", OUTSIDE_STROKE: "rod reading outside the stroke"}


def _guard_error(status: int, t_s: float) -> RunAborted:
    """The session's stop for a sample its guards refuse (``status``, :mod:`pncli.experiments.sim_block`)."""
    return RunAborted(f"{_GUARDS[status]} at t = {t_s:.2f} s: valves vented")


def block_values(out: BlockOutput, h_ref: np.ndarray | None) -> tuple:
    """The values of a block's ticks for the block writer, in :data:`TICK_MESSAGES`'s order and names
    (``h_ref`` None: open loop, no controller and no pose)."""
    c, tr, n = out.controller, out.truth, out.ticks
    h = c[:, CK.OUT_H]
    controller = None if h_ref is None else (
        h_ref, c[:, CK.OUT_H_D], c[:, CK.OUT_H_MODEL], h, c[:, CK.OUT_SL_D], c[:, CK.OUT_P_CMD], c[:, CK.OUT_DOB],
        out.fk[:, 0].astype(np.int64), out.fk[:, 1])
    return (controller,
            None if h_ref is None else (h,),
            (out.seq, out.rod_m, out.pressure_Pa, out.force_N, np.zeros(n, dtype=np.int64), out.applied_seq),
            (out.seq, out.duties, np.ones(n, dtype=np.bool_)),
            (tr[:, 0], tr[:, 1]),
            tuple(tr[:, i] for i in range(2, 10)),
            (out.finger_force_N, out.contact_point_m, out.link_force_N))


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
        self._log = recorder.tick_writer(TICK_MESSAGES)
        self._log_block = getattr(self._log, "block", None)   # the same ticks, a block at a time
        self._block_runner: SimBlockRunner | None = None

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
        lo_m, hi_m = self._guard_m
        if self.sample is None:
            self.first()
        end = self.sample.seq + int(n_ticks)
        blocks = self._blocks(loop)
        for s in self._ticks(n_ticks):
            if blocks is not None and self.ctl._started:
                self._run_blocks(blocks, end, ref)
                return
            t = s.t_s - self.t0_s
            rod = np.asarray(s.rod_m).tolist()   # 12 floats: Python's own checks are the cheapest
            if not all(map(math.isfinite, rod + np.asarray(s.pressure_Pa).tolist())):
                raise _guard_error(NON_FINITE_READING, t)
            if min(rod) < lo_m or max(rod) > hi_m:
                raise _guard_error(OUTSIDE_STROKE, t)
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

    @property
    def _guard_m(self) -> tuple[float, float]:
        """The range a rod reading may take before the run stops for safety, m."""
        return -self.stroke_guard_m, self.stroke_m + self.stroke_guard_m

    def _blocks(self, loop):
        """The compiled runner of whole blocks of ticks (:mod:`pncli.experiments.sim_block`), when it
        can stand for this run's ticks: the simulator, position control, no live view, a
        recorder that takes blocks; else None."""
        if self._log_block is None or not SimBlockRunner.applies(self.backend, self.ctl, loop, self.viewer):
            return None
        if self._block_runner is None:
            self._block_runner = SimBlockRunner(self.backend, self.ctl, self._guard_m)
        return self._block_runner

    def _run_blocks(self, runner: SimBlockRunner, end: int, ref=None, duties=None) -> None:
        """The ticks up to device tick ``end`` as compiled blocks (:func:`~pncli.experiments.sim_block.sim_block`):
        the same ticks, records, checks and errors as :meth:`run`'s loop (``ref``) or
        :meth:`run_duties`' (``duties``), a block at a time (a block ends at a batch of the
        record, at the sensor model's noise block or at ``end``)."""
        T, t0 = self.backend.period_s, self.t0_s
        while self.sample.seq < end:
            s = self.sample
            n = min(end - s.seq, runner.capacity(), BLOCK_TICKS)
            t = [(s.seq + j) * T - t0 for j in range(n)]   # the instants of the samples (s.t_s - t0_s)
            if duties is None:
                h_ref, d_in = np.array([ref(tj) for tj in t], dtype=float).reshape(n, 6), None
            else:
                h_ref, d_in = None, np.array([np.asarray(duties(tj), float).reshape(6) for tj in t])
            c0 = time.perf_counter()
            with signals_deferred():   # a block is recorded whole, even when interrupted
                out, self.sample = runner.run(s, h_ref, d_in)
                if duties is None:
                    self.wall_control_s += time.perf_counter() - c0
                done = out.ticks
                if done:
                    self._log_block(np.array(t[:done]), *block_values(out, None if h_ref is None else h_ref[:done]))
            self.exchanges += done
            if self.progress is not None and done:
                self.progress(done)
            if out.status in (NON_FINITE_READING, OUTSIDE_STROKE):
                raise _guard_error(out.status, self.sample.t_s - t0)
            if out.status != OK:
                raise runner.error(out, self.sample)
            self._advance_block()

    def _advance_block(self) -> None:
        """:meth:`_advance` after a block (its samples were read by the block)."""
        if self.rec.write_failure is not None:
            raise RecordWriteFailed(f"record write failed at t = {self.t_s:.2f} s: {self.rec.write_failure}")
        self.write_events()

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
        if self.sample is None:
            self.first()
        blocks = self._blocks(None)
        if blocks is not None:
            self._run_blocks(blocks, self.sample.seq + int(n_ticks), duties=duties)
            return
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
