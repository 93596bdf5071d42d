"""The serial hardware backend: a rig (or its emulator) behind the device interface.

One loop, driven by the blocking read of samples (no reader thread):
:meth:`SerialBackend.get_observation` reads every byte available, decodes the frames,
and returns the *newest* SAMPLE (older queued ones are dropped and counted);
:meth:`SerialBackend.send_action` writes the COMMAND answering it.  The device is the
clock (docs/protocol.md): sample ``k`` is taken at ``k * period``, the command answering
it is applied from tick ``k + 1``.

Safety (docs/protocol.md section 8): :meth:`connect` handshakes and leaves the device
DISARMED (vented).  :meth:`arm` answers samples with zero duties, ARM in the same write
as each COMMAND, until the device has confirmed ARM twice over: a STATUS OK and a SAMPLE
whose ``state`` is ARMED and whose ``applied_seq`` is the command just sent.  From then on
every SAMPLE is checked: a device that leaves ARMED (watchdog trip: SAFE) is an event
(:meth:`pop_events`) and is re-armed (DISARM confirmed, then ARM with the next command,
at most ``max_rearms`` times) or stops the run with :class:`~pncli.errors.DeviceFault`.
A lost link (no sample for 3 periods, a port error) is reconnected (``max_reconnects``
times, each within ``reconnect_s``; same boot only) and re-armed; a lock-step device is
sent the last COMMAND again after ``retry_s`` without a sample.  :meth:`disconnect` sends
DISARM (retried) on every exit path while the port is open.

The backend is three rooms: this module (arming, observations, commands: the control
loop), :mod:`pncli.backends.serial.link` (port, handshake, requests, frames in and out,
reconnection) and :mod:`pncli.backends.serial.link_metrics` (what the run reports of its
link).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from pncli.backends.base import Backend, LinkLost
from pncli.backends.serial.ledger import CommandLedger
from pncli.backends.serial.link import _RETRY_S, SerialLink, _fault_names, _state_name
from pncli.backends.serial.link_metrics import LinkMetrics
from pncli.backends.serial.port import DEFAULT_BAUDRATE
from pncli.errors import DeviceFault, PncliError
from pncli.protocol.calibration import Calibration, load_calibration
from pncli.protocol.codec import StreamDecoder, encode
from pncli.protocol.messages import (
    DUTY_FULL_SCALE, NO_SEQ, PROTOCOL_VERSION, SCHEMA_HASH, Arm, Command, DeviceState, HelloAck,
)
from pncli.protocol.stats import LatencyRecorder
from pncli.samples import AppliedCommand, SensorSample

__all__ = ["SerialBackend", "open_serial_backend"]


class SerialBackend(SerialLink, LinkMetrics, Backend):
    """A rig over a serial port, a pty or a ``socket://`` URL.

    Parameters
    ----------
    port : str
        Device path or pyserial URL (``/dev/ttyACM0``, ``/dev/pts/7``,
        ``socket://127.0.0.1:5760``).
    calibration : Calibration or path, optional
        Counts -> SI calibration; a path is read with
        :func:`~pncli.protocol.calibration.load_calibration`.  Default: the
        nominal calibration announced by the device in HELLO_ACK.
    timeout_s : float
        Bound of :meth:`connect` (open, handshake, DISARM), of every request, and of
        arming (ARM retried with every command until confirmed).
    baudrate : int
        UART rate (ignored by USB CDC, pty and TCP).
    arm_on_command : bool
        Arm the device with the first :meth:`send_action` if :meth:`arm` was not called
        (default).  ``False`` keeps it DISARMED: commands are sent (they clock a
        lock-step emulator) but ignored.
    link_timeout_periods : float
        Link lost after this many sample periods without a valid SAMPLE (a lock-step
        device, which has no wall clock, gets ``timeout_s`` instead).
    low_latency : bool
        Try the driver's low-latency mode.
    max_rearms : int
        Watchdog trips (SAFE) the host recovers from by re-arming (section 8.6) once
        armed; one more stops the run (:class:`~pncli.errors.DeviceFault`).
    auto_rearm : bool
        Re-arm by itself after a trip (default).  ``False``: the caller sees the SAFE
        samples and calls :meth:`rearm`.
    max_reconnects : int
        Link losses the host recovers from by reconnecting once armed (same boot only).
    reconnect_s : float
        Bound of one reconnection (reopen the port, handshake, DISARM).
    retry_s : float
        Resend interval of DISARM/ARM requests, of HELLO while reconnecting, and of the
        last COMMAND when a lock-step device sent no sample.

    Notes
    -----
    Errors while connecting (no such port, busy, no answer, other protocol version or
    schema) raise :class:`~pncli.errors.PncliError` ``"<port>: <problem>"`` within
    ``timeout_s``.  Losing the device afterwards (beyond the reconnection budget, or a
    reboot) raises :class:`~pncli.backends.base.LinkLost` with a one-line reason; a
    device that does not arm or keeps tripping raises :class:`~pncli.errors.DeviceFault`.
    """

    name = "serial"

    def __init__(self, port: str, calibration: Calibration | str | Path | None = None, timeout_s: float = 2.0,
                 *, baudrate: int = DEFAULT_BAUDRATE, arm_on_command: bool = True,
                 link_timeout_periods: float = 3, low_latency: bool = True, max_rearms: int = 3,
                 auto_rearm: bool = True, max_reconnects: int = 3, reconnect_s: float = 1.0,
                 retry_s: float = _RETRY_S):
        self.port = str(port)
        if isinstance(calibration, (str, Path)):
            calibration = load_calibration(calibration)
        self._user_calibration = calibration
        self.calibration: Calibration | None = calibration
        self.timeout_s = float(timeout_s)
        self.baudrate = int(baudrate)
        self.arm_on_command = bool(arm_on_command)
        self.link_timeout_periods = float(link_timeout_periods)
        self.low_latency_requested = bool(low_latency)
        self.max_rearms = int(max_rearms)
        self.auto_rearm = bool(auto_rearm)
        self.max_reconnects = int(max_reconnects)
        self.reconnect_s = float(reconnect_s)
        self.retry_s = float(retry_s)
        self.low_latency = False
        self.period_s = 0.01
        self.device: HelloAck | None = None
        self.lockstep = False
        self._ser = None
        self._fd = -1
        self._decoder = StreamDecoder()
        self._req_seq = 0
        # counters kept across reconnects
        self._latency = LatencyRecorder()
        self._intervals = LatencyRecorder()
        self._n = dict(samples_received=0, samples_used=0, samples_stale=0, frames_lost=0, duplicates=0,
                       samples_resent=0, commands_sent=0, late_commands=0, deadline_misses=0,
                       commands_run=0, link_lost=0,
                       reconnects=0, reboots_detected=0, bytes_received=0, faults_reported=0,
                       watchdog_trips=0, rearms=0, arm_requests=0, disarm_requests=0, retransmissions=0)
        self._corrupt_before = 0
        self._ok_before = 0
        self._errors_before: dict = {}
        self._events: list[tuple[int, str]] = []
        self._in_run = False           # armed and confirmed once: commands are accounted
        self._run_first_seq: int | None = None
        self._ledger = CommandLedger()
        self._run_base: dict = {}
        self._arm_wanted = False
        self.disarmed_on_exit: bool | None = None
        self.connected_seq: int | None = None
        self._last_seq: int | None = None
        self._reset_link()

    # -- the control loop ---------------------------------------------------------------------
    def _link_deadline(self) -> float:
        base = max(self._last_rx, self._connected_at)
        if self.lockstep:
            return base + self.timeout_s
        return base + self.link_timeout_periods * self.period_s

    def arm(self) -> SensorSample:
        """Arm the device and return the first sample of the armed run.

        Answers samples with zero duties (ARM in the same write as each COMMAND, retried
        with every command) until the device confirms: a STATUS OK for an ARM, and a
        SAMPLE reporting ``state`` ARMED and ``applied_seq`` equal to the command just sent.

        Raises
        ------
        DeviceFault
            The device refused ARM (NO_HANDSHAKE, ...) or did not confirm within ``timeout_s``.
        LinkLost
            The link was lost while arming.
        """
        self._check_open()
        self._arm_wanted = True
        while True:
            o = self.get_observation()
            if self._arm_confirmed and o.applied_seq == self._cmd_for:
                return o
            self.send_action(np.zeros(6))

    def _check_arming(self, now: float) -> None:
        """Refusals and timeouts of ARM; the re-arm of section 8.6 after a trip."""
        if self._arm_refused is not None:
            why, self._arm_refused = self._arm_refused, None
            self._event(self._last_seq, f"device refused ARM: {why}")
            if why != "BAD_STATE" or self._bad_state_seen:
                again = " again after DISARM" if why == "BAD_STATE" else ""
                raise DeviceFault(f"{self.port}: device refused ARM{again}: {why}; stopped for safety")
            self._bad_state_seen = True                  # SAFE already: DISARM, then ARM again (once)
            t0 = self._arm_t0
            self._recover("SAFE", self._last_seq)
            self._arm_t0 = t0                            # still the same arming: same deadline
        s = self._left_armed
        if s is not None:
            self._left_armed = None
            if s.state == DeviceState.DISARMED:
                raise DeviceFault(f"{self.port}: device disarmed itself at tick {s.seq} "
                                  f"(faults {_fault_names(s.faults)}); stopped for safety")
            if self.auto_rearm:
                self._recover(_state_name(s.state), s.seq, _fault_names(s.faults))
            else:
                self._arm_hold = True                      # the caller re-arms (rearm())
        if self._arm_wanted and not self._arm_confirmed and self._arm_t0 is not None \
                and now - self._arm_t0 > self.timeout_s:
            st = _state_name(self.device_state)
            raise DeviceFault(f"{self.port}: device did not confirm ARM within {self.timeout_s:.1f} s "
                              f"({self._n['arm_requests']} ARM sent, last sample state {st}); stopped for safety")

    def _recover(self, state: str, seq, faults: str = "") -> None:
        """DISARM (confirmed) so that the next command re-arms; bounded by ``max_rearms`` once armed."""
        if self._in_run:
            if self._n["rearms"] >= self.max_rearms:
                raise DeviceFault(f"{self.port}: device went {state} at tick {seq}"
                                  + (f" (faults {faults})" if faults else "")
                                  + f" after {self._n['rearms']} re-arms (limit {self.max_rearms}); "
                                  "stopped for safety")
            self._n["rearms"] += 1
        self.rearm()
        self._event(self._last_seq, f"re-arming after {state} at tick {seq}: DISARM confirmed, ARM with the "
                                    f"next command (re-arm {self._n['rearms']} of at most {self.max_rearms})")

    def get_observation(self) -> SensorSample:
        """Block until a new sample; return the newest one (older queued samples are dropped).

        Raises
        ------
        LinkLost
            No valid sample for ``link_timeout_periods`` periods, port closed, device
            rebooted, and reconnection impossible or over budget.
        DeviceFault
            ARM refused or unconfirmed, or a trip beyond ``max_rearms``.
        """
        while True:
            try:
                return self._observe()
            except LinkLost as e:
                lost = self._lost
                if not self._reconnect_in_run(str(e)):
                    if self._lost is not None and self._lost != lost:
                        raise LinkLost(f"{self.port}: {self._lost}") from None   # why reconnecting failed
                    raise

    def _observe(self) -> SensorSample:
        self._check_open()
        self._drain()
        self._check_arming(time.perf_counter())
        while self._newest is None:
            if self._lost is not None:
                break
            now = time.perf_counter()
            remaining = self._link_deadline() - now
            if remaining <= 0:
                since = now - max(self._last_rx, self._connected_at)
                last = "none" if self._last_seq is None else str(self._last_seq)
                raise self._lose(f"link lost: no valid sample for {since * 1e3:.0f} ms "
                                 f"({since / self.period_s:.1f} periods; last seq {last}, "
                                 f"{self._decoder.frames_corrupt} corrupt frames)")
            if self.lockstep and self._cmd_frame and now - self._cmd_t >= self.retry_s:
                # section 7.4: the COMMAND or the SAMPLE answering it was lost; send it again
                self._write(self._cmd_frame)
                self._cmd_t = now
                self._resend_asked = True
                self._n["retransmissions"] += 1
            wait = remaining if not (self.lockstep and self._cmd_frame) else min(
                remaining, self._cmd_t + self.retry_s - now)
            self._read_some(max(wait, 0.0))
            self._check_arming(time.perf_counter())
        if self._lost is not None:
            raise LinkLost(f"{self.port}: {self._lost}")
        s, t = self._newest
        self._newest = None
        self._obs = (s, t)
        self._answered = False
        self.last_raw = s
        self._n["samples_used"] += 1
        rod, pr, f = self.calibration.to_si(s)
        return SensorSample(seq=s.seq, t_s=s.seq * self.period_s, rod_m=rod, pressure_Pa=pr, force_N=f,
                            faults=int(s.faults), applied_seq=-1 if s.applied_seq == NO_SEQ else int(s.applied_seq))

    def _reconnect_in_run(self, reason: str) -> bool:
        """Section 8.5: reopen, handshake and DISARM within ``reconnect_s``, same boot only; True if done."""
        if not (self._in_run and self._arm_wanted) or self._rebooted or self.device is None \
                or self._n["reconnects"] >= self.max_reconnects or self.reconnect_s <= 0:
            return False
        boot, last = self.device.boot_id, self._last_seq
        self._ledger.abandon()
        t0 = time.perf_counter()
        self._event(last, f"link lost after tick {last}: {reason.removeprefix(self.port + ': ')}; reconnecting")
        self._close_port()
        deadline = t0 + self.reconnect_s
        why = ""
        while True:
            try:
                self._open_session(deadline, self.retry_s)
                break
            except PncliError as e:
                why = str(e)
                if time.perf_counter() + 0.02 >= deadline:
                    self._lost = f"link lost ({reason}); reconnection failed within {self.reconnect_s:.1f} s: {why}"
                    self._event(last, self._lost)
                    return False
                time.sleep(0.02)
        self._n["reconnects"] += 1
        if self.device.boot_id != boot:
            self._rebooted = True
            self._n["reboots_detected"] += 1
            self._lost = "device rebooted during the outage (new boot id): not resuming"
            self._event(last, self._lost)
            return False
        self._arm_wanted = True
        self._event(last, f"reconnected after {(time.perf_counter() - t0) * 1e3:.0f} ms (same boot, "
                          f"reconnect {self._n['reconnects']} of at most {self.max_reconnects}); re-arming")
        return True

    def send_action(self, duties) -> AppliedCommand:
        """Send 6 duties in [0, 1] (clipped, NaN -> 0, quantised to 1/10000) answering the last sample.

        While the device has not confirmed ARM, the COMMAND is preceded by ARM in the same
        write and what is returned says ``armed=False`` with zero duties (nothing applied).
        """
        self._check_open()
        d = np.clip(np.nan_to_num(np.asarray(duties, dtype=float).reshape(6), nan=0.0), 0.0, 1.0)
        q = np.rint(d * DUTY_FULL_SCALE).astype(np.int64)
        if self._obs is not None:
            seq = self._obs[0].seq
        else:
            seq = self._last_seq if self._last_seq is not None else 0
        if self.arm_on_command and not self._arm_wanted:
            self._arm_wanted = True
        frames = b""
        now = time.perf_counter()
        if self._arm_wanted and not self._arm_confirmed and not self._arm_status_ok \
                and self._left_armed is None and not self._arm_hold:
            arm_id = self._next_req()
            if self._arm_ids:
                self._event(seq, f"ARM not confirmed by tick {seq} (state {_state_name(self.device_state)}, "
                                 f"no STATUS OK): ARM sent again (attempt {len(self._arm_ids) + 1})")
            self._arm_ids.add(arm_id)
            if self._arm_t0 is None:
                self._arm_t0 = now
            frames += encode(Arm(arm_id))
            self._n["arm_requests"] += 1
        cmd = encode(Command(seq, tuple(int(x) for x in q)))
        self._write(frames + cmd)
        now = time.perf_counter()
        self._cmd_frame, self._cmd_t = cmd, now
        self._n["commands_sent"] += 1
        if self._in_run:
            self._n["commands_run"] += 1
            self._ledger.sent(seq)
        if self._obs is not None and not self._answered:
            lat = now - self._obs[1]
            self._latency.add(lat)
            if lat > self.period_s and not self.lockstep:   # a lock-step device waits for it
                self._n["late_commands"] += 1
            self._answered = True
        self._cmd_for = seq
        zeros = np.zeros(6)
        if not self._arm_confirmed:
            if not self._arm_wanted:
                note = "not armed"
            elif self.device_state == DeviceState.SAFE:
                note = "device SAFE (watchdog tripped): vented until re-armed"
            else:
                note = "arming: the device has not confirmed ARM"
            return AppliedCommand(seq=seq, duties=zeros, armed=False, note=note)
        return AppliedCommand(seq=seq, duties=q / DUTY_FULL_SCALE, armed=True)

    def describe(self) -> dict:
        ack = self.device
        d = {"backend": "serial", "port": self.port, "period_s": self.period_s, "baudrate": self.baudrate,
             "low_latency": self.low_latency, "protocol_version": PROTOCOL_VERSION,
             "schema_hash": f"0x{SCHEMA_HASH:08x}",
             "calibration": self.calibration.source if self.calibration is not None else None,
             "max_rearms": self.max_rearms, "max_reconnects": self.max_reconnects,
             "reconnect_s": self.reconnect_s}
        if ack is not None:
            d.update({"device_boot_id": ack.boot_id, "watchdog_ticks": ack.watchdog_ticks,
                      "lockstep": self.lockstep})
        return d

    def ground_truth(self) -> None:
        """Hardware has no ground truth."""
        return None


def open_serial_backend(port: str, calibration_path: str | Path | None = None, **kwargs) -> SerialBackend:
    """The serial backend for ``port`` with an optional calibration file (not yet connected).

    Use it as a context manager (``with open_serial_backend(p) as rig: ...``) or call
    :meth:`SerialBackend.connect`.  A malformed calibration file raises
    :class:`~pncli.errors.ConfigError` here; port problems raise on connect.
    """
    cal = load_calibration(calibration_path) if calibration_path is not None else None
    return SerialBackend(port, calibration=cal, **kwargs)
