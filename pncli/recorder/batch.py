"""Batched recording of the per-tick messages: one copy per tick, numpy encoding per batch.

The tick writer of :mod:`pncli.recorder.wire` encodes every message of a tick in Python
(a type check and a ``tobytes`` per array, a ``struct`` call per message, 7 messages):
some 15 us a tick.  :class:`TickBatch` instead copies a tick's arrays into one row of a
preallocated float64 buffer (one ``numpy.concatenate``) and its scalars into a list,
and every :data:`BATCH_TICKS` ticks (or at ``flush``/``finish``) encodes all the messages
of the batch with a few numpy operations per field: each topic's messages as the rows
of one structured array laid out as the protobuf bytes (keys and packed-field prefixes
constant, doubles in place, varints as byte columns whose unused bytes are dropped
with one mask), so the bytes are exactly those of :mod:`pncli.recorder.wire` (the
same field order, minimal varints).  The messages are then handed to the MCAP writer
in tick order, the messages logged between ticks (``/estimate``, ``/legs``, events)
after the tick they followed.

A tick whose values are not of the usual kinds (an array that is not a 1-D float64
numpy array of its declared length, a scalar that is not a plain number, a topic
present in one tick and absent in the next) ends the batch and is written by the
per-message encoder, which checks and converts it and names the topic of a bad value,
so that what is recorded does not depend on the path.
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


def _varint_lengths(v: np.ndarray, omit_zero: bool = False) -> np.ndarray:
    """Bytes of the minimal varint of each uint64 of ``v`` (0 for a zero when ``omit_zero``)."""
    n = np.ones(len(v), dtype=np.int64)
    for j in range(1, 10):
        n += v >= np.uint64(1) << np.uint64(7 * j)
    if omit_zero:
        n[v == 0] = 0
    return n


def _varint_bytes(v: np.ndarray, lengths: np.ndarray, width: int) -> np.ndarray:
    """``(len(v), width)`` uint8: the varints of ``v`` (bytes past each length are padding)."""
    out = np.empty((len(v), width), dtype=np.uint8)
    for j in range(width):
        b = ((v >> np.uint64(7 * j)) & np.uint64(0x7F)).astype(np.uint8)
        out[:, j] = np.where(j < lengths - 1, b | 0x80, b)
    return out


class _Layout:
    """A message's bytes as the row of a structured array; variable parts dropped by a mask."""

    def __init__(self):
        self.names, self.formats, self.offsets = [], [], []
        self.size = 0
        self.fills = []       # (name, constant value)
        self.masks = []       # (offset, width, lengths array)

    def add(self, fmt, const=None) -> str:
        name = f"f{len(self.names)}"
        dt = np.dtype(fmt)
        self.names.append(name)
        self.formats.append(dt)
        self.offsets.append(self.size)
        self.size += dt.itemsize
        if const is not None:
            self.fills.append((name, const))
        return name

    def build(self, n: int) -> np.ndarray:
        dt = np.dtype({"names": self.names, "formats": self.formats, "offsets": self.offsets,
                       "itemsize": self.size})
        rec = np.empty(n, dtype=dt)
        for name, value in self.fills:
            rec[name] = value
        return rec

    def varint(self, v: np.ndarray, key: int | None, omit_zero: bool = False):
        """Append a varint field (``key`` None: a bare varint) of the uint64 values ``v``;
        returns (name, byte columns) to assign."""
        lengths = _varint_lengths(v, omit_zero)
        width = max(1, int(lengths.max()) if len(lengths) else 1)
        if key is not None:
            kname = self.add("u1", key)
            present = (lengths > 0).astype(np.int64)
            self.masks.append((self.offsets[-1], 1, present))
        name = self.add((np.uint8, (width,)))
        self.masks.append((self.offsets[-1], width, lengths))
        return name, _varint_bytes(v, lengths, width), lengths + (0 if key is None else (lengths > 0))

    def frame(self, rec: np.ndarray):
        """The rows' bytes ``(n, size)`` uint8, which of them to keep (None: all: the varints'
        padding is dropped) and each row's size once dropped."""
        flat = rec.view(np.uint8).reshape(len(rec), self.size)
        if not self.masks:
            return flat, None, np.full(len(rec), self.size, dtype=np.int64)
        keep = np.ones((len(rec), self.size), dtype=bool)
        for off, width, lengths in self.masks:
            for j in range(width):
                keep[:, off + j] = j < lengths
        return flat, keep, keep.sum(axis=1)


