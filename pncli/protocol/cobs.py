"""Consistent Overhead Byte Stuffing (COBS): removes every 0x00 from a byte string.

Encoding splits the data at its zero bytes; each block is written as one *code* byte
(block length + 1, at most 0xFF) followed by the block's non-zero bytes.  A code of
0xFF means "254 data bytes, no zero after them".  The encoded string never contains
0x00, so 0x00 can delimit frames; the overhead is one byte per 254 bytes, plus one.
"""

from __future__ import annotations

__all__ = ["cobs_encode", "cobs_decode", "CobsError"]


class CobsError(ValueError):
    """The input is not a valid COBS encoding (a zero byte, or a code past the end)."""


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (the result contains no 0x00 byte).

    Parameters
    ----------
    data : bytes-like
        Any bytes, zeros included.

    Returns
    -------
    bytes
        The encoding, ``len(data) + 1 + len(data) // 254`` bytes at most.
    """
    out = bytearray()
    block = bytearray()
    for b in bytes(data):
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(0xFF)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(enc: bytes) -> bytes:
    """Decode a COBS string (without the 0x00 delimiters).

    Raises
    ------
    CobsError
        If ``enc`` contains a zero byte or a code byte points past its end.
    """
    enc = bytes(enc)
    n = len(enc)
    out = bytearray()
    i = 0
    while i < n:
        code = enc[i]
        if code == 0:
            raise CobsError(f"zero byte at offset {i}")
        end = i + code
        if end > n:
            raise CobsError(f"code 0x{code:02x} at offset {i} runs past the end ({n} bytes)")
        block = enc[i + 1:end]
        if 0 in block:
            raise CobsError(f"zero byte inside block at offset {i}")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)
