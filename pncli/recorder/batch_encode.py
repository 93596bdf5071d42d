"""The batch encoder of :mod:`pncli.recorder.batch`: each topic's *program* and the compiled
kernel that runs the programs over the rows of a batch.

A program is a list of operations ``(op, a, b)`` (constant bytes, doubles from a column of
the float buffer, scalars, varints, the ``/tf`` quaternion, the MCAP message record's
header, ``log_time``, ``sequence``); :func:`_encode_py` runs them over every row and writes
the MCAP message records of the batch in tick order, the messages logged between the ticks
(already framed) copied in among them.  It is compiled by numba at the first
batch (:func:`kernel`), so that importing the recorder does not import numba.
"""

from __future__ import annotations

import numpy as np

from pncli.recorder.wire import _prefix, _string

__all__ = ["Program", "flat_program", "pose_program", "kernel", "record_bytes", "CONST", "FCOL", "FCOL_PLUS",
           "FCOLS", "SF64", "QUAT", "NS", "RECLEN", "SEQ"]

# program operations: (op, a, b)
CONST, FCOL, FCOL_PLUS, SF64, _SBOOL, _SVARINT, NS, SEQ, RECLEN, _STAMP, _STAMP_LEN, _STAMP_END, QUAT, FCOLS = range(14)


class Program:
    """A message's encoding as operations of :func:`_encode_py` (constants in a shared pool)."""

    def __init__(self, pool: bytearray, plus: list):
        self.ops: list = []
        self.pool, self.plus = pool, plus

    def const(self, data: bytes) -> None:
        if data:
            self.ops.append((CONST, len(self.pool), len(data)))
            self.pool += data

    def op(self, code: int, a: int = 0, b: int = 0) -> None:
        self.ops.append((code, a, b))

    def header(self, topic_index: int) -> None:
        """The MCAP message record's header (opcode, length, channel, sequence, log and publish time)."""
        self.const(b"\x05")
        self.op(RECLEN)
        self.op(CONST, -1, topic_index)   # the channel id (2 bytes), filled per batch
        self.op(SEQ, topic_index)
        self.op(NS)
        self.op(NS)


def flat_program(prog: Program, codec, names, fcol: int, scol: dict, topic_index: int) -> None:
    prog.header(topic_index)
    for key, name, double in codec._fixed:
        prog.const(bytes((key,)))
        if name == "t_s":
            prog.op(SF64, 0)
        elif name in scol:
            prog.op(SF64 if double else _SBOOL, scol[name])
        else:
            prog.const(bytes(8) if double else b"\x00")
    for key, name, _fn, _end in codec._varints:
        prog.const(bytes((key,)))
        if name in scol:
            prog.op(_SVARINT, scol[name])
        else:
            prog.const(b"\x00")
    given = set(names)
    c = fcol
    order = [n for n in names]
    cols = {}
    for n in order:
        for _, an, length in codec._arrays:
            if an == n:
                cols[n] = c
                c += length
    for key, name, length in codec._arrays:
        if name not in given:
            continue   # not given: its default, an empty packed field (nothing written)
        prog.const(_prefix(key, length))
        prog.op(FCOLS, cols[name], length)


def pose_program(prog: Program, codec, fcol: int, topic_index: int) -> None:
    prog.header(topic_index)
    prog.const(b"\x0a")
    prog.op(_STAMP_LEN)
    prog.op(_STAMP, 0x08, 0)   # seconds, omitted when 0
    prog.op(_STAMP, 0x10, 1)   # nanoseconds, omitted when 0
    prog.op(_STAMP_END)
    prog.const(_string(0x12, codec.parent) + _string(0x1A, codec.child))
    prog.const(bytes((0x22, 27)))
    prog.const(b"\x09")
    prog.op(FCOL, fcol)
    prog.const(b"\x11")
    prog.op(FCOL, fcol + 1)
    prog.const(b"\x19")
    prog.plus.append(codec.centre_height_m)
    prog.op(FCOL_PLUS, fcol + 2, len(prog.plus) - 1)
    prog.const(bytes((0x2A, 36)))
    for j, key in enumerate((0x09, 0x11, 0x19, 0x21)):
        prog.const(bytes((key,)))
        prog.op(QUAT, fcol + 3, j)


