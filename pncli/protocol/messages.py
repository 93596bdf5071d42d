"""Message layouts of the rig protocol, the schema text and its hash.

Every payload is ``type (u8) | seq (u32) | body``, little-endian, with a fixed body per
type.  The layouts below are the single source of truth: the codec packs and unpacks
them, :data:`SCHEMA_TEXT` is generated from them, and :data:`SCHEMA_HASH` is the
CRC-32 of that text, so changing any field (name, type, count, order) or any type code
changes the hash that host and device compare in the handshake (docs/protocol.md).
"""

from __future__ import annotations

import dataclasses
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import ClassVar

from pncli.protocol.crc import crc32

__all__ = [
    "PROTOCOL_VERSION", "SCHEMA_TEXT", "SCHEMA_HASH", "DUTY_FULL_SCALE", "NO_SEQ",
    "MsgType", "DeviceState", "FaultFlag", "StatusCode", "HelloAckFlag", "Field", "Message",
    "Hello", "HelloAck", "Arm", "Disarm", "Command", "Sample", "Status", "Fault",
    "MESSAGE_TYPES", "schema_text", "schema_hash",
]

#: Protocol version spoken by this host (HELLO / HELLO_ACK carry it first, in every version).
PROTOCOL_VERSION = 1
#: A duty of 1.0 on the wire (COMMAND duties are u16 in units of 1/10000).
DUTY_FULL_SCALE = 10000
#: ``applied_seq`` value meaning "no command applied yet".
NO_SEQ = 0xFFFFFFFF


class MsgType(IntEnum):
    """Type byte of a payload (bit 7 set: device -> host)."""

    HELLO = 0x01
    ARM = 0x02
    DISARM = 0x03
    COMMAND = 0x04
    HELLO_ACK = 0x81
    SAMPLE = 0x82
    STATUS = 0x83
    FAULT = 0x84


class DeviceState(IntEnum):
    """Device state machine (docs/protocol.md, "State machine")."""

    DISARMED = 0
    ARMED = 1
    SAFE = 2


class FaultFlag(IntFlag):
    """Bits of the ``faults`` field of SAMPLE, STATUS and FAULT."""

    NONE = 0
    WATCHDOG = 0x0001        # latched: no valid COMMAND for watchdog_ticks ticks
    RX_CORRUPT = 0x0002      # a corrupt frame was received since the previous SAMPLE
    BAD_COMMAND = 0x0004     # a COMMAND was rejected since the previous SAMPLE
    SATURATED = 0x0008       # a channel of this SAMPLE is clamped at its ADC limit
    OVERRUN = 0x0010         # the device started this tick late (missed its own timer)


class StatusCode(IntEnum):
    """Result code of a STATUS reply."""

    OK = 0
    BAD_STATE = 1            # ARM while SAFE: DISARM first
    NO_HANDSHAKE = 2         # ARM before a matching HELLO since boot
    UNEXPECTED = 3           # a device->host message type was sent to the device


class HelloAckFlag(IntFlag):
    """Bits of the ``flags`` field of HELLO_ACK."""

    NONE = 0
    LOCKSTEP = 0x01          # emulator only: one tick per COMMAND, no wall clock


_KINDS = {"u8": "B", "u16": "H", "u32": "I", "i32": "i", "f32": "f"}


@dataclass(frozen=True)
class Field:
    """One body field: ``name``, wire ``kind`` (u8, u16, u32, i32, f32) and ``count``."""

    name: str
    kind: str
    count: int = 1
    doc: str = ""

    @property
    def size(self) -> int:
        return struct.calcsize("<" + _KINDS[self.kind]) * self.count

    def describe(self) -> str:
        return f"{self.name}:{self.kind}" + (f"[{self.count}]" if self.count > 1 else "")


class Message:
    """Base of every message: a frozen dataclass with ``seq`` and the body fields."""

    TYPE: ClassVar[MsgType]
    DIRECTION: ClassVar[str]
    LAYOUT: ClassVar[tuple[Field, ...]]
    STRUCT: ClassVar[struct.Struct]
    seq: int