def _framed(cid: int, seq: np.ndarray, ns: np.ndarray):
    """A layout starting with the MCAP message record's header; the name of its length field."""
    lay = _Layout()
    lay.add("u1", 0x05)
    length = lay.add("<u8")
    lay.add("<u2", cid)
    lay.add("<u4")
    lay.add("<u8")
    lay.add("<u8")
    return lay, length


def _finish(lay: _Layout, length: str, rec: np.ndarray, seq: np.ndarray, ns: np.ndarray):
    rec[lay.names[3]] = (seq & 0xFFFFFFFF).astype(np.uint32)
    rec[lay.names[4]] = ns
    rec[lay.names[5]] = ns
    flat, keep, sizes = lay.frame(rec)
    rec[length] = sizes - 9
    return flat, keep, sizes


def _u64(values) -> np.ndarray:
    """Integers as the uint64 a varint encodes (two's complement for negatives)."""
    return np.asarray(values, dtype=np.int64).view(np.uint64)


class _FlatPart:
    """One pncli topic of a batch: where its values are in the buffers, how to encode them."""

    def __init__(self, topic, codec, names):
        self.topic, self.names = topic, tuple(names)
        self.fixed, self.varints, self.arrays = codec._fixed, codec._varints, codec._arrays
        lengths = {n: length for _, n, length in self.arrays}
        self.array_names = [n for n in self.names if n in lengths]
        self.array_lengths = [lengths[n] for n in self.array_names]
        self.scalar_names = [n for n in self.names if n not in lengths]
        kinds = {n: ("double" if double else "bool") for _, n, double in self.fixed}
        kinds.update({n: ("int64" if fn == "_int64" else "uint32") for _, n, fn, _ in self.varints})
        self.kinds = [kinds[n] for n in self.scalar_names]
        self.width = sum(self.array_lengths)

    def encode(self, t: np.ndarray, F: np.ndarray, col: int, scalars: dict, cid: int, seq, ns):
        """The batch's messages of this topic as MCAP message records (see :meth:`_Layout.frame`):
        ``F[:, col:col + width]`` its arrays, ``scalars`` name -> column of its scalars,
        ``t`` the times, ``cid`` its channel, ``seq`` and ``ns`` the records' sequence
        numbers and log times."""
        n = len(t)
        lay, len_field = _framed(cid, seq, ns)
        assign = []
        for key, name, double in self.fixed:
            lay.add("u1", key)
            if name == "t_s":
                assign.append((lay.add(_F8), t))
            elif double:
                v = scalars.get(name)
                assign.append((lay.add(_F8), 0.0 if v is None else v))
            else:
                v = scalars.get(name)
                assign.append((lay.add("u1"), 0 if v is None else v.astype(np.uint8)))
        for key, name, _fn, _end in self.varints:
            v = scalars.get(name)
            v = np.zeros(n, dtype=np.uint64) if v is None else _u64(v)
            lay.add("u1", key)
            vname, vbytes, _ = lay.varint(v, None)
            assign.append((vname, vbytes))
        from pncli.recorder.wire import _prefix
        c = col
        given = dict(zip(self.array_names, self.array_lengths))
        for key, name, length in self.arrays:
            if name not in given:
                continue   # not given: its default, an empty packed field (nothing written)
            prefix = _prefix(key, length)
            lay.add((np.uint8, (len(prefix),)), np.frombuffer(prefix, np.uint8))
            assign.append((lay.add((_F8, (length,))), F[:, c:c + length]))
            c += length
        rec = lay.build(n)
        for name, value in assign:
            rec[name] = value
        return _finish(lay, len_field, rec, seq, ns)