def record_bytes(ops) -> int:
    """The most bytes a program's operations ``(op, a, b)`` write (a record's bound)."""
    return sum(b if op == CONST and a >= 0 else 2 if op == CONST else 8 * b if op == FCOLS else 8 if op in (
        FCOL, FCOL_PLUS, SF64, QUAT, NS, RECLEN) else 4 if op == SEQ else 11 for op, a, b in ops)


def _put_uint(out, pos, v, nbytes):
    for j in range(nbytes):
        out[pos + j] = (v >> np.uint64(8 * j)) & np.uint64(0xFF)
    return pos + nbytes


def _put_varint(out, pos, v):
    while v >= np.uint64(0x80):
        out[pos] = (v & np.uint64(0x7F)) | np.uint64(0x80)
        v = v >> np.uint64(7)
        pos += 1
    out[pos] = v
    return pos + 1


def _copy_extra(e, ex_buf, ex_start, ex_cid, ex_ns, out, pos, r, rec_cid, rec_ns, rec_off):
    """Extra record ``e`` (framed, ``ex_buf[ex_start[e]:ex_start[e + 1]]``) into ``out`` at ``pos``, as the
    ``r``-th record of the batch; returns the position after it."""
    a = ex_start[e]
    b = ex_start[e + 1]
    for j in range(b - a):
        out[pos + j] = ex_buf[a + j]
    rec_cid[r] = ex_cid[e]
    rec_ns[r] = ex_ns[e]
    rec_off[r] = pos
    return pos + b - a