def _register(cls):
    """Check a message class against its layout and compile its struct."""
    names = [f.name for f in dataclasses.fields(cls)]
    want = ["seq"] + [f.name for f in cls.LAYOUT]
    if names != want:  # pragma: no cover - programming error
        raise TypeError(f"{cls.__name__}: fields {names} do not match layout {want}")
    fmt = "<BI" + "".join(f"{f.count}{_KINDS[f.kind]}" if f.count > 1 else _KINDS[f.kind]
                          for f in cls.LAYOUT)
    cls.STRUCT = struct.Struct(fmt)
    MESSAGE_TYPES[int(cls.TYPE)] = cls
    return cls


#: Type byte -> message class.
MESSAGE_TYPES: dict[int, type] = {}


@_register
@dataclass(frozen=True)
class Hello(Message):
    """Host -> device: start of the handshake (``seq`` is echoed in HELLO_ACK)."""

    TYPE = MsgType.HELLO
    DIRECTION = "host->device"
    LAYOUT = (Field("version", "u16", doc="protocol version of the host"),
              Field("schema_hash", "u32", doc="SCHEMA_HASH of the host"))
    seq: int
    version: int
    schema_hash: int


@_register
@dataclass(frozen=True)
class HelloAck(Message):
    """Device -> host: answer to HELLO, describing the device (always sent, even on mismatch)."""

    TYPE = MsgType.HELLO_ACK
    DIRECTION = "device->host"
    LAYOUT = (
        Field("version", "u16", doc="protocol version of the device"),
        Field("schema_hash", "u32", doc="SCHEMA_HASH of the device firmware"),
        Field("period_us", "u32", doc="sample period, microseconds"),
        Field("watchdog_ticks", "u16", doc="ticks without a valid COMMAND before SAFE"),
        Field("flags", "u8", doc="HelloAckFlag bits"),
        Field("state", "u8", doc="DeviceState now"),
        Field("boot_id", "u32", doc="random number drawn at boot (changes on reboot)"),
        Field("n_pot", "u8", doc="potentiometer channels (6)"),
        Field("n_pressure", "u8", doc="pressure channels (6)"),
        Field("n_force", "u8", doc="force channels (1)"),
        Field("pot_full_scale", "u16", doc="largest pot count"),
        Field("pressure_full_scale", "u16", doc="largest pressure count"),
        Field("force_full_scale", "i32", doc="largest |force count|"),
        Field("pot_zero", "u16", doc="nominal pot count at 0 m"),
        Field("pot_lsb_m", "f32", doc="nominal pot gain, m per count"),
        Field("pressure_zero", "u16", doc="nominal pressure count at 0 Pa gauge"),
        Field("pressure_lsb_Pa", "f32", doc="nominal pressure gain, Pa per count"),
        Field("force_zero", "i32", doc="nominal force count at 0 N"),
        Field("force_lsb_N", "f32", doc="nominal force gain, N per count"),
    )
    seq: int
    version: int
    schema_hash: int
    period_us: int
    watchdog_ticks: int
    flags: int
    state: int
    boot_id: int
    n_pot: int
    n_pressure: int
    n_force: int
    pot_full_scale: int
    pressure_full_scale: int
    force_full_scale: int
    pot_zero: int
    pot_lsb_m: float
    pressure_zero: int
    pressure_lsb_Pa: float
    force_zero: int
    force_lsb_N: float


@_register
@dataclass(frozen=True)
class Arm(Message):
    """Host -> device: DISARMED -> ARMED (answered by STATUS)."""

    TYPE = MsgType.ARM
    DIRECTION = "host->device"
    LAYOUT = ()
    seq: int


@_register
@dataclass(frozen=True)
class Disarm(Message):
    """Host -> device: any state -> DISARMED, every valve vented, latched faults cleared."""

    TYPE = MsgType.DISARM
    DIRECTION = "host->device"
    LAYOUT = ()
    seq: int


