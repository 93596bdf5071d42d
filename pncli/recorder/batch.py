"""Batched recording of the per-tick messages: one copy per tick, one compiled call per batch.

The tick writer of :mod:`pncli.recorder.wire` encodes every message of a tick in Python
(a type check and a ``tobytes`` per array, a ``struct`` call per message) and hands each
to the MCAP writer (7 calls a tick).  :class:`TickBatch` instead copies a tick's arrays
into one row of a preallocated float64 buffer (one ``numpy.concatenate``) and its
scalars into a list, and every :data:`BATCH_TICKS` ticks (or at ``flush``/``finish``)
encodes the whole batch with one call of a small numba kernel (:func:`_encode_py`, compiled by :func:`_kernel`), which
runs each topic's *program* (constant bytes, doubles, varints, the ``/tf`` quaternion,
the MCAP message record's header) over every row: the MCAP message records of the
batch, in tick order, ready to be added to a chunk (:mod:`pncli.recorder.mcapfile`).
The protobuf bytes are exactly those of :mod:`pncli.recorder.wire` (the same field
order, minimal varints; ``tests/test_recorder.py`` compares them).  The messages logged
between ticks (``/estimate``, ``/legs``, events) follow the tick they came after.

A tick whose values are not of the usual kinds (an array that is not a 1-D float64
numpy array of its declared length, a scalar that is not a plain number, an integer
beyond 2**53, a topic present in one tick and absent in the next) ends the batch and is
written by the per-message encoder, which checks and converts it and names the topic
of a bad value, so that what is recorded does not depend on the path.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BATCH_TICKS", "TickBatch", "batch_parts", "batch_writer"]

#: Ticks buffered before they are encoded and written (1.28 s at 100 Hz; a record's
#: chunk holds some 250 ticks).
BATCH_TICKS = 128

_F8 = np.dtype("<f8")
_FLOATS = frozenset((float, np.float64))
_INTS = frozenset((int, np.int64, np.int32, np.uint32, np.int16, np.uint8, np.uint16))
_BOOLS = frozenset((bool, np.bool_))

# program operations: (op, a, b)
_CONST, _FCOL, _FCOL_PLUS, _SF64, _SBOOL, _SVARINT, _NS, _SEQ, _RECLEN, _STAMP, _STAMP_LEN, _STAMP_END, _QUAT = range(13)


class _Program:
    """A message's encoding as operations of :func:`_encode_py` (constants in a shared pool)."""

    def __init__(self, pool: bytearray, plus: list):
        self.ops: list = []
        self.pool, self.plus = pool, plus

    def const(self, data: bytes) -> None:
        if data:
            self.ops.append((_CONST, len(self.pool), len(data)))
            self.pool += data

    def op(self, code: int, a: int = 0, b: int = 0) -> None:
        self.ops.append((code, a, b))

    def header(self, topic_index: int) -> None:
        """The MCAP message record's header (opcode, length, channel, sequence, log and publish time)."""
        self.const(b"\x05")
        self.op(_RECLEN)
        self.op(_CONST, -1, topic_index)   # the channel id (2 bytes), filled per batch
        self.op(_SEQ, topic_index)
        self.op(_NS)
        self.op(_NS)


def _flat_program(prog: _Program, codec, names, fcol: int, scol: dict, topic_index: int) -> None:
    from pncli.recorder.wire import _prefix
    prog.header(topic_index)
    for key, name, double in codec._fixed:
        prog.const(bytes((key,)))
        if name == "t_s":
            prog.op(_SF64, 0)
        elif name in scol:
            prog.op(_SF64 if double else _SBOOL, scol[name])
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
        for j in range(length):
            prog.op(_FCOL, cols[name] + j)


def _pose_program(prog: _Program, codec, fcol: int, topic_index: int) -> None:
    from pncli.recorder.wire import _string
    prog.header(topic_index)
    prog.const(b"\x0a")
    prog.op(_STAMP_LEN)
    prog.op(_STAMP, 0x08, 0)   # seconds, omitted when 0
    prog.op(_STAMP, 0x10, 1)   # nanoseconds, omitted when 0
    prog.op(_STAMP_END)
    prog.const(_string(0x12, codec.parent) + _string(0x1A, codec.child))
    prog.const(bytes((0x22, 27)))
    prog.const(b"\x09")
    prog.op(_FCOL, fcol)
    prog.const(b"\x11")
    prog.op(_FCOL, fcol + 1)
    prog.const(b"\x19")
    prog.plus.append(codec.centre_height_m)
    prog.op(_FCOL_PLUS, fcol + 2, len(prog.plus) - 1)
    prog.const(bytes((0x2A, 36)))
    for j, key in enumerate((0x09, 0x11, 0x19, 0x21)):
        prog.const(bytes((key,)))
        prog.op(_QUAT, fcol + 3, j)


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