class _PosePart:
    """``/tf`` (``foxglove.FrameTransform``) of a batch, as :class:`pncli.recorder.wire.PoseCodec`."""

    array_names = ("h",)
    array_lengths = (6,)
    scalar_names = ()
    kinds = ()
    width = 6

    def __init__(self, topic, codec):
        from pncli.recorder.wire import _string
        self.topic = topic
        self.centre = codec.centre_height_m
        self.frames = _string(0x12, codec.parent) + _string(0x1A, codec.child)

    def encode(self, t, F, col, scalars, cid, seq, ns):
        """As :meth:`_FlatPart.encode`."""
        h = F[:, col:col + 6]
        n = len(h)
        hr, hp, hy = h[:, 3] * 0.5, h[:, 4] * 0.5, h[:, 5] * 0.5
        with np.errstate(invalid="ignore"):
            cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)
            q = np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                          cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=1)
        bad = ~np.isfinite(h[:, 3:6]).all(axis=1)   # infinite angles: a NaN rotation, as the scalar path
        q[bad] = np.nan
        sec, nanos = ns // 1_000_000_000, ns % 1_000_000_000
        lay, len_field = _framed(cid, seq, ns)
        lay.add("u1", 0x0A)
        len_name = lay.add("u1")
        sname, sbytes, slen = lay.varint(sec.view(np.uint64), 0x08, omit_zero=True)
        nname, nbytes, nlen = lay.varint(nanos.view(np.uint64), 0x10, omit_zero=True)
        lay.add((np.uint8, (len(self.frames),)), np.frombuffer(self.frames, np.uint8))
        lay.add((np.uint8, (2,)), np.array([0x22, 27], np.uint8))
        cols = []
        for key in (0x09, 0x11, 0x19):
            lay.add("u1", key)
            cols.append(lay.add(_F8))
        lay.add((np.uint8, (2,)), np.array([0x2A, 36], np.uint8))
        qcols = []
        for key in (0x09, 0x11, 0x19, 0x21):
            lay.add("u1", key)
            qcols.append(lay.add(_F8))
        rec = lay.build(n)
        rec[len_name] = (slen + nlen).astype(np.uint8)
        rec[sname] = sbytes
        rec[nname] = nbytes
        rec[cols[0]], rec[cols[1]], rec[cols[2]] = h[:, 0], h[:, 1], h[:, 2] + self.centre
        for j, name in enumerate(qcols):
            rec[name] = q[:, j]
        return _finish(lay, len_field, rec, seq, ns)


def batch_parts(parts):
    """The batch encoders of a tick writer's ``parts`` (see :func:`pncli.recorder.wire.tick_writer`),
    or None when one of them cannot be batched (a string field, an array without a length)."""
    from pncli.recorder.wire import FlatCodec, PoseCodec
    out = []
    for topic, codec, names, _slot, _open in parts:
        if isinstance(codec, PoseCodec):
            if tuple(names) != ("h",):
                return None
            out.append(_PosePart(topic, codec))
        elif isinstance(codec, FlatCodec):
            if codec._strings or any(length is None for _, _, length in codec._arrays):
                return None
            out.append(_FlatPart(topic, codec, names))
        else:
            return None
    return out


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

    def __init__(self, parts, encoders, capacity: int = BATCH_TICKS):
        self.parts, self.encoders = parts, encoders
        self.capacity = int(capacity)
        self.F = np.empty((self.capacity, sum(e.width for e in encoders)), dtype=_F8)
        self.rows: list = []           # per tick: (t_s, ns, scalars...)
        self.pattern = None            # which topics the batch's ticks hold
        self.extras: list = []         # (after tick index, topic, ns, data)

    def __len__(self) -> int:
        return len(self.rows)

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
            offs = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) if len(sizes) else sizes
            return (body, np.array([x[1] for x in ex_recs], dtype=np.int64),
                    np.array([x[2] for x in ex_recs], dtype=np.int64), offs)
        cols = list(zip(*rows))
        t = np.array(cols[0], dtype=_F8)
        ns = np.array(cols[1], dtype=np.int64)
        flats, keeps, sizes, cids = [], [], [], []
        c, s = 0, 2
        F = self.F[:n]
        for present, enc, part in zip(pattern, self.encoders, self.parts):
            if not present:
                continue
            scalars = {}
            for name, kind in zip(enc.scalar_names, enc.kinds):
                dtype = {"double": _F8, "bool": np.bool_, "int64": np.int64, "uint32": np.int64}[kind]
                scalars[name] = np.array(cols[s], dtype=dtype)
                s += 1
            cid, slot = channel(part[0])
            seq = slot[0] + 1 + np.arange(n, dtype=np.int64)
            slot[0] += n
            flat, keep, size = enc.encode(t, F, c, scalars, cid, seq, ns)
            flats.append(flat)
            keeps.append(keep)
            sizes.append(size)
            cids.append(cid)
            c += enc.width
        flat = np.concatenate(flats, axis=1) if len(flats) > 1 else flats[0]
        if all(k is None for k in keeps):
            ticks = flat.tobytes()
        else:
            keep = np.concatenate([np.ones(f.shape, bool) if k is None else k for f, k in zip(flats, keeps)],
                                  axis=1)
            ticks = flat[keep].tobytes()
        size = np.stack(sizes, axis=1)                       # (n, topics)
        starts = np.cumsum(size.ravel()) - size.ravel()      # in ``ticks``
        cid_all = np.broadcast_to(np.array(cids, dtype=np.int64), size.shape).ravel()
        ns_all = np.repeat(ns, size.shape[1])
        if not ex_recs:
            return ticks, cid_all, ns_all, starts
        row_end = np.cumsum(size.sum(axis=1))                # end of each tick in ``ticks``
        pieces, ex_cid, ex_ns, ex_off = [], [], [], []
        shift = np.zeros(n, dtype=np.int64)                  # extras' bytes before each tick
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
        offs = starts + np.repeat(shift, size.shape[1])
        return (b"".join(pieces), np.concatenate([cid_all, np.array(ex_cid, dtype=np.int64)]),
                np.concatenate([ns_all, np.array(ex_ns, dtype=np.int64)]),
                np.concatenate([offs, np.array(ex_off, dtype=np.int64)]))


