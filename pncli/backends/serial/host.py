"""The serial hardware backend: a rig (or its emulator) behind the device interface.

One loop, driven by the blocking read of samples (no reader thread):
:meth:`SerialBackend.get_observation` reads every byte available, decodes the frames,
and returns the *newest* SAMPLE (older queued ones are dropped and counted);
:meth:`SerialBackend.send_action` writes the COMMAND answering it.  The device is the
clock (docs/protocol.md): sample ``k`` is taken at ``k * period``, the command answering
it is applied from tick ``k + 1``.

Safety: :meth:`connect` handshakes and leaves the device DISARMED (vented); the first
:meth:`send_action` arms it (ARM and COMMAND in one write, so the watchdog never sees an
armed device without a command).  If the device watchdog trips (SAFE), commands are
ignored until :meth:`rearm`.  :meth:`disconnect` sends DISARM (vents every valve).
"""

from __future__ import annotations

import select
import struct
import time
from pathlib import Path

import numpy as np
import serial

from pncli.backends.base import AppliedCommand, Backend, LinkLost, SensorSample
from pncli.backends.serial.calibration import Calibration, load_calibration
from pncli.backends.serial.codec import BadLength, DecodeError, StreamDecoder, encode
from pncli.backends.serial.messages import (
    DUTY_FULL_SCALE, NO_SEQ, PROTOCOL_VERSION, SCHEMA_HASH, Arm, Command, DeviceState, Disarm, Fault,
    Hello, HelloAck, HelloAckFlag, MsgType, Sample, Status, StatusCode,
)
from pncli.backends.serial.port import DEFAULT_BAUDRATE, open_port
from pncli.backends.serial.stats import LatencyRecorder
from pncli.errors import PncliError

__all__ = ["SerialBackend", "open_serial_backend"]

_HELLO_RESEND_S = 0.2
_VERSION_HASH = struct.Struct("<HI")