def _encode_py(F, S, origin, ops, starts, pool, plus, present, seq0, cids, out, offsets, sizes):
    """Run each present topic's program over every row of the batch into ``out``.

    ``F`` (n, w) the arrays, ``S`` (n, s) the time then the scalars, ``ops`` the programs
    (rows ``starts[t]:starts[t + 1]`` for topic t), ``out`` the output bytes; fills
    ``offsets`` and ``sizes`` (n, topics) of each record; returns the bytes written.
    """
    n = F.shape[0]
    T = present.shape[0]
    pos = 0
    f64 = np.empty(1, np.float64)
    f64b = f64.view(np.uint8)
    for i in range(n):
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
            offsets[i, k] = start
            sizes[i, k] = pos - start
    return pos



_KERNEL: list = []


def _kernel():
    """:func:`_encode_py` compiled (numba, cached on disk), at the first batch: importing the
    recorder does not import numba (``pncli info``, ``pncli logs`` stay quick)."""
    if not _KERNEL:
        import numba
        g = globals()
        for name in ("_put_uint", "_put_varint"):
            g[name] = numba.njit(cache=True, nogil=True)(g[name])
        _KERNEL.append(numba.njit(cache=True, nogil=True)(_encode_py))
    return _KERNEL[0]


def batch_parts(parts):
    """The batch encoders of a tick writer's ``parts`` (see :func:`pncli.recorder.wire.tick_writer`),
    or None when one of them cannot be batched (a string field, an array without a length)."""
    from pncli.recorder.wire import FlatCodec, PoseCodec
    out = []
    for topic, codec, names, _slot, _open in parts:
        if isinstance(codec, PoseCodec):
            if tuple(names) != ("h",):
                return None
            out.append(_Part(topic, codec, names, pose=True))
        elif isinstance(codec, FlatCodec):
            if codec._strings or any(length is None for _, _, length in codec._arrays):
                return None
            out.append(_Part(topic, codec, names))
        else:
            return None
    return out


class _Part:
    """One topic of a tick writer: which of its values are arrays, which scalars."""

    def __init__(self, topic, codec, names, pose=False):
        self.topic, self.codec, self.names, self.pose = topic, codec, tuple(names), pose
        if pose:
            self.array_names, self.array_lengths, self.scalar_names, self.kinds = ["h"], [6], [], []
        else:
            lengths = {n: length for _, n, length in codec._arrays}
            self.array_names = [n for n in self.names if n in lengths]
            self.array_lengths = [lengths[n] for n in self.array_names]
            self.scalar_names = [n for n in self.names if n not in lengths]
            kinds = {n: ("double" if double else "bool") for _, n, double in codec._fixed}
            kinds.update({n: ("int64" if fn == "_int64" else "uint32") for _, n, fn, _ in codec._varints})
            self.kinds = [kinds[n] for n in self.scalar_names]
        self.width = sum(self.array_lengths)