_M63, _M32 = 1 << 63, 1 << 32


def batch_writer(parts, encoders, batch: TickBatch, origin_ns: int, switch, drain, slow, cap: list,
                 active: list):
    """Generate ``write(t_s, *values)`` (the interface of :func:`pncli.recorder.wire.tick_writer`)
    that buffers a tick in ``batch`` and calls ``drain()`` when it holds ``cap[0]`` ticks.

    ``switch()`` is called when ``active[0]`` is not ``batch`` (it writes the ticks of the
    batch that was active first, and makes ``batch`` the active one); a tick
    that is not of the usual kinds goes to ``slow(t_s, *values)`` (which writes the batch
    first, then the tick message by message, checking every value).
    """
    n = len(parts)
    ms = ", ".join(f"m{i}" for i in range(n))
    lines = [f"def write(t_s, {ms}):",
             "    try:",
             "        _ok = 0.0 <= t_s < _T_MAX",
             "    except TypeError:",
             "        _ok = False",
             "    if not _ok:",
             "        _bad_time(t_s)",
             "    if _ACT[0] is not _B:",
             "        _switch()",
             "    _A = []",
             "    _S = [t_s, _origin + round(t_s * 1e9)]",
             "    _w = 0"]
    for i, enc in enumerate(encoders):
        names = parts[i][2]
        local = {nm: f"m{i}_{nm}" for nm in names}
        unpack = f"{''.join(local[nm] + ', ' for nm in names)}= m{i}" if names else f"() = m{i}"
        checks = []
        for nm, length in zip(enc.array_names, enc.array_lengths):
            x = local[nm]
            checks.append(f"{x}.__class__ is _ndarray and {x}.shape == ({length},) and "
                          f"({x}.dtype is _F8 or {x}.dtype == _F8)")
        for nm, kind in zip(enc.scalar_names, enc.kinds):
            x = local[nm]
            if kind == "double":
                checks.append(f"{x}.__class__ in _FLOATS")
            elif kind == "bool":
                checks.append(f"{x}.__class__ in _BOOLS")
            elif kind == "int64":
                checks.append(f"{x}.__class__ in _INTS and -_M63 <= {x} < _M63")
            else:
                checks.append(f"{x}.__class__ in _INTS and 0 <= {x} < _M32")
        lines += [f"    if m{i} is not None:",
                  "        try:",
                  f"            {unpack}",
                  "        except (TypeError, ValueError):",
                  f"            return _slow(t_s, {ms})",
                  f"        if not ({' and '.join(checks) or 'True'}):",
                  f"            return _slow(t_s, {ms})"]
        if enc.array_names:
            lines.append(f"        _A += ({''.join(local[nm] + ', ' for nm in enc.array_names)})")
        if enc.scalar_names:
            lines.append(f"        _S += ({''.join(local[nm] + ', ' for nm in enc.scalar_names)})")
        lines.append(f"        _w += {enc.width}")
    lines += [f"    _pat = ({''.join(f'm{i} is not None, ' for i in range(n))})",
              "    _rows = _B.rows",
              "    if _rows and _pat != _B.pattern:",
              "        _drain()",
              "        _rows = _B.rows",
              "    _k = len(_rows)",
              "    if _A:",
              "        _concat(_A, out=_F[_k, :_w])",
              "    if not _k:",
              "        _B.pattern = _pat",
              "    _rows.append(_S)",
              "    if _k + 1 >= _cap[0]:",
              "        _drain()"]
    from pncli.recorder.wire import T_MAX_S, _bad_time
    env = {"_T_MAX": T_MAX_S, "_bad_time": _bad_time, "_ACT": active, "_B": batch, "_switch": switch,
           "_drain": drain, "_slow": slow, "_origin": int(origin_ns), "_ndarray": np.ndarray, "_F8": _F8,
           "_FLOATS": _FLOATS, "_BOOLS": _BOOLS, "_INTS": _INTS, "_M63": _M63, "_M32": _M32,
           "_concat": np.concatenate, "_F": batch.F, "_cap": cap}
    exec("\n".join(lines) + "\n", env)  # noqa: S102 - generated from the codecs
    write = env["write"]
    write.source = "\n".join(lines) + "\n"
    return write
