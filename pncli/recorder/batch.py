"""Batched recording of the per-tick messages: one copy per tick, one compiled call per batch.

The tick writer of :mod:`pncli.recorder.wire` encodes every message of a tick in Python
(a type check and a ``tobytes`` per array, a ``struct`` call per message) and hands each
to the MCAP writer (7 calls a tick).  :class:`TickBatch` instead copies a tick's arrays
into one row of a preallocated float64 buffer (one ``numpy.concatenate``) and its
time and scalars into a row of another, and every :data:`BATCH_TICKS` ticks (or at ``flush``/``finish``)
encodes the whole batch with one call of a small numba kernel (:func:`pncli.recorder.batch_encode._encode_py`, compiled by
:func:`pncli.recorder.batch_encode.kernel`), which
runs each topic's *program* (constant bytes, doubles, varints, the ``/tf`` quaternion,
the MCAP message record's header) over every row: the MCAP message records of the
batch, in tick order, ready to be added to a chunk (:mod:`pncli.recorder.mcapfile`).
A block of ticks (:func:`block_writer`, the simulator's compiled blocks) is copied into the
same buffers a column at a time.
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

from pncli.recorder.batch_encode import Program, flat_program, kernel, pose_program, record_bytes
from pncli.recorder.mcapfile import frame_message
from pncli.recorder.wire import T_MAX_S, FlatCodec, PoseCodec, _bad_time
from pncli.recorder.wire_tick import TIME_CHECK_LINES

__all__ = ["BATCH_TICKS", "TickBatch", "batch_parts", "batch_writer", "block_writer"]

#: Ticks buffered before they are encoded and written (1.28 s at 100 Hz; a record's
#: chunk holds some 250 ticks).
BATCH_TICKS = 128

_F8 = np.dtype("<f8")
_FLOATS = frozenset((float, np.float64))
_INTS = frozenset((int, np.int64, np.int32, np.uint32, np.int16, np.uint8, np.uint16))
_BOOLS = frozenset((bool, np.bool_))

def batch_parts(parts):
    """The batch encoders of a tick writer's ``parts`` (see :func:`pncli.recorder.wire.tick_writer`),
    or None when one of them cannot be batched (a string field, an array without a length)."""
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
        #: per tick: the arrays of the topics given (columns in the encoders' order)
        self.F = np.empty((self.capacity, sum(e.width for e in encoders)), dtype=_F8)
        #: per tick: the time, then the scalars of the topics given
        self.S = np.empty((self.capacity, 1 + sum(len(e.scalar_names) for e in encoders)), dtype=_F8)
        self.n = 0                     # ticks held (rows of F and S)
        self.pattern = None            # which topics the batch's ticks hold
        self.extras: list = []         # (before tick index, topic, ns, data)
        self._programs: dict = {}      # pattern -> (ops, starts, pool, plus, max record bytes)

    def __len__(self) -> int:
        return self.n

    def _program(self, pattern):
        got = self._programs.get(pattern)
        if got is not None:
            return got
        pool, plus, ops, starts = bytearray(), [], [], [0]
        fcol, scol = 0, 1
        longest = 0
        for k, (present, enc) in enumerate(zip(pattern, self.encoders)):
            prog = Program(pool, plus)
            if present:
                if enc.pose:
                    pose_program(prog, enc.codec, fcol, k)
                else:
                    cols = {}
                    for name in enc.scalar_names:
                        cols[name] = scol
                        scol += 1
                    flat_program(prog, enc.codec, enc.names, fcol, cols, k)
                fcol += enc.width
            ops += prog.ops
            starts.append(len(ops))
            longest += record_bytes(prog.ops)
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
        n, pattern, extras = self.n, self.pattern, self.extras
        self.n, self.extras, self.pattern = 0, [], None
        n_ex = len(extras)
        ex_row, ex_cid, ex_ns = (np.empty(n_ex, dtype=np.int64) for _ in range(3))
        framed = []
        for e, (r, topic, ens, data) in enumerate(extras):
            cid, slot = channel(topic)
            slot[0] += 1
            framed.append(frame_message(cid, slot[0], ens, data))
            ex_row[e], ex_cid[e], ex_ns[e] = r, cid, ens
        sizes = np.fromiter(map(len, framed), dtype=np.int64, count=n_ex)
        ex_start = np.zeros(n_ex + 1, dtype=np.int64)
        np.cumsum(sizes, out=ex_start[1:])
        ex_buf = np.frombuffer(b"".join(framed) or b"\x00", dtype=np.uint8)
        T = len(self.encoders)
        present = np.zeros(T, dtype=np.bool_)
        seq0 = np.zeros(T, dtype=np.int64)
        cids = np.zeros(T, dtype=np.int64)
        longest = 0
        if n:
            ops, starts, pool, plus, longest = self._program(pattern)
            present[:] = pattern
            for k, part in enumerate(self.parts):
                if pattern[k]:
                    cid, slot = channel(part[0])
                    cids[k], seq0[k] = cid, slot[0]
                    slot[0] += n
        else:
            ops, starts, pool, plus = _NO_PROGRAM
        count = n * int(present.sum()) + n_ex
        out = np.empty(n * longest + int(ex_start[-1]) + 16, dtype=np.uint8)
        rec_cid, rec_ns, rec_off = (np.empty(count, dtype=np.int64) for _ in range(3))
        end, _ = kernel()(self.F[:n], self.S[:n], self.origin_ns, ops, starts, pool, plus, present, seq0, cids,
                          ex_row, ex_buf, ex_start, ex_cid, ex_ns, out, rec_cid, rec_ns, rec_off)
        return out[:end].tobytes(), rec_cid, rec_ns, rec_off


#: The program arguments of a batch with no ticks (extras only).
_NO_PROGRAM = (np.zeros((1, 3), dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.uint8),
               np.zeros(1, dtype=np.float64))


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
                  "    _k = _B.n",
                  "    if _k and _pat != _B.pattern:",
                  "        _drain()",
                  "        _k = _B.n"]
        if arrays:
            # casts as numpy.asarray(v, float) would (float32, integers); refuses what it cannot
            lines += ["    try:",
                      f"        _concat(({''.join(x + ', ' for x in arrays)}), out=_R[_k])",
                      "    except (TypeError, ValueError):",
                      f"        return _slow(t_s, {ms})"]
        lines += [f"    _SR[_k][:] = (t_s, {''.join(x + ', ' for x in scalars)})",
                  "    if not _k:",
                  "        _B.pattern = _pat",
                  "    _B.n = _k + 1",
                  "    if _k + 1 >= _cap[0]:",
                  "        _drain()"]
        local_env = dict(env, _R=[batch.F[k, :width] for k in range(batch.capacity)],
                         _SR=[batch.S[k, :1 + len(scalars)] for k in range(batch.capacity)])
        exec("\n".join(lines) + "\n", local_env)  # noqa: S102 - generated from the codecs
        f = fast[pattern] = local_env["fast"]
        f.source = "\n".join(lines) + "\n"
        return f

    env["_make"] = make
    lines = [f"def write(t_s, {ms}):",
             *TIME_CHECK_LINES,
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


def _block_columns(encoders, values, n: int):
    """A block's values as the batch holds them: ``(arrays, scalars)``, the ``(n, length)`` arrays
    in the order of the batch's float columns and the ``(n,)`` scalars in that of its scalar
    columns after the time, or None when one is not of the usual kinds (see :func:`block_writer`)."""
    arrays, scalars = [], []
    for enc, v in zip(encoders, values):
        if v is None:
            continue
        if len(v) != len(enc.names):
            return None
        got = dict(zip(enc.names, v))
        for nm, length in zip(enc.array_names, enc.array_lengths):
            a = np.asarray(got[nm])
            if a.shape != (n, length) or a.dtype.kind not in "fiu":
                return None
            arrays.append(a)
        for nm, kind in zip(enc.scalar_names, enc.kinds):
            a = np.asarray(got[nm])
            if a.shape != (n,):
                return None
            if kind == "double":
                ok = a.dtype == _F8
            elif kind == "bool":
                ok = a.dtype == np.bool_
            else:
                lo, hi = (-_M53 + 1, _M53 - 1) if kind == "int64" else (0, _M32 - 1)
                ok = a.dtype.kind in "iu" and lo <= int(a.min()) and int(a.max()) <= hi
            if not ok:
                return None
            scalars.append(a)
    return arrays, scalars


def block_writer(parts, encoders, batch: TickBatch, switch, drain, cap: list, active: list, tick_write, put):
    """Generate ``write_block(t_s, *values, extras=())``: ``len(t_s)`` ticks of the tick writer
    ``tick_write`` (:func:`batch_writer`) in one call, into the same ``batch``.

    Each value is None (the topic absent in every tick of the block) or the tuple of its
    fields' values over the block: arrays ``(n, length)``, scalars ``(n,)``.  ``extras``
    are ``(j, topic, log time ns, data)``: a message logged after tick ``j`` (``put(topic,
    ns, data)`` on the per-tick path).  The batch is filled and drained exactly as ``n``
    calls of ``tick_write`` would fill and drain it, so the record is the same; a block
    with a time out of range or a value not of the usual kinds (:func:`batch_writer`) is
    written tick by tick by ``tick_write``, which checks it and names what is wrong.
    """

    def per_tick(t, values, extras):
        later = sorted(extras, key=lambda e: e[0])
        for j, tj in enumerate(t.tolist()):
            tick_write(tj, *(None if v is None else tuple(f[j] for f in v) for v in values))
            while later and later[0][0] == j:
                _, topic, ns, data = later.pop(0)
                put(topic, ns, data)

    def write_block(t_s, *values, extras=()):
        t = np.asarray(t_s, dtype=float).reshape(-1)
        n = len(t)
        if not n:
            return
        cols = _block_columns(encoders, values, n) if bool(((t >= 0.0) & (t < T_MAX_S)).all()) else None
        if cols is None:
            return per_tick(t, values, extras)
        arrays, scalars = cols
        if active[0] is not batch:
            switch()
        pattern = tuple(v is not None for v in values)
        later = sorted(extras, key=lambda e: e[0])
        F, S = batch.F, batch.S
        i = 0
        while i < n:
            if batch.n and pattern != batch.pattern:
                drain()
            k = batch.n
            m = min(n - i, cap[0] - k)
            c = 0
            for a in arrays:   # as numpy.concatenate(..., out=row) would cast them, a column block at a time
                w = a.shape[1]
                F[k:k + m, c:c + w] = a[i:i + m]
                c += w
            S[k:k + m, 0] = t[i:i + m]
            for c, a in enumerate(scalars, 1):
                S[k:k + m, c] = a[i:i + m]
            if not k:
                batch.pattern = pattern
            batch.n = k + m
            while later and later[0][0] < i + m:
                j, topic, ns, data = later.pop(0)
                batch.extras.append((k + j - i + 1, topic, ns, data))
            i += m
            if batch.n >= cap[0]:
                drain()

    return write_block
