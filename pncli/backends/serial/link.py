"""The link to the device, below the control loop: port, handshake, requests, frames in and out.

:class:`SerialLink` is the half of :class:`~pncli.backends.serial.host.SerialBackend` that
talks the protocol (docs/protocol.md): it opens the port and handshakes (HELLO /
HELLO_ACK, version and schema hash), sends DISARM / ARM requests and waits for their
STATUS, reads and decodes what the device sends (SAMPLE, STATUS, FAULT) and reconnects a
lost link.  Its state is set up by :meth:`SerialBackend.__init__`; the control loop
(arming, observations, commands) is in :mod:`pncli.backends.serial.host`.
"""

from __future__ import annotations

import select
import struct
import time

import serial

from pncli.backends.base import LinkLost
from pncli.backends.serial.port import open_port
from pncli.errors import PncliError
from pncli.protocol.calibration import Calibration
from pncli.protocol.codec import BadLength, DecodeError, encode
from pncli.protocol.messages import (
    NO_SEQ, PROTOCOL_VERSION, SCHEMA_HASH, DeviceState, Disarm, Fault, FaultFlag, Hello, HelloAck,
    HelloAckFlag, MsgType, Sample, Status, StatusCode,
)

__all__ = ["SerialLink"]

#: HELLO is resent this often while connecting (a device may still be booting) ...
_HELLO_RESEND_S = 0.2
#: ... and DISARM / ARM requests, HELLO while reconnecting, and a lock-step COMMAND this often.
_RETRY_S = 0.05
#: DISARM on the way out is retried for at most this long.
_DISARM_ON_EXIT_S = 0.5
_VERSION_HASH = struct.Struct("<HI")