class TickBatch:
    """The ticks of one tick writer not yet written, and the messages logged between them.

    Parameters
    ----------
    parts : list
        The tick writer's parts (topic, codec, names, slot, open_channel).
    encoders : list
        :func:`batch_parts` of them.
    capacity : int
        Ticks per batch.
    """

    def __init__(self, parts, encoders, capacity: int = BATCH_TICKS, origin_ns: int = 0):
        self.parts, self.encoders = parts, encoders
        self.capacity = int(capacity)
        self.origin_ns = int(origin_ns)
        self.F = np.empty((self.capacity, sum(e.width for e in encoders)), dtype=_F8)
        self.rows: list = []           # per tick: [t_s, scalars...]
        self.pattern = None            # which topics the batch's ticks hold
        self.extras: list = []         # (after tick index, topic, ns, data)
        self._programs: dict = {}      # pattern -> (ops, starts, pool, plus, max record bytes)

    def __len__(self) -> int:
        return len(self.rows)

    def _program(self, pattern):
        got = self._programs.get(pattern)
        if got is not None:
            return got
        pool, plus, ops, starts = bytearray(), [], [], [0]
        fcol, scol = 0, 1
        longest = 0
        for k, (present, enc) in enumerate(zip(pattern, self.encoders)):
            prog = _Program(pool, plus)
            if present:
                if enc.pose:
                    _pose_program(prog, enc.codec, fcol, k)
                else:
                    cols = {}
                    for name in enc.scalar_names:
                        cols[name] = scol
                        scol += 1
                    _flat_program(prog, enc.codec, enc.names, fcol, cols, k)
                fcol += enc.width
            ops += prog.ops
            starts.append(len(ops))
            longest += sum(b if op == _CONST and a >= 0 else 2 if op == _CONST else 8 if op in (
                _FCOL, _FCOL_PLUS, _SF64, _QUAT, _NS, _RECLEN) else 4 if op == _SEQ else 11 for op, a, b in prog.ops)
        got = (np.array(ops or [(0, 0, 0)], dtype=np.int64).reshape(-1, 3), np.array(starts, dtype=np.int64),
               np.frombuffer(bytes(pool) or b"\x00", dtype=np.uint8), np.array(plus or [0.0], dtype=np.float64),
               longest)
        self._programs[pattern] = got
        return got

    def take(self, channel):
        """The batch's messages, framed, in order: ``(body, channel ids, log times, offsets)``.

        ``channel(topic) -> (channel id, slot)``; each slot's count (the sequence number
        of its channel's last message) is advanced.  Empties the batch.
        """
        from pncli.recorder.mcapfile import frame_message
        rows, pattern, extras = self.rows, self.pattern, self.extras
        self.rows, self.extras, self.pattern = [], [], None
        n = len(rows)
        ex_recs = []
        for r, topic, ens, data in extras:
            cid, slot = channel(topic)
            slot[0] += 1
            ex_recs.append((r, cid, ens, frame_message(cid, slot[0], ens, data)))
        if not n:
            body = b"".join(x[3] for x in ex_recs)
            sizes = np.array([len(x[3]) for x in ex_recs], dtype=np.int64)
            offs = (np.cumsum(sizes) - sizes) if len(sizes) else sizes
            return (body, np.array([x[1] for x in ex_recs], dtype=np.int64),
                    np.array([x[2] for x in ex_recs], dtype=np.int64), offs)
        ops, starts, pool, plus, longest = self._program(pattern)
        S = np.array(rows, dtype=np.float64)
        T = len(self.encoders)
        present = np.array(pattern, dtype=np.bool_)
        seq0 = np.zeros(T, dtype=np.int64)
        cids = np.zeros(T, dtype=np.int64)
        for k, part in enumerate(self.parts):
            if pattern[k]:
                cid, slot = channel(part[0])
                cids[k], seq0[k] = cid, slot[0]
                slot[0] += n
        out = np.empty(n * longest + 16, dtype=np.uint8)
        offsets = np.zeros((n, T), dtype=np.int64)
        sizes = np.zeros((n, T), dtype=np.int64)
        end = _kernel()(self.F[:n], S, self.origin_ns, ops, starts, pool, plus, present, seq0, cids, out,
                      offsets, sizes)
        ticks = out[:end].tobytes()
        keep = present.nonzero()[0]
        starts_ = offsets[:, keep].ravel()
        size = sizes[:, keep]
        cid_all = np.broadcast_to(cids[keep], size.shape).ravel()
        ns = self.origin_ns + np.rint(S[:, 0] * 1e9).astype(np.int64)
        ns_all = np.repeat(ns, len(keep))
        if not ex_recs:
            return ticks, cid_all, ns_all, starts_
        row_end = np.cumsum(size.sum(axis=1))
        pieces, ex_cid, ex_ns, ex_off = [], [], [], []
        shift = np.zeros(n, dtype=np.int64)
        at_ticks, out_len = 0, 0
        for r, cid, ens, rec in ex_recs:
            cut = int(row_end[r - 1]) if r > 0 else 0
            if cut > at_ticks:
                pieces.append(ticks[at_ticks:cut])
                out_len += cut - at_ticks
                at_ticks = cut
            ex_cid.append(cid)
            ex_ns.append(ens)
            ex_off.append(out_len)
            pieces.append(rec)
            out_len += len(rec)
            if r < n:
                shift[r:] += len(rec)
        pieces.append(ticks[at_ticks:])
        offs = starts_ + np.repeat(shift, len(keep))
        return (b"".join(pieces), np.concatenate([cid_all, np.array(ex_cid, dtype=np.int64)]),
                np.concatenate([ns_all, np.array(ex_ns, dtype=np.int64)]),
                np.concatenate([offs, np.array(ex_off, dtype=np.int64)]))


_M53, _M32 = 1 << 53, 1 << 32


