"""The emulated rig firmware: plant + state machine + watchdog + ADC, without any transport.

:class:`DeviceModel` is what a microcontroller on the real rig does, one tick at a time:

- :meth:`DeviceModel.receive` handles one decoded host message (HELLO, ARM, DISARM,
  COMMAND) and returns the replies;
- :meth:`DeviceModel.tick` starts tick ``k``: latches the newest valid COMMAND (or
  counts a watchdog miss), samples the sensors and returns the SAMPLE (preceded by a
  FAULT when the watchdog trips);
- :meth:`DeviceModel.advance` integrates the plant over the period that just started,
  with the valves latched at the tick.

Calling ``tick(); advance()`` per period reproduces :class:`~pncli.backends.sim.SimBackend`
exactly (same seed, same duty sequence -> the same sensor stream), which the transports
exploit in lock-step mode.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

import numpy as np

from pncli.plant.params import RigParams
from pncli.plant.rig import SimulatedRig, warm_up
from pncli.protocol.calibration import Calibration
from pncli.protocol.codec import BadLength, DecodeError
from pncli.protocol.messages import (
    DUTY_FULL_SCALE, NO_SEQ, PROTOCOL_VERSION, SCHEMA_HASH, Arm, Command, DeviceState, Disarm, Fault,
    FaultFlag, Hello, HelloAck, HelloAckFlag, Message, MsgType, Sample, Status, StatusCode,
)

__all__ = ["DeviceCalibration", "DeviceModel", "WATCHDOG_TICKS"]

#: Ticks without a valid COMMAND before the device goes SAFE.
WATCHDOG_TICKS = 3

_U16_MAX = 0xFFFF
_I32_MAX = 0x7FFFFFFF


@dataclass(frozen=True)
class DeviceCalibration:
    """The emulated ADCs: ``counts = round(SI / lsb) + zero``, clamped to the full scale.

    The emulated converters have 16-bit range (u16 for pots and pressures, i32 for the
    force) so no reading of the simulator is clipped; the zeros leave room for the
    negative readings that offsets and noise produce.
    """

    pot_lsb_m: float
    pressure_lsb_Pa: float
    force_lsb_N: float
    pot_zero: int = 256
    pressure_zero: int = 1024
    force_zero: int = 0
    pot_full_scale: int = _U16_MAX
    pressure_full_scale: int = _U16_MAX
    force_full_scale: int = _I32_MAX

    @classmethod
    def from_rig(cls, rig: RigParams) -> "DeviceCalibration":
        """ADC steps equal to the rig's sensor resolutions (``[sensors]`` of the rig file)."""
        s = rig.sensors
        return cls(pot_lsb_m=s.pot_resolution_m, pressure_lsb_Pa=s.pressure_resolution_Pa,
                   force_lsb_N=s.force_resolution_N)

    def host_calibration(self) -> Calibration:
        """The exact counts -> SI calibration of these ADCs (float64 gains)."""
        return Calibration.nominal(self.pot_zero, self.pot_lsb_m, self.pressure_zero, self.pressure_lsb_Pa,
                                   self.force_zero, self.force_lsb_N, source="emulator exact")

    def to_counts(self, rod_m, pressure_Pa, force_N):
        """Counts of one reading and whether any channel was clamped."""
        pot = np.rint(np.asarray(rod_m) / self.pot_lsb_m).astype(np.int64) + self.pot_zero
        pr = np.rint(np.asarray(pressure_Pa) / self.pressure_lsb_Pa).astype(np.int64) + self.pressure_zero
        f = int(np.rint(force_N / self.force_lsb_N)) + self.force_zero
        potc = np.clip(pot, 0, self.pot_full_scale)
        prc = np.clip(pr, 0, self.pressure_full_scale)
        fc = max(-self.force_full_scale, min(self.force_full_scale, f))
        sat = bool(np.any(potc != pot) or np.any(prc != pr) or fc != f)
        return tuple(int(x) for x in potc), tuple(int(x) for x in prc), fc, sat


