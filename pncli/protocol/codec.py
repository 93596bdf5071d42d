"""Frame codec of the rig protocol (pure: bytes in, messages out; no I/O).

A frame on the wire is ``0x00 | COBS(payload | crc16(payload) as u16 LE) | 0x00`` with
``payload = type (u8) | seq (u32 LE) | body`` (layouts in :mod:`.messages`).

:class:`StreamDecoder` takes the byte stream in arbitrary chunks and returns, for every
delimited frame, either the decoded message or a :class:`DecodeError` *value* (bad
COBS, bad CRC, bad length, unknown type, frame too long).  It never raises on input
bytes, whatever they are, and counts good and corrupt frames.
"""

from __future__ import annotations

import struct
from collections import Counter

from pncli.protocol.cobs import CobsError, cobs_decode, cobs_encode
from pncli.protocol.crc import crc16_ccitt_false
from pncli.protocol.messages import MESSAGE_TYPES, Message

__all__ = [
    "DELIMITER", "HEADER_SIZE", "CRC_SIZE", "MAX_FRAME_BYTES",
    "DecodeError", "BadCobs", "BadCrc", "BadLength", "FrameTooLong", "UnknownType",
    "EncodeError", "encode", "encode_payload", "decode_payload", "decode_frame",
    "StreamDecoder",
]

DELIMITER = b"\x00"
HEADER_SIZE = 5           # type u8 + seq u32
CRC_SIZE = 2
#: Longest COBS body accepted between two delimiters (the longest message is < 64 bytes).
MAX_FRAME_BYTES = 256

_CRC = struct.Struct("<H")


class EncodeError(ValueError):
    """A message field does not fit its wire type (e.g. a negative u16)."""


class DecodeError(Exception):
    """A frame that could not be decoded (returned by the decoder, never raised by it).

    Attributes
    ----------
    kind : str
        Short machine name: ``bad_cobs``, ``bad_crc``, ``bad_length``, ``too_long``,
        ``unknown_type``.
    detail : str
        One-line human description.
    raw : bytes
        The frame bytes between the delimiters (possibly cut to ``MAX_FRAME_BYTES``).
    """

    kind = "decode"

    def __init__(self, detail: str, raw: bytes = b""):
        super().__init__(detail)
        self.detail = detail
        self.raw = bytes(raw)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.detail!r})"

    def __eq__(self, other) -> bool:
        return type(self) is type(other) and self.detail == other.detail and self.raw == other.raw

    __hash__ = Exception.__hash__


class BadCobs(DecodeError):
    """The frame is not valid COBS."""

    kind = "bad_cobs"


class BadCrc(DecodeError):
    """The CRC-16 of the payload does not match."""

    kind = "bad_crc"


class BadLength(DecodeError):
    """The payload is shorter than a header, or its length does not match its type.

    ``msg_type`` is the type byte when there was one, ``payload`` the CRC-checked
    payload (lets the host read the version of a device speaking another layout).
    """

    kind = "bad_length"

    def __init__(self, detail: str, raw: bytes = b"", msg_type: int | None = None,
                 payload: bytes = b""):
        super().__init__(detail, raw)
        self.msg_type = msg_type
        self.payload = bytes(payload)


class FrameTooLong(BadLength):
    """More than ``MAX_FRAME_BYTES`` bytes without a delimiter (garbage or a lost 0x00)."""

    kind = "too_long"


class UnknownType(DecodeError):
    """The CRC is good but the type byte is not one of :class:`~.messages.MsgType`."""

    kind = "unknown_type"

    def __init__(self, detail: str, raw: bytes = b"", msg_type: int = -1):
        super().__init__(detail, raw)
        self.msg_type = msg_type


def _groups(cls):
    out, i = [], 1  # index 0 of the unpacked tuple is the type byte
    names = ["seq"] + [f.name for f in cls.LAYOUT]
    counts = [1] + [f.count for f in cls.LAYOUT]
    for name, n in zip(names, counts):
        out.append((name, i, n))
        i += n
    return out


_GROUPS = {code: _groups(cls) for code, cls in MESSAGE_TYPES.items()}


def encode_payload(msg: Message) -> bytes:
    """Pack a message into its payload ``type | seq | body`` (no CRC, no framing).

    Raises
    ------
    EncodeError
        If a field value does not fit its wire type.
    """
    cls = type(msg)
    flat = [int(cls.TYPE)]
    for name, _, n in _GROUPS[int(cls.TYPE)]:
        v = getattr(msg, name)
        if n == 1:
            flat.append(v)
        else:
            v = tuple(v)
            if len(v) != n:
                raise EncodeError(f"{cls.__name__}.{name}: expected {n} values, got {len(v)}")
            flat.extend(v)
    try:
        return cls.STRUCT.pack(*flat)
    except struct.error as e:
        raise EncodeError(f"{cls.__name__}: {e}") from None