def batch_writer(parts, encoders, batch: TickBatch, origin_ns: int, switch, drain, slow, cap: list,
                 active: list):
    """Generate ``write(t_s, *values)`` (the interface of :func:`pncli.recorder.wire.tick_writer`)
    that buffers a tick in ``batch`` and calls ``drain()`` when it holds ``cap[0]`` ticks.

    ``switch()`` is called when ``active[0]`` is not ``batch`` (it writes the ticks of the
    batch that was active first, and makes ``batch`` the active one); a tick that is not
    of the usual kinds goes to ``slow(t_s, *values)`` (which writes the batch first, then
    the tick message by message, checking every value).  The code for a tick is
    generated once per pattern of the topics given (None or not): straight-line checks,
    one ``numpy.concatenate`` into the batch's next row, one list for the scalars.
    """
    from pncli.recorder.wire import T_MAX_S, _bad_time
    n = len(parts)
    ms = ", ".join(f"m{i}" for i in range(n))
    fast: dict = {}
    env = {"_T_MAX": T_MAX_S, "_bad_time": _bad_time, "_ACT": active, "_B": batch, "_switch": switch,
           "_drain": drain, "_slow": slow, "_ndarray": np.ndarray, "_FLOATS": _FLOATS, "_BOOLS": _BOOLS,
           "_INTS": _INTS, "_M53": _M53, "_M32": _M32, "_concat": np.concatenate, "_cap": cap, "_FAST": fast}

    def make(pattern):
        lines = [f"def fast(t_s, {ms}, _pat):", "    try:"]
        arrays, scalars, checks, width = [], [], [], 0
        for i, enc in enumerate(encoders):
            if not pattern[i]:
                continue
            names = parts[i][2]
            local = {nm: f"m{i}_{nm}" for nm in names}
            lines.append(f"        {''.join(local[nm] + ', ' for nm in names)}= m{i}" if names
                         else f"        () = m{i}")
            for nm, length in zip(enc.array_names, enc.array_lengths):
                x = local[nm]
                # a length each (numpy.concatenate checks the rest: 1-D, numbers)
                checks.append(f"len({x}) == {length}")
                arrays.append(x)
            for nm, kind in zip(enc.scalar_names, enc.kinds):
                x = local[nm]
                checks.append({"double": f"{x}.__class__ in _FLOATS", "bool": f"{x}.__class__ in _BOOLS",
                               "int64": f"{x}.__class__ in _INTS and -_M53 < {x} < _M53",
                               "uint32": f"{x}.__class__ in _INTS and 0 <= {x} < _M32"}[kind])
                scalars.append(x)
            width += enc.width
        lines += [f"        _usual = {' and '.join(checks) or 'True'}",
                  "    except (TypeError, ValueError):",
                  f"        return _slow(t_s, {ms})",
                  "    if not _usual:",
                  f"        return _slow(t_s, {ms})",
                  "    _rows = _B.rows",
                  "    if _rows and _pat != _B.pattern:",
                  "        _drain()",
                  "        _rows = _B.rows",
                  "    _k = len(_rows)"]
        if arrays:
            # casts as numpy.asarray(v, float) would (float32, integers); refuses what it cannot
            lines += ["    try:",
                      f"        _concat(({''.join(x + ', ' for x in arrays)}), out=_R[_k])",
                      "    except (TypeError, ValueError):",
                      f"        return _slow(t_s, {ms})"]
        lines += ["    if not _k:",
                  "        _B.pattern = _pat",
                  f"    _rows.append([t_s, {', '.join(scalars)}])",
                  "    if _k + 1 >= _cap[0]:",
                  "        _drain()"]
        local_env = dict(env, _R=[batch.F[k, :width] for k in range(batch.capacity)])
        exec("\n".join(lines) + "\n", local_env)  # noqa: S102 - generated from the codecs
        f = fast[pattern] = local_env["fast"]
        f.source = "\n".join(lines) + "\n"
        return f

    env["_make"] = make
    lines = [f"def write(t_s, {ms}):",
             "    try:",
             "        _ok = 0.0 <= t_s < _T_MAX",
             "    except TypeError:",
             "        _ok = False",
             "    if not _ok:",
             "        _bad_time(t_s)",
             "    if _ACT[0] is not _B:",
             "        _switch()",
             f"    _pat = ({''.join(f'm{i} is not None, ' for i in range(n))})",
             "    _f = _FAST.get(_pat)",
             "    if _f is None:",
             "        _f = _make(_pat)",
             f"    _f(t_s, {ms}, _pat)"]
    exec("\n".join(lines) + "\n", env)  # noqa: S102 - generated from the codecs
    write = env["write"]
    write.source = "\n".join(lines) + "\n"
    write.fast = fast
    return write
