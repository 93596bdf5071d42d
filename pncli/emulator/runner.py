"""The emulator's main loop: a :class:`DeviceModel` clocked over a :class:`Transport`.

Two clocks:

``realtime``
    Tick ``n`` starts at the absolute deadline ``t0 + n * period`` (``time.perf_counter``;
    the wait is a ``select`` on the transport until the deadline, so commands are read
    as they arrive).  At each tick the device latches the newest command and the SAMPLE
    is written at once; the plant is integrated over the period that just started as
    soon as the host has answered (or :attr:`Emulator.advance_margin_s` before the next
    tick, whichever comes first).  A
    tick started late by more than :attr:`Emulator.late_threshold_s` is counted and
    flagged (OVERRUN); a lagging loop catches up tick by tick (the physics never skips).
``lockstep``
    No wall clock: simulated time advances one tick per received COMMAND answering the
    current SAMPLE (``seq == k``); HELLO, and a COMMAND answering the previous SAMPLE
    again (``seq == k - 1``, the host's retransmission), re-send the current SAMPLE.  Deterministic:
    the sensor stream equals :class:`~pncli.backends.sim.SimBackend` with the same seed.

Fault injection (:class:`~pncli.emulator.faults.FaultInjector`) acts on the SAMPLE
frames written, on the COMMANDs received, on the first frames of a given type either way
(``[drop_first]``) and on ARM (``refuse_arm``); every fault is logged.  When the host
closes the port the device disarms (vents), in both modes.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from pncli.emulator.device import DeviceModel
from pncli.emulator.faults import FRAME_FAULTS, FaultInjector, FaultPlan
from pncli.emulator.transport import Transport, TransportClosed
from pncli.plant.rig import SimulatedRig
from pncli.protocol.codec import DecodeError, StreamDecoder, encode
from pncli.protocol.messages import Arm, Command, DeviceState, Sample, StatusCode
from pncli.protocol.stats import LatencyRecorder

__all__ = ["Emulator", "MODES"]

MODES = ("realtime", "lockstep")


class Emulator:
    """Run a device model over a transport, in real time or lock-step.

    Parameters
    ----------
    device : DeviceModel
    transport : Transport
    mode : {"realtime", "lockstep"}
    faults : FaultPlan or FaultInjector, optional
    record : bool
        Keep every SAMPLE produced (before fault injection) in :attr:`sent`, for tests.
    log : callable, optional
        ``log(line)`` for every injected fault and notable event.

    Attributes
    ----------
    tick_index : int
        Ticks since the emulator started (across reboots; fault events use it).
    injector : FaultInjector
    sent : list of Sample
    """

    #: A tick started later than this is counted in ``late_ticks``.
    late_threshold_s = 0.002
    #: In real time the plant is integrated once the host has answered the current
    #: SAMPLE (so the emulator does not compete with the host for the CPU while it
    #: computes), and at the latest this long before the next tick.
    advance_margin_s = 0.004
    #: ... and not sooner than this after the answer (lets the host finish its write).
    advance_delay_s = 0.0005

    def __init__(self, device: DeviceModel, transport: Transport, mode: str = "realtime",
                 faults: FaultPlan | FaultInjector | None = None, record: bool = False, log=None):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.device = device
        self.transport = transport
        self.mode = mode
        self.log = log
        if isinstance(faults, FaultInjector):
            self.injector = faults
        else:
            self.injector = FaultInjector(faults, on_fault=(lambda r: log(r.line())) if log else None)
        self.record = record
        self.sent: list[Sample] = []
        self.decoder = StreamDecoder(synced=True)
        self.tick_index = -1
        self._stall_until = -1
        self._mute_until = -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sent_at: dict[int, float] = {}
        self._t_answer = 0.0
        self.round_trip = LatencyRecorder()
        self.tick_lateness = LatencyRecorder()
        self.counters = dict(late_ticks=0, overrun_ticks=0, commands_late=0, commands_missing=0,
                             samples_written=0, samples_stalled=0, samples_resent=0, host_disconnects=0,
                             commands_muted=0)
        self.stopped_reason = ""
        self.error: BaseException | None = None

    # -- control ---------------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end (returns at once; :meth:`join` waits)."""
        self._stop.set()

    def start(self) -> "Emulator":
        """Run in a daemon thread (for tests and benchmarks)."""
        self._thread = threading.Thread(target=self._run_guarded, name="pncli-emulator", daemon=True)
        self._thread.start()
        return self

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def _run_guarded(self) -> None:
        try:
            self.run()
        except BaseException as e:  # noqa: BLE001 - surfaced through .error
            self.error = e

    def run(self) -> None:
        """Run until :meth:`stop`, a ``close`` fault, or the transport closing."""
        try:
            if self.mode == "realtime":
                self._run_realtime()
            else:
                self._run_lockstep()
        except TransportClosed:
            self.stopped_reason = self.stopped_reason or "transport closed"
        finally:
            if not self.stopped_reason:
                self.stopped_reason = "stopped"

    # -- clocks ------------------------------------------------------------------------------------
    def _warm_up(self) -> None:
        """Run a throw-away plant once so JIT loading does not delay the first real ticks."""
        rig = SimulatedRig(self.device.rig, seed=0)
        rig.measure()
        rig.step(np.full(6, 0.5))
        rig.measure()

    def _run_realtime(self) -> None:
        self._warm_up()
        T = self.device.plant.period_s
        dev = self.device
        t_next = time.perf_counter() + T
        tr = self.transport
        due = False  # the plant still has to be integrated over the current period
        while not self._stop.is_set():
            now = time.perf_counter()
            while now < t_next:
                wait = t_next - now
                if due:
                    t_adv = t_next - self.advance_margin_s
                    if now >= t_adv or (dev.pending_seq == dev.k and now >= self._t_answer + self.advance_delay_s):
                        dev.advance()
                        due = False
                        now = time.perf_counter()
                        continue
                    wait = t_adv - now
                    if dev.pending_seq == dev.k:
                        wait = min(wait, self._t_answer + self.advance_delay_s - now)
                if tr.wait_readable(min(wait, 0.05)) or tr.hangup_pending:
                    self._pump(now)
                if self._stop.is_set():
                    return
                now = time.perf_counter()
            self._pump(now)  # bytes that arrived while the plant was integrating
            if due:
                dev.advance()
                due = False
                now = time.perf_counter()
            late = now - t_next
            self.tick_lateness.add(late)
            if late > self.late_threshold_s:
                self.counters["late_ticks"] += 1
            if late > T:
                self.counters["overrun_ticks"] += 1
                self.device.flag_overrun()
            if not self._tick(t_next):
                return
            due = True
            t_next += T

    def _run_lockstep(self) -> None:
        tr = self.transport
        if not self._tick(time.perf_counter()):
            return
        while not self._stop.is_set():
            if tr.wait_readable(0.05) or tr.hangup_pending:
                self._pump(time.perf_counter())

    # -- one tick --------------------------------------------------------------------------------
    def _tick_events(self, g: int):
        """Carry out the fault plan's events of tick ``g`` (stall, muted commands, reboot, close).

        Returns ``(open, forced)``: ``open`` False when the port was closed; ``forced`` the
        frame fault to apply to this tick's SAMPLE, or None.
        """
        forced = None
        for ev in self.injector.events_at(g):
            if ev.kind == "stall":
                self._stall_until = g + ev.ticks
                self.injector.record(g, "stall", None, f"{ev.ticks} ticks")
            elif ev.kind == "drop_commands":
                self._mute_until = g + ev.ticks
                self.injector.record(g, "drop_commands", None, f"{ev.ticks} ticks")
            elif ev.kind == "reboot":
                self.injector.record(g, "reboot", None, f"boot tick {self.device.k} -> 0")
                self.device.reboot()
                self._sent_at.clear()
            elif ev.kind == "close":
                self.injector.record(g, "close", None, self.transport.url)
                self.transport.disconnect_peer()
                if self.transport.closed:
                    self.stopped_reason = "closed by fault plan"
                    return False, None
            elif ev.kind in FRAME_FAULTS:
                forced = ev.kind
        return True, forced

    def _admit_command(self, item, t_rx: float) -> bool:
        """A received COMMAND: False if the fault plan mutes or drops it, else its accounting
        (round trip, late against the device's tick, the answer time of the current tick)."""
        if self.tick_index < self._mute_until:
            self.counters["commands_muted"] += 1
            return False
        if self.injector.drop_command(self.tick_index, item.seq):
            return False
        t0 = self._sent_at.get(item.seq)
        if t0 is not None:
            self.round_trip.add(t_rx - t0)
        k = self.device.k
        if item.seq < k:
            self.counters["commands_late"] += 1
        elif item.seq == k:
            self._t_answer = t_rx
        return True

    def _tick(self, t_deadline: float) -> bool:
        """Events, device tick, SAMPLE out.  False if the port was closed."""
        self.tick_index += 1
        g = self.tick_index
        dev = self.device
        open_, forced = self._tick_events(g)
        if not open_:
            return False
        if dev.state == DeviceState.ARMED and dev.k in self._sent_at and dev.pending_seq != dev.k:
            self.counters["commands_missing"] += 1
        for msg in dev.tick():
            if isinstance(msg, Sample):
                if self.record:
                    self.sent.append(msg)
                if g < self._stall_until:
                    self.counters["samples_stalled"] += 1
                    continue
                data = self.injector.mangle(encode(msg), g, msg.seq, forced)
                self._sent_at[msg.seq] = time.perf_counter()
                if len(self._sent_at) > 64:
                    self._sent_at.pop(next(iter(self._sent_at)))
                self.counters["samples_written"] += 1
            else:
                if g < self._stall_until or self.injector.drop_first(msg, g):
                    continue
                data = encode(msg)
            self.transport.write(data)
        return True

    # -- host bytes ------------------------------------------------------------------------------
    def _pump(self, now: float) -> None:
        data = self.transport.read()
        if self.transport.take_hangup():
            self._host_gone()
        if not data:
            return
        t_rx = time.perf_counter()
        dev = self.device
        inj = self.injector
        for item in self.decoder.feed(data):
            if isinstance(item, DecodeError):
                for r in dev.receive_error(item):
                    self.transport.write(encode(r))
                continue
            if inj.drop_first(item, self.tick_index):
                continue
            if isinstance(item, Command) and not self._admit_command(item, t_rx):
                continue
            if isinstance(item, Arm) and inj.plan.refuse_arm:
                replies = [dev.refuse(item, StatusCode[inj.plan.refuse_arm])]
            else:
                replies = dev.receive(item)
            if self.mode == "lockstep" and isinstance(item, Command) and item.seq == dev.k - 1 \
                    and dev.last_sample is not None:
                # section 7.4: the host sent its last answer again, so it missed SAMPLE k: resend it
                replies.append(dev.last_sample)
                self.counters["samples_resent"] += 1
            if self.tick_index >= self._stall_until:
                for r in replies:
                    if not inj.drop_first(r, self.tick_index):
                        self.transport.write(encode(r))
            if self.mode == "lockstep" and isinstance(item, Command) and item.seq == dev.k:
                dev.advance()
                if not self._tick(t_rx):
                    raise TransportClosed(self.transport.url)

    def _host_gone(self) -> None:
        """The host closed the port: disarm (vent) as DISARM would, and forget the handshake."""
        was = DeviceState(self.device.state).name
        self.device.host_disconnected()
        self.counters["host_disconnects"] += 1
        if self.log is not None:
            self.log(f"host disconnected at tick {self.device.k}: device {was} -> DISARMED (vented)")

    # -- report ---------------------------------------------------------------------------------
    def stats(self) -> dict:
        """Device-side statistics (JSON-ready)."""
        rt = self.round_trip.summary_ms()
        lat = self.tick_lateness.summary_ms()
        out = {"mode": self.mode, "ticks": self.tick_index + 1,
               "round_trip_median_ms": rt["median"], "round_trip_p99_ms": rt["p99"],
               "round_trip_max_ms": rt["max"],
               "tick_lateness_median_ms": lat["median"], "tick_lateness_p99_ms": lat["p99"],
               "tick_lateness_max_ms": lat["max"],
               "rx_frames_ok": self.decoder.frames_ok, "rx_frames_corrupt": self.decoder.frames_corrupt,
               "faults_injected": self.injector.counts(), "stopped": self.stopped_reason,
               "device_state": DeviceState(self.device.state).name, "device_latched": int(self.device.latched)}
        out.update(self.counters)
        out.update({f"device_{k}": v for k, v in self.device.counters.items()})
        out.update(self.transport.stats())
        return out
