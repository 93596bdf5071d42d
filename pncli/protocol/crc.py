"""Checksums of the wire protocol: CRC-16/CCITT-FALSE per frame, CRC-32 for the schema hash.

CRC-16/CCITT-FALSE: width 16, polynomial 0x1021, initial value 0xFFFF, input and output
not reflected, final XOR 0x0000; check value ``crc16(b"123456789") == 0x29B1``.
It is computed by :func:`binascii.crc_hqx` (the same polynomial, not reflected) started
at 0xFFFF.  :func:`crc16_ccitt_false_reference` is the bitwise definition a firmware
author can port line by line.

CRC-32 (ISO-HDLC, the zlib/Ethernet CRC): polynomial 0x04C11DB7 reflected, initial
0xFFFFFFFF, final XOR 0xFFFFFFFF; check value ``crc32(b"123456789") == 0xCBF43926``.
"""

from __future__ import annotations

import binascii
import zlib

__all__ = ["crc16_ccitt_false", "crc16_ccitt_false_reference", "crc32"]


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (fast, C implementation).

    Parameters
    ----------
    data : bytes-like
        The bytes to check.

    Returns
    -------
    int
        The 16-bit CRC, 0..0xFFFF.
    """
    return binascii.crc_hqx(data, 0xFFFF)


def crc16_ccitt_false_reference(data: bytes) -> int:
    """CRC-16/CCITT-FALSE, bit by bit (the definition; slow, for tests and porting)."""
    crc = 0xFFFF
    for byte in bytes(data):
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def crc32(data: bytes) -> int:
    """CRC-32 (ISO-HDLC / zlib) of ``data`` as an unsigned 32-bit integer."""
    return zlib.crc32(data) & 0xFFFFFFFF