def encode(msg: Message) -> bytes:
    """The complete frame of ``msg``: ``0x00 | COBS(payload | CRC16 LE) | 0x00``."""
    payload = encode_payload(msg)
    return DELIMITER + cobs_encode(payload + _CRC.pack(crc16_ccitt_false(payload))) + DELIMITER


def decode_payload(payload: bytes, raw: bytes = b"") -> Message | DecodeError:
    """Unpack a CRC-checked payload; a :class:`DecodeError` value if it is not a message."""
    if len(payload) < HEADER_SIZE:
        return BadLength(f"payload of {len(payload)} bytes is shorter than the 5-byte header", raw,
                         None, payload)
    code = payload[0]
    cls = MESSAGE_TYPES.get(code)
    if cls is None:
        return UnknownType(f"unknown message type 0x{code:02x}", raw, code)
    if len(payload) != cls.STRUCT.size:
        return BadLength(f"{cls.TYPE.name} payload of {len(payload)} bytes, expected {cls.STRUCT.size}",
                         raw, code, payload)
    flat = cls.STRUCT.unpack(payload)
    kw = {}
    for name, i, n in _GROUPS[code]:
        kw[name] = flat[i] if n == 1 else tuple(flat[i:i + n])
    return cls(**kw)


def decode_frame(body: bytes) -> Message | DecodeError:
    """Decode the bytes between two delimiters; never raises.

    Parameters
    ----------
    body : bytes-like
        The COBS-encoded frame without its 0x00 delimiters.

    Returns
    -------
    Message or DecodeError
    """
    body = bytes(body)
    if len(body) > MAX_FRAME_BYTES:
        return FrameTooLong(f"frame of {len(body)} bytes exceeds {MAX_FRAME_BYTES}", body[:MAX_FRAME_BYTES])
    try:
        data = cobs_decode(body)
    except CobsError as e:
        return BadCobs(f"bad COBS: {e}", body)
    if len(data) < HEADER_SIZE + CRC_SIZE:
        return BadLength(f"frame of {len(data)} decoded bytes is shorter than header + CRC", body)
    payload, (crc,) = data[:-CRC_SIZE], _CRC.unpack(data[-CRC_SIZE:])
    want = crc16_ccitt_false(payload)
    if crc != want:
        return BadCrc(f"CRC 0x{crc:04x} != computed 0x{want:04x}", body)
    return decode_payload(payload, body)


class StreamDecoder:
    """Incremental decoder of a byte stream into messages and :class:`DecodeError` values.

    Bytes before the first delimiter are skipped silently (the host usually opens the
    port in the middle of a frame); empty frames (two delimiters in a row) are ignored.

    Parameters
    ----------
    max_frame : int
        Longest frame body accepted; longer runs are reported once as
        :class:`FrameTooLong` when their delimiter arrives.
    synced : bool
        Treat the first bytes as the start of a frame (no skipping before the first
        delimiter).

    Attributes
    ----------
    frames_ok, frames_corrupt : int
        Frames decoded / rejected.
    errors : collections.Counter
        Rejected frames by :attr:`DecodeError.kind`.
    bytes_skipped : int
        Bytes dropped before the first delimiter.
    """

    def __init__(self, max_frame: int = MAX_FRAME_BYTES, synced: bool = False):
        self.max_frame = int(max_frame)
        self._start_synced = bool(synced)
        self.reset()

    def reset(self) -> None:
        """Forget any partial frame and every counter; wait for a delimiter again."""
        self._buf = bytearray()
        self._overflow = 0
        self._synced = self._start_synced
        self.frames_ok = 0
        self.frames_corrupt = 0
        self.bytes_skipped = 0
        self.errors: Counter = Counter()

    def feed(self, data: bytes) -> list:
        """Consume a chunk; return the messages and errors of the frames it completes."""
        out: list = []
        parts = bytes(data).split(DELIMITER)
        last = len(parts) - 1
        for i, part in enumerate(parts):
            if not self._synced:
                if i == last:
                    self.bytes_skipped += len(part)
                    break
                self.bytes_skipped += len(part)
                self._synced = True
                continue
            if self._overflow:
                self._overflow += len(part)
            elif len(self._buf) + len(part) > self.max_frame:
                self._overflow = len(self._buf) + len(part)
                self._buf.clear()
            else:
                self._buf += part
            if i == last:
                break
            # a delimiter follows `part`: the frame is complete
            if self._overflow:
                item = FrameTooLong(f"{self._overflow} bytes without a delimiter (limit {self.max_frame})")
                self._overflow = 0
            elif self._buf:
                item = decode_frame(self._buf)
                self._buf.clear()
            else:
                continue
            if isinstance(item, DecodeError):
                self.frames_corrupt += 1
                self.errors[item.kind] += 1
            else:
                self.frames_ok += 1
            out.append(item)
        return out

    def stats(self) -> dict:
        """Counters as a plain dict."""
        return {"frames_ok": self.frames_ok, "frames_corrupt": self.frames_corrupt,
                "bytes_skipped": self.bytes_skipped, "errors": dict(self.errors)}