@_register
@dataclass(frozen=True)
class Command(Message):
    """Host -> device: 6 duties (1/10000) answering SAMPLE ``seq``; applied from tick seq+1."""

    TYPE = MsgType.COMMAND
    DIRECTION = "host->device"
    LAYOUT = (Field("duties", "u16", 6, doc="duty of valves a..f, 0..10000 = 0..1"),)
    seq: int
    duties: tuple


@_register
@dataclass(frozen=True)
class Sample(Message):
    """Device -> host: the readings of tick ``seq`` (sent every tick)."""

    TYPE = MsgType.SAMPLE
    DIRECTION = "device->host"
    LAYOUT = (
        Field("t_us", "u32", doc="device time, microseconds (wraps at 2**32)"),
        Field("pot", "u16", 6, doc="potentiometer counts, links a..f"),
        Field("pressure", "u16", 6, doc="pressure counts, chambers a..f"),
        Field("force", "i32", doc="force-sensor counts"),
        Field("faults", "u16", doc="FaultFlag bits"),
        Field("applied_seq", "u32", doc="seq of the COMMAND applied this tick (0xFFFFFFFF: none)"),
        Field("state", "u8", doc="DeviceState"),
    )
    seq: int
    t_us: int
    pot: tuple
    pressure: tuple
    force: int
    faults: int
    applied_seq: int
    state: int


@_register
@dataclass(frozen=True)
class Status(Message):
    """Device -> host: answer to ARM / DISARM / an unexpected message (``seq`` echoed)."""

    TYPE = MsgType.STATUS
    DIRECTION = "device->host"
    LAYOUT = (
        Field("request_type", "u8", doc="type byte of the request answered"),
        Field("code", "u8", doc="StatusCode"),
        Field("state", "u8", doc="DeviceState after the request"),
        Field("faults", "u16", doc="FaultFlag bits (latched)"),
        Field("rx_corrupt", "u32", doc="corrupt frames received since boot"),
    )
    seq: int
    request_type: int
    code: int
    state: int
    faults: int
    rx_corrupt: int


@_register
@dataclass(frozen=True)
class Fault(Message):
    """Device -> host: sent once when the device enters SAFE (``seq`` = tick)."""

    TYPE = MsgType.FAULT
    DIRECTION = "device->host"
    LAYOUT = (
        Field("faults", "u16", doc="FaultFlag bits now latched"),
        Field("state", "u8", doc="DeviceState (SAFE)"),
        Field("cause", "u8", doc="FaultFlag bit number that caused the transition"),
    )
    seq: int
    faults: int
    state: int
    cause: int


def schema_text(types: dict[int, type] | None = None) -> str:
    """Canonical text of the framing and of every message layout (hashed by :func:`schema_hash`).

    Parameters
    ----------
    types : dict, optional
        Type byte -> message class (default: :data:`MESSAGE_TYPES`).
    """
    types = MESSAGE_TYPES if types is None else types
    lines = ["pncli-rig-protocol",
             "frame=0x00,cobs(payload,crc16-ccitt-false:u16),0x00",
             "payload=type:u8,seq:u32,body;little-endian"]
    for code in sorted(types):
        cls = types[code]
        body = ",".join(f.describe() for f in cls.LAYOUT)
        lines.append(f"{cls.TYPE.name}=0x{code:02X},{cls.DIRECTION}:{body}")
    return "\n".join(lines) + "\n"


def schema_hash(text: str | None = None) -> int:
    """CRC-32 of the schema text (ASCII)."""
    return crc32((schema_text() if text is None else text).encode("ascii"))


#: The canonical schema text of this host (reproduced in docs/protocol.md).
SCHEMA_TEXT = schema_text()
#: CRC-32 of :data:`SCHEMA_TEXT`; sent in HELLO and checked against HELLO_ACK.
SCHEMA_HASH = schema_hash(SCHEMA_TEXT)