def _encode_py(F, S, origin, ops, starts, pool, plus, present, seq0, cids, ex_row, ex_buf, ex_start, ex_cid, ex_ns,
               out, rec_cid, rec_ns, rec_off):
    """Run each present topic's program over every row of the batch into ``out``, with the extra
    records among them.

    ``F`` (n, w) the arrays, ``S`` (n, s) the time then the scalars, ``ops`` the programs
    (rows ``starts[t]:starts[t + 1]`` for topic t), ``out`` the output bytes.  Extra record
    ``e`` (already framed: ``ex_buf[ex_start[e]:ex_start[e + 1]]``, channel ``ex_cid[e]``, log
    time ``ex_ns[e]``) goes before row ``ex_row[e]`` (``n``: after the last; ``ex_row``
    nondecreasing).  Fills, per record in the order written, its channel, log time and
    offset (``rec_*``); returns ``(bytes written, records written)``.
    """
    n = F.shape[0]
    T = present.shape[0]
    n_ex = ex_row.shape[0]
    pos = 0
    r = 0
    e = 0
    f64 = np.empty(1, np.float64)
    f64b = f64.view(np.uint8)
    Fb = F.view(np.uint8)   # the rows' doubles as their little-endian bytes
    for i in range(n):
        while e < n_ex and ex_row[e] <= i:
            pos = _copy_extra(e, ex_buf, ex_start, ex_cid, ex_ns, out, pos, r, rec_cid, rec_ns, rec_off)
            e += 1
            r += 1
        t = S[i, 0]
        ns = np.int64(origin) + np.int64(np.rint(t * 1e9))
        for k in range(T):
            if not present[k]:
                continue
            start = pos
            reclen_at = -1
            stamp_at = -1
            for q in range(starts[k], starts[k + 1]):
                op = ops[q, 0]
                a = ops[q, 1]
                b = ops[q, 2]
                if op == 0:      # constant bytes (a = -1: the channel id)
                    if a < 0:
                        c = cids[b]
                        out[pos] = c & 0xFF
                        out[pos + 1] = (c >> 8) & 0xFF
                        pos += 2
                    else:
                        for j in range(b):
                            out[pos + j] = pool[a + j]
                        pos += b
                elif op == 1 or op == 2 or op == 3 or op == 12:
                    if op == 1:
                        x = F[i, a]
                    elif op == 2:
                        x = F[i, a] + plus[b]
                    elif op == 3:
                        x = S[i, a]
                    else:        # the quaternion of Rz(yaw) Ry(pitch) Rx(roll), component b
                        hr = F[i, a] * 0.5
                        hp = F[i, a + 1] * 0.5
                        hy = F[i, a + 2] * 0.5
                        cr = np.cos(hr)
                        sr = np.sin(hr)
                        cp = np.cos(hp)
                        sp = np.sin(hp)
                        cy = np.cos(hy)
                        sy = np.sin(hy)
                        if not (np.isfinite(F[i, a]) and np.isfinite(F[i, a + 1]) and np.isfinite(F[i, a + 2])):
                            x = np.nan
                        elif b == 0:
                            x = sr * cp * cy - cr * sp * sy
                        elif b == 1:
                            x = cr * sp * cy + sr * cp * sy
                        elif b == 2:
                            x = cr * cp * sy - sr * sp * cy
                        else:
                            x = cr * cp * cy + sr * sp * sy
                    f64[0] = x
                    for j in range(8):
                        out[pos + j] = f64b[j]
                    pos += 8
                elif op == 13:   # b doubles from columns a, a + 1, ... (a packed repeated field's values)
                    src = Fb[i, 8 * a:8 * (a + b)]
                    for j in range(8 * b):
                        out[pos + j] = src[j]
                    pos += 8 * b
                elif op == 4:    # bool
                    out[pos] = 1 if S[i, a] != 0.0 else 0
                    pos += 1
                elif op == 5:    # varint of an integer (two's complement)
                    pos = _put_varint(out, pos, np.uint64(np.int64(S[i, a])))
                elif op == 6:    # log time, u64
                    pos = _put_uint(out, pos, np.uint64(ns), 8)
                elif op == 7:    # sequence, u32
                    pos = _put_uint(out, pos, np.uint64((seq0[a] + i + 1) & 0xFFFFFFFF), 4)
                elif op == 8:    # the record's length, u64, filled at the end
                    reclen_at = pos
                    pos += 8
                elif op == 9:    # a time stamp field (a = key; b = 0 seconds, 1 nanoseconds), omitted when 0
                    v = ns // 1000000000 if b == 0 else ns % 1000000000
                    if v != 0:
                        out[pos] = a
                        pos = _put_varint(out, pos + 1, np.uint64(v))
                elif op == 10:   # the time stamp's length, one byte, filled at op 11
                    stamp_at = pos
                    pos += 1
                elif op == 11:
                    out[stamp_at] = pos - stamp_at - 1
            if reclen_at >= 0:
                _put_uint(out, reclen_at, np.uint64(pos - start - 9), 8)
            rec_cid[r] = cids[k]
            rec_ns[r] = ns
            rec_off[r] = start
            r += 1
    while e < n_ex:
        pos = _copy_extra(e, ex_buf, ex_start, ex_cid, ex_ns, out, pos, r, rec_cid, rec_ns, rec_off)
        e += 1
        r += 1
    return pos, r



_KERNEL: list = []


def kernel():
    """:func:`_encode_py` compiled (numba, cached on disk), at the first batch: importing the
    recorder does not import numba (``pncli info``, ``pncli logs`` stay quick)."""
    if not _KERNEL:
        import numba
        g = globals()
        for name in ("_put_uint", "_put_varint", "_copy_extra"):
            g[name] = numba.njit(cache=True, nogil=True)(g[name])
        _KERNEL.append(numba.njit(cache=True, nogil=True)(_encode_py))
    return _KERNEL[0]