class DeviceModel:
    """The rig firmware's logic around a :class:`~pncli.plant.rig.SimulatedRig`.

    Parameters
    ----------
    rig : RigParams
        Plant parameters.
    seed : int
        Plant seed (sensor offsets and noise), as for :class:`~pncli.backends.sim.SimBackend`.
    initial : {"vented", "home"}
        Initial plant state.
    watchdog_ticks : int
        Ticks without a valid COMMAND (while ARMED) before SAFE.
    calibration : DeviceCalibration, optional
        ADC model (default :meth:`DeviceCalibration.from_rig`).
    lockstep : bool
        Announce lock-step mode in HELLO_ACK and resend the current SAMPLE after it.
    protocol_version, schema_hash : int, optional
        What the device announces (fault injection: a wrong value).
    boot_seed : int, optional
        Seed of the boot ids (default: drawn from the OS, as a firmware draws its boot id:
        two emulators must not look like one device to a host that reconnects).

    Attributes
    ----------
    k : int
        Tick of the current boot (-1 before the first).
    state : DeviceState
    counters : dict
        ``commands_ok``, ``commands_rejected``, ``commands_ignored``, ``rx_corrupt``,
        ``watchdog_trips``, ``reboots``, ``ticks``.
    """

    def __init__(self, rig: RigParams, seed: int = 0, initial: str = "vented", *,
                 watchdog_ticks: int = WATCHDOG_TICKS, calibration: DeviceCalibration | None = None,
                 lockstep: bool = False, protocol_version: int | None = None, schema_hash: int | None = None,
                 boot_seed: int | None = None):
        self.rig = rig
        warm_up(rig)  # compile before serving: a compile must not look like a stalled device
        self.plant = SimulatedRig(rig, seed=seed, initial=initial)
        self.period_us = int(round(self.plant.period_s * 1e6))
        self.watchdog_ticks = int(watchdog_ticks)
        self.adc = calibration or DeviceCalibration.from_rig(rig)
        self.lockstep = bool(lockstep)
        self.protocol_version = PROTOCOL_VERSION if protocol_version is None else int(protocol_version)
        self.schema_hash = SCHEMA_HASH if schema_hash is None else int(schema_hash)
        self._boot_rng = random.Random(boot_seed)
        self.counters = dict(commands_ok=0, commands_rejected=0, commands_ignored=0, rx_corrupt=0,
                             watchdog_trips=0, reboots=0, ticks=0)
        self.active = np.zeros(6)
        self.boot()

    # -- boot ---------------------------------------------------------------------------------
    def boot(self) -> None:
        """Power-on reset of the firmware (the plant keeps its physical state)."""
        self.boot_id = self._boot_rng.getrandbits(32)
        self.k = -1
        self.state = DeviceState.DISARMED
        self.handshake_ok = False
        self.latched = FaultFlag.NONE
        self._transient = FaultFlag.NONE
        self.active = np.zeros(6)
        self.applied_seq = NO_SEQ
        self._pending: tuple | None = None
        self._newest_seq = -1
        self._missed = 0
        self.last_sample: Sample | None = None

    def reboot(self) -> None:
        """A device reboot (fault injection): DISARMED, vented, tick counter back to 0."""
        self.counters["reboots"] += 1
        self.boot()

    # -- host messages ---------------------------------------------------------------------------
    def hello_ack(self, seq: int) -> HelloAck:
        a = self.adc
        return HelloAck(seq=seq, version=self.protocol_version, schema_hash=self.schema_hash,
                        period_us=self.period_us, watchdog_ticks=self.watchdog_ticks,
                        flags=int(HelloAckFlag.LOCKSTEP if self.lockstep else HelloAckFlag.NONE),
                        state=int(self.state), boot_id=self.boot_id, n_pot=6, n_pressure=6, n_force=1,
                        pot_full_scale=a.pot_full_scale, pressure_full_scale=a.pressure_full_scale,
                        force_full_scale=a.force_full_scale, pot_zero=a.pot_zero, pot_lsb_m=a.pot_lsb_m,
                        pressure_zero=a.pressure_zero, pressure_lsb_Pa=a.pressure_lsb_Pa,
                        force_zero=a.force_zero, force_lsb_N=a.force_lsb_N)

    def _status(self, req: Message, code: StatusCode) -> Status:
        return Status(seq=req.seq, request_type=int(req.TYPE), code=int(code), state=int(self.state),
                      faults=int(self.latched), rx_corrupt=self.counters["rx_corrupt"])

    def receive_error(self, err: DecodeError) -> list[Message]:
        """A rejected frame arrived: counted, flagged in the next SAMPLE; nothing is answered,
        except a CRC-valid HELLO of another length (a host of another protocol version),
        which gets the HELLO_ACK (so that host can name both versions) and disables ARM."""
        if isinstance(err, BadLength) and err.msg_type == MsgType.HELLO and len(err.payload) >= 11:
            self.handshake_ok = False
            return [self.hello_ack(int.from_bytes(err.payload[1:5], "little"))]
        self.counters["rx_corrupt"] += 1
        self._transient |= FaultFlag.RX_CORRUPT
        return []

    def receive(self, msg: Message) -> list[Message]:
        """Handle one decoded host message; return the replies to send."""
        if isinstance(msg, Command):
            self._command(msg)
            return []
        if isinstance(msg, Hello):
            self.handshake_ok = (msg.version == self.protocol_version and msg.schema_hash == self.schema_hash)
            out: list[Message] = [self.hello_ack(msg.seq)]
            if self.lockstep and self.last_sample is not None:
                out.append(self.last_sample)
            return out
        if isinstance(msg, Arm):
            if not self.handshake_ok:
                return [self._status(msg, StatusCode.NO_HANDSHAKE)]
            if self.state == DeviceState.SAFE:
                return [self._status(msg, StatusCode.BAD_STATE)]
            if self.state == DeviceState.DISARMED:
                self.state = DeviceState.ARMED
                self.applied_seq = NO_SEQ
                self._pending = None
                self._newest_seq = -1
                self._missed = 0
            return [self._status(msg, StatusCode.OK)]
        if isinstance(msg, Disarm):
            self._disarm()
            return [self._status(msg, StatusCode.OK)]
        return [self._status(msg, StatusCode.UNEXPECTED)]

    def _disarm(self) -> None:
        self.state = DeviceState.DISARMED
        self.active = np.zeros(6)
        self._pending = None
        self.latched = FaultFlag.NONE

    def refuse(self, req: Message, code: StatusCode) -> Status:
        """A STATUS refusing ``req`` with ``code`` (fault injection: a device that will not arm)."""
        return self._status(req, code)

    def host_disconnected(self) -> None:
        """The host closed the port (pty hang-up, TCP close; DTR drop on USB CDC): DISARM,
        and a new host must send a matching HELLO before it can arm."""
        self._disarm()
        self.handshake_ok = False

    def _command(self, c: Command) -> None:
        if self.state != DeviceState.ARMED:
            self.counters["commands_ignored"] += 1
            return
        if max(c.duties) > DUTY_FULL_SCALE or c.seq > self.k or c.seq < self._newest_seq:
            self.counters["commands_rejected"] += 1
            self._transient |= FaultFlag.BAD_COMMAND
            return
        self._pending = (c.seq, np.asarray(c.duties, dtype=float) / DUTY_FULL_SCALE)
        self._newest_seq = c.seq
        self.counters["commands_ok"] += 1

    @property
    def pending_seq(self) -> int | None:
        """Seq of the COMMAND waiting for the next tick (None if none)."""
        return None if self._pending is None else self._pending[0]

    # -- the clock ---------------------------------------------------------------------------------
    def flag_overrun(self) -> None:
        """The transport started this tick late (reported in the next SAMPLE)."""
        self._transient |= FaultFlag.OVERRUN

    def tick(self) -> list[Message]:
        """Start the next tick: latch the newest command, run the watchdog, sample.

        Returns
        -------
        list
            ``[Sample]``, or ``[Fault, Sample]`` on the tick the watchdog trips.
        """
        self.k += 1
        self.counters["ticks"] += 1
        out: list[Message] = []
        if self.state == DeviceState.ARMED:
            if self._pending is not None:
                self.applied_seq, self.active = self._pending
                self._pending = None
                self._missed = 0
            else:
                self._missed += 1
                if self._missed >= self.watchdog_ticks:
                    self.state = DeviceState.SAFE
                    self.active = np.zeros(6)
                    self.latched |= FaultFlag.WATCHDOG
                    self.counters["watchdog_trips"] += 1
                    out.append(Fault(seq=self.k, faults=int(self.latched), state=int(self.state),
                                     cause=FaultFlag.WATCHDOG.bit_length() - 1))
        if self.state != DeviceState.ARMED:
            self.applied_seq = NO_SEQ          # vented: no command drives the valves
        rod, pr, f = self.plant.measure()
        pot, prc, fc, sat = self.adc.to_counts(rod, pr, f)
        flags = self.latched | self._transient | (FaultFlag.SATURATED if sat else FaultFlag.NONE)
        self._transient = FaultFlag.NONE
        s = Sample(seq=self.k, t_us=(self.k * self.period_us) & 0xFFFFFFFF, pot=pot, pressure=prc, force=fc,
                   faults=int(flags), applied_seq=int(self.applied_seq), state=int(self.state))
        self.last_sample = s
        out.append(s)
        return out

    def advance(self) -> None:
        """Integrate the plant over the period started by the last :meth:`tick`."""
        self.plant.step(self.active)