class SerialBackend(Backend):
    """A rig over a serial port, a pty or a ``socket://`` URL.

    Parameters
    ----------
    port : str
        Device path or pyserial URL (``/dev/ttyACM0``, ``/dev/pts/7``,
        ``socket://127.0.0.1:5760``).
    calibration : Calibration or path, optional
        Counts -> SI calibration; a path is read with
        :func:`~pncli.backends.serial.calibration.load_calibration`.  Default: the
        nominal calibration announced by the device in HELLO_ACK.
    timeout_s : float
        Bound of :meth:`connect` (open, handshake, DISARM) and of every request.
    baudrate : int
        UART rate (ignored by USB CDC, pty and TCP).
    arm_on_command : bool
        Arm the device with the first :meth:`send_action` (default).  ``False`` keeps
        it DISARMED: commands are sent (they clock a lock-step emulator) but ignored.
    link_timeout_periods : float
        Link lost after this many sample periods without a valid SAMPLE (a lock-step
        device, which has no wall clock, gets ``timeout_s`` instead).
    low_latency : bool
        Try the driver's low-latency mode.

    Notes
    -----
    Errors while connecting (no such port, busy, no answer, other protocol version or
    schema) raise :class:`~pncli.errors.PncliError` ``"<port>: <problem>"`` within
    ``timeout_s``.  Losing the device afterwards raises
    :class:`~pncli.backends.base.LinkLost` with a one-line reason;
    :meth:`reconnect` goes through the handshake again.
    """

    name = "serial"

    def __init__(self, port: str, calibration: Calibration | str | Path | None = None, timeout_s: float = 2.0,
                 *, baudrate: int = DEFAULT_BAUDRATE, arm_on_command: bool = True,
                 link_timeout_periods: float = 3, low_latency: bool = True):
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
                       commands_sent=0, late_commands=0, deadline_misses=0, link_lost=0, reconnects=0,
                       reboots_detected=0, bytes_received=0, faults_reported=0)
        self._corrupt_before = 0
        self._ok_before = 0
        self._errors_before: dict = {}
        self._reset_link()

    # -- link state -----------------------------------------------------------------------
    def _reset_link(self) -> None:
        self._last_seq: int | None = None
        self._last_rx = 0.0
        self._newest: tuple | None = None       # (Sample, rx time) not yet returned
        self._obs: tuple | None = None          # (Sample, rx time) last returned
        self._answered = True
        self._cmd_for: int | None = None        # seq answered by the last COMMAND
        self._armed = False
        self._arm_seq: int | None = None
        self._arm_refused: str | None = None
        self._lost: str | None = None
        self._ack: HelloAck | None = None
        self._foreign: tuple | None = None      # (version, hash) of a HELLO_ACK we cannot parse
        self._statuses: dict[int, Status] = {}
        self._connected_at = 0.0
        self.device_state: int = DeviceState.DISARMED
        self.last_raw: Sample | None = None
        self.last_fault: Fault | None = None

    def _next_req(self) -> int:
        self._req_seq = (self._req_seq + 1) & 0xFFFFFFFF
        return self._req_seq

    # -- connection -----------------------------------------------------------------------
    def connect(self) -> None:
        """Open the port, handshake (version and schema hash), DISARM; arming waits for the first command."""
        if self._ser is not None:
            return
        deadline = time.perf_counter() + self.timeout_s
        self._reset_link()
        self._ser, self.low_latency = open_port(self.port, self.baudrate, self.low_latency_requested,
                                                connect_timeout_s=self.timeout_s)
        self._fd = self._ser.fileno()
        try:
            self._handshake(deadline)
            self._request(Disarm(self._next_req()), deadline, "DISARM")
        except LinkLost as e:
            self._close_port()
            raise PncliError(f"{e} (while connecting)") from None
        except BaseException:
            self._close_port()
            raise
        self._connected_at = time.perf_counter()

    def disconnect(self) -> None:
        """DISARM (every valve vented) and close the port; safe to call twice."""
        if self._ser is None:
            return
        try:
            if self._lost is None:
                d = Disarm(self._next_req())
                self._write(encode(d))
                end = time.perf_counter() + min(0.2, self.timeout_s)
                while d.seq not in self._statuses and time.perf_counter() < end:
                    self._read_some(end - time.perf_counter())
        except (LinkLost, PncliError, OSError, serial.SerialException):
            pass
        finally:
            self._close_port()

    def reconnect(self) -> None:
        """Close the port (without DISARM), reopen it and go through the handshake again."""
        self._close_port()
        self._n["reconnects"] += 1
        self.connect()

    def rearm(self) -> None:
        """Leave SAFE: DISARM now (confirmed by the device); the next command re-arms.

        Raises
        ------
        LinkLost
            If the device does not confirm within ``timeout_s``.
        """
        self._check_open()
        self._request(Disarm(self._next_req()), time.perf_counter() + self.timeout_s, "DISARM")
        self._armed = False
        self._arm_refused = None

    def _close_port(self) -> None:
        if self._ser is not None:
            self._fold_decoder()
            try:
                self._ser.close()
            except Exception:  # noqa: BLE001 - closing a dead port must not fail
                pass
        self._ser = None
        self._fd = -1

    def _fold_decoder(self) -> None:
        d = self._decoder
        self._ok_before += d.frames_ok
        self._corrupt_before += d.frames_corrupt
        for k, v in d.errors.items():
            self._errors_before[k] = self._errors_before.get(k, 0) + v
        d.reset()

    def _check_open(self) -> None:
        if self._ser is None:
            raise RuntimeError("backend not connected")
        if self._lost is not None:
            raise LinkLost(f"{self.port}: {self._lost}")

    # -- handshake and requests -------------------------------------------------------------
    def _handshake(self, deadline: float) -> None:
        try:
            self._ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        self._fold_decoder()
        hello = Hello(self._next_req(), PROTOCOL_VERSION, SCHEMA_HASH)
        bytes0 = self._n["bytes_received"]
        corrupt0 = self._decoder.frames_corrupt
        resend = 0.0
        while self._ack is None or self._ack.seq != hello.seq:
            if self._foreign is not None:
                self._mismatch(*self._foreign)
            now = time.perf_counter()
            if now >= deadline:
                got = self._n["bytes_received"] - bytes0
                bad = self._decoder.frames_corrupt - corrupt0
                why = (f"received {got} bytes but no valid answer ({bad} corrupt frames): wrong baud rate "
                       "or not a pncli rig?" if got else "nothing received: is the device on and the emulator running?")
                raise PncliError(f"{self.port}: no answer to HELLO within {self.timeout_s:.1f} s; {why}")
            if now >= resend:
                self._write(encode(hello))
                resend = now + _HELLO_RESEND_S
            self._read_some(min(deadline, resend) - now)
        ack = self._ack
        if ack.version != PROTOCOL_VERSION or ack.schema_hash != SCHEMA_HASH:
            self._mismatch(ack.version, ack.schema_hash)
        if (ack.n_pot, ack.n_pressure, ack.n_force) != (6, 6, 1):
            raise PncliError(f"{self.port}: device has {ack.n_pot} pots, {ack.n_pressure} pressure sensors and "
                             f"{ack.n_force} force sensors; this host needs 6, 6 and 1")
        if ack.period_us <= 0:
            raise PncliError(f"{self.port}: device announces a sample period of {ack.period_us} us")
        self.device = ack
        self.period_s = ack.period_us / 1e6
        self.lockstep = bool(ack.flags & HelloAckFlag.LOCKSTEP)
        self.calibration = self._user_calibration or Calibration.from_hello_ack(ack)

    def _mismatch(self, version: int, shash: int):
        if version != PROTOCOL_VERSION:
            raise PncliError(f"{self.port}: device speaks rig protocol version {version}, this host speaks "
                             f"version {PROTOCOL_VERSION} (update the firmware or pncli)")
        raise PncliError(f"{self.port}: device message schema hash 0x{shash:08x} differs from this host's "
                         f"0x{SCHEMA_HASH:08x} (firmware built from another protocol layout, docs/protocol.md)")

    def _request(self, msg, deadline: float, what: str) -> Status:
        self._write(encode(msg))
        while msg.seq not in self._statuses:
            now = time.perf_counter()
            if now >= deadline:
                raise self._lose(f"no answer to {what} within {self.timeout_s:.1f} s")
            self._read_some(deadline - now)
        st = self._statuses.pop(msg.seq)
        if st.code != StatusCode.OK:
            raise PncliError(f"{self.port}: device refused {what}: {_code_name(st.code)}")
        return st

    # -- I/O --------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as e:
            raise self._lose(f"write failed: {e}") from None

    def _lose(self, reason: str) -> LinkLost:
        if self._lost is None:
            self._n["link_lost"] += 1
        self._lost = reason
        return LinkLost(f"{self.port}: {reason}")

    def _read_some(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for bytes, decode all that are available; True if any."""
        if timeout > 0:
            try:
                ready, _, _ = select.select([self._fd], [], [], timeout)
            except (OSError, ValueError) as e:
                raise self._lose(f"port error: {e}") from None
            if not ready:
                return False
        try:
            data = self._ser.read(65536)
        except (serial.SerialException, OSError) as e:
            raise self._lose(f"port closed or unplugged ({e})") from None
        if not data:
            return False
        now = time.perf_counter()
        self._n["bytes_received"] += len(data)
        for item in self._decoder.feed(data):
            self._handle(item, now)
        return True

    def _drain(self) -> None:
        while self._read_some(0.0):
            pass

    # -- incoming messages -----------------------------------------------------------------
    def _handle(self, item, now: float) -> None:
        if isinstance(item, DecodeError):
            if (isinstance(item, BadLength) and item.msg_type == MsgType.HELLO_ACK
                    and len(item.payload) >= 5 + _VERSION_HASH.size):
                self._foreign = _VERSION_HASH.unpack_from(item.payload, 5)
            return
        if isinstance(item, Sample):
            self._on_sample(item, now)
        elif isinstance(item, HelloAck):
            self._ack = item
        elif isinstance(item, Status):
            if item.request_type == MsgType.ARM and item.seq == self._arm_seq and item.code != StatusCode.OK:
                self._arm_refused = _code_name(item.code)
                self._armed = False
            else:
                self._statuses[item.seq] = item
        elif isinstance(item, Fault):
            self.last_fault = item
            self._n["faults_reported"] += 1

    def _on_sample(self, s: Sample, now: float) -> None:
        last = self._last_seq
        if last is not None:
            if s.seq < last:
                if self._lost is None:
                    self._n["reboots_detected"] += 1
                self._lose(f"device rebooted (sample seq went back from {last} to {s.seq}); reconnect")
                return
            if s.seq == last:
                self._n["duplicates"] += 1
                return
            self._n["frames_lost"] += s.seq - last - 1
            self._intervals.add(now - self._last_rx)
        self._last_seq = s.seq
        self._last_rx = now
        self._n["samples_received"] += 1
        if self._cmd_for is not None and self._cmd_for == s.seq - 1 and s.state == DeviceState.ARMED:
            if s.applied_seq != self._cmd_for:
                self._n["deadline_misses"] += 1
        if self._newest is not None:
            self._n["samples_stale"] += 1
        self._newest = (s, now)
        self.device_state = s.state

    # -- the control loop ---------------------------------------------------------------------
    def _link_deadline(self) -> float:
        base = max(self._last_rx, self._connected_at)
        if self.lockstep:
            return base + self.timeout_s
        return base + self.link_timeout_periods * self.period_s

    def get_observation(self) -> SensorSample:
        """Block until a new sample; return the newest one (older queued samples are dropped).

        Raises
        ------
        LinkLost
            No valid sample for ``link_timeout_periods`` periods, port closed, device
            rebooted.
        """
        self._check_open()
        self._drain()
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
            self._read_some(remaining)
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

    def send_action(self, duties) -> AppliedCommand:
        """Send 6 duties in [0, 1] (clipped, NaN -> 0, quantised to 1/10000) answering the last sample."""
        self._check_open()
        d = np.clip(np.nan_to_num(np.asarray(duties, dtype=float).reshape(6), nan=0.0), 0.0, 1.0)
        q = np.rint(d * DUTY_FULL_SCALE).astype(np.int64)
        if self._obs is not None:
            seq = self._obs[0].seq
        else:
            seq = self._last_seq if self._last_seq is not None else 0
        frames = b""
        if self.arm_on_command and not self._armed and self._arm_refused is None:
            self._arm_seq = self._next_req()
            frames += encode(Arm(self._arm_seq))
            self._armed = True
        frames += encode(Command(seq, tuple(int(x) for x in q)))
        self._write(frames)
        now = time.perf_counter()
        self._n["commands_sent"] += 1
        if self._obs is not None and not self._answered:
            lat = now - self._obs[1]
            self._latency.add(lat)
            if lat > self.period_s:
                self._n["late_commands"] += 1
            self._answered = True
        self._cmd_for = seq
        zeros = np.zeros(6)
        if not self._armed:
            note = f"device refused ARM: {self._arm_refused}" if self._arm_refused else "not armed"
            return AppliedCommand(seq=seq, duties=zeros, armed=False, note=note)
        if self.device_state == DeviceState.SAFE:
            return AppliedCommand(seq=seq, duties=zeros, armed=False,
                                  note="device SAFE (watchdog tripped): vented until rearm()")
        return AppliedCommand(seq=seq, duties=q / DUTY_FULL_SCALE, armed=True)

    # -- reporting -------------------------------------------------------------------------------
    def timing(self) -> dict:
        """Timing and link statistics for the run summary (flat, JSON-ready).

        Keys: ``latency_median_ms``, ``latency_p99_ms``, ``latency_max_ms`` (sample read to
        command written), ``late_commands`` (latency above one period),
        ``deadline_misses`` (commands the device did not apply on the tick they were
        due, from ``applied_seq``), ``frames_lost`` (sequence gaps), ``frames_corrupt``,
        ``samples_stale`` (older queued samples dropped), ``sample_interval_max_ms``, and
        counters of samples, commands, duplicates, reconnects and reboots.
        """
        lat = self._latency.summary_ms()
        iv = self._intervals.summary_ms()
        errors = dict(self._errors_before)
        for k, v in self._decoder.errors.items():
            errors[k] = errors.get(k, 0) + v
        out = {
            "latency_median_ms": lat["median"], "latency_p99_ms": lat["p99"], "latency_max_ms": lat["max"],
            "latency_n": lat["n"],
            "frames_ok": self._ok_before + self._decoder.frames_ok,
            "frames_corrupt": self._corrupt_before + self._decoder.frames_corrupt,
            "decode_errors": errors,
            "sample_interval_median_ms": iv["median"], "sample_interval_max_ms": iv["max"],
        }
        out.update(self._n)
        return out

    def describe(self) -> dict:
        ack = self.device
        d = {"backend": "serial", "port": self.port, "period_s": self.period_s, "baudrate": self.baudrate,
             "low_latency": self.low_latency, "protocol_version": PROTOCOL_VERSION,
             "schema_hash": f"0x{SCHEMA_HASH:08x}",
             "calibration": self.calibration.source if self.calibration is not None else None}
        if ack is not None:
            d.update({"device_boot_id": ack.boot_id, "watchdog_ticks": ack.watchdog_ticks,
                      "lockstep": self.lockstep})
        return d

    def ground_truth(self) -> None:
        """Hardware has no ground truth."""
        return None


def _code_name(code: int) -> str:
    try:
        return StatusCode(code).name
    except ValueError:
        return f"code {code}"


def open_serial_backend(port: str, calibration_path: str | Path | None = None, **kwargs) -> SerialBackend:
    """The serial backend for ``port`` with an optional calibration file (not yet connected).

    Use it as a context manager (``with open_serial_backend(p) as rig: ...``) or call
    :meth:`SerialBackend.connect`.  A malformed calibration file raises
    :class:`~pncli.errors.ConfigError` here; port problems raise on connect.
    """
    cal = load_calibration(calibration_path) if calibration_path is not None else None
    return SerialBackend(port, calibration=cal, **kwargs)