class SerialLink:
    """The protocol side of :class:`~pncli.backends.serial.host.SerialBackend` (a mixin: no state of its own)."""

    # -- link state -----------------------------------------------------------------------
    def _reset_link(self) -> None:
        """Per-connection state (``_last_seq`` is kept: a reconnect to the same boot goes on)."""
        self._last_rx = 0.0
        self._newest: tuple | None = None       # (Sample, rx time) not yet returned
        self._obs: tuple | None = None          # (Sample, rx time) last returned
        self._answered = True
        self._cmd_for: int | None = None        # seq answered by the last COMMAND
        self._cmd_frame = b""                   # bytes of the last COMMAND (lock-step retransmission)
        self._cmd_t = 0.0
        self._arm_confirmed = False
        self._arm_status_ok = False
        self._arm_ids: set[int] = set()
        self._arm_t0: float | None = None
        self._arm_refused: str | None = None
        self._arm_hold = False
        self._bad_state_seen = False
        self._left_armed: Sample | None = None
        self._resend_asked = False
        self._lost: str | None = None
        self._rebooted = False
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

    def _event(self, seq: int | None, text: str) -> None:
        self._events.append((-1 if seq is None else int(seq), text))

    def pop_events(self) -> list[tuple[int, str]]:
        """Events since the last call, as ``(device seq, text)``: arming, trips, re-arms,
        link losses and reconnections (the session writes them on ``/events``)."""
        ev, self._events = self._events, []
        return ev

    @property
    def armed(self) -> bool:
        """The device confirmed ARM (STATUS OK and an ARMED sample) and has not left it since."""
        return self._arm_confirmed

    # -- connection -----------------------------------------------------------------------
    def connect(self) -> None:
        """Open the port, handshake (version and schema hash), DISARM; arming waits for :meth:`arm`."""
        if self._ser is not None:
            return
        self._last_seq = None
        self._open_session(time.perf_counter() + self.timeout_s, _HELLO_RESEND_S)

    def _open_session(self, deadline: float, hello_resend_s: float) -> None:
        self._reset_link()
        self._ser, self.low_latency = open_port(self.port, self.baudrate, self.low_latency_requested,
                                                connect_timeout_s=max(0.05, deadline - time.perf_counter()))
        self._fd = self._ser.fileno()
        try:
            self._handshake(deadline, hello_resend_s)
            self._request(Disarm(self._next_req()), deadline, "DISARM")
        except LinkLost as e:
            self._close_port()
            raise PncliError(f"{e} (while connecting)") from None
        except BaseException:
            self._close_port()
            raise
        self._connected_at = time.perf_counter()
        #: newest device tick seen when DISARM was confirmed (samples up to it predate it)
        self.connected_seq = self._last_seq

    def disconnect(self) -> None:
        """DISARM (every valve vented; retried) and close the port; safe to call twice.

        DISARM is attempted on every exit path while the port is open, also after a
        lost link or a reboot (best effort: a dead link cannot confirm it).
        :attr:`disarmed_on_exit` tells whether the device confirmed it.
        """
        if self._ser is None:
            return
        ok = False
        try:
            self._lost = None            # try even if the link was declared lost
            d = Disarm(self._next_req())
            self._n["disarm_requests"] += 1
            self._write(encode(d))
            end = time.perf_counter() + min(_DISARM_ON_EXIT_S, self.timeout_s)
            resend = time.perf_counter() + self.retry_s
            while d.seq not in self._statuses:
                now = time.perf_counter()
                if now >= end:
                    break
                if now >= resend:
                    self._write(encode(d))
                    resend = now + self.retry_s
                self._read_some(min(end, resend) - now)
            st = self._statuses.get(d.seq)
            ok = st is not None and st.code == StatusCode.OK and st.state == DeviceState.DISARMED
        except (LinkLost, PncliError, OSError, serial.SerialException):
            pass
        except BaseException:
            self._close_port()
            raise
        self.disarmed_on_exit = ok
        self._close_port()

    def reconnect(self) -> None:
        """Close the port (without DISARM), reopen it and go through the handshake again."""
        self._close_port()
        self._n["reconnects"] += 1
        self.connect()

    def rearm(self) -> None:
        """Leave SAFE: DISARM now (confirmed by the device, retried); the next command re-arms.

        Raises
        ------
        LinkLost
            If the device does not confirm within ``timeout_s``.
        """
        self._check_open()
        self._request(Disarm(self._next_req()), time.perf_counter() + self.timeout_s, "DISARM")
        self._arm_confirmed = False
        self._arm_status_ok = False
        self._arm_refused = None
        self._arm_ids.clear()
        self._arm_t0 = None
        self._arm_wanted = True
        self._arm_hold = False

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
    def _handshake(self, deadline: float, resend_s: float = _HELLO_RESEND_S) -> None:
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
                self._resend_asked = True       # a lock-step device answers with its SAMPLE again
                resend = now + resend_s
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
        """Send a request and wait for the STATUS echoing its seq, resending every ``retry_s``
        (the same request id: DISARM and ARM are idempotent)."""
        key = "disarm_requests" if isinstance(msg, Disarm) else "arm_requests"
        frame = encode(msg)
        resend = 0.0
        while msg.seq not in self._statuses:
            now = time.perf_counter()
            if now >= deadline:
                raise self._lose(f"no answer to {what} within {self.timeout_s:.1f} s "
                                 f"({self._n[key]} {what} frames sent)")
            if now >= resend:
                self._write(frame)
                self._n[key] += 1
                resend = now + self.retry_s
            self._read_some(min(deadline, resend) - now)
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
            if item.request_type == MsgType.ARM and item.seq in self._arm_ids:
                if item.code == StatusCode.OK:
                    self._arm_status_ok = True
                elif self._arm_refused is None:
                    self._arm_refused = _code_name(item.code)
            else:
                self._statuses[item.seq] = item
                if len(self._statuses) > 32:
                    self._statuses.pop(next(iter(self._statuses)))
        elif isinstance(item, Fault):
            self.last_fault = item
            self._n["faults_reported"] += 1
            self._event(item.seq, f"device FAULT at tick {item.seq}: {_fault_names(item.faults)} "
                                  f"(cause bit {item.cause}), state {_state_name(item.state)}")

    def _on_sample(self, s: Sample, now: float) -> None:
        last = self._last_seq
        if last is not None:
            if s.seq < last:
                if self._lost is None:
                    self._n["reboots_detected"] += 1
                self._rebooted = True
                self._lose(f"device rebooted (sample seq went back from {last} to {s.seq})")
                return
            if s.seq == last:
                if self._resend_asked:
                    self._n["samples_resent"] += 1   # the copy a HELLO or a retransmission asks for
                    self._resend_asked = False
                else:
                    self._n["duplicates"] += 1
                return
            self._n["frames_lost"] += s.seq - last - 1
            if self._last_rx:
                self._intervals.add(now - self._last_rx)
        self._resend_asked = False
        self._last_seq = s.seq
        self._last_rx = now
        self._n["samples_received"] += 1
        if self._cmd_for is not None and self._cmd_for == s.seq - 1 and self._in_run:
            if s.applied_seq != self._cmd_for:
                self._n["deadline_misses"] += 1
        self._ledger.sample(s.seq, -1 if s.applied_seq == NO_SEQ else int(s.applied_seq))
        if self._newest is not None:
            self._n["samples_stale"] += 1
        self._newest = (s, now)
        self.device_state = s.state
        if self._arm_confirmed and s.state != DeviceState.ARMED:
            self._arm_confirmed = False
            self._arm_status_ok = False
            self._arm_ids.clear()
            self._left_armed = s
            if s.state == DeviceState.SAFE:
                self._n["watchdog_trips"] += 1
            self._event(s.seq, f"device left ARMED at tick {s.seq}: state {_state_name(s.state)}, "
                               f"faults {_fault_names(s.faults)}")
        elif (not self._arm_confirmed and self._arm_status_ok and s.state == DeviceState.ARMED
              and self._cmd_for is not None and s.applied_seq == self._cmd_for):
            self._arm_confirmed = True
            self._arm_t0 = None
            self._bad_state_seen = False
            if not self._in_run:
                self._in_run = True
                self._run_first_seq = s.seq
                self._run_base = self.counters()     # the link metrics count from here
            self._event(s.seq, f"armed at tick {s.seq} (STATUS OK, sample ARMED, command {s.applied_seq} applied)")


def _state_name(state: int) -> str:
    try:
        return DeviceState(state).name
    except ValueError:
        return f"state {state}"


def _fault_names(faults: int) -> str:
    if not faults:
        return "none"
    names = [f.name for f in FaultFlag if f.value and faults & f.value]
    return "|".join(names) if names else f"0x{faults:04x}"


def _code_name(code: int) -> str:
    try:
        return StatusCode(code).name
    except ValueError:
        return f"code {code}"
