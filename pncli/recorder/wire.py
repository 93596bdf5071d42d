"""Fast protobuf encoding of the recorder's per-tick messages.

Building a message with the protobuf runtime and serialising it costs 3-6 us per
pncli message (about 35 us for the 7 messages of a simulated tick, more than 10 % of
the tick), mostly in converting numpy arrays to lists and filling repeated fields.  The
encoders here write the protobuf wire format directly: one ``struct`` call for the
fixed-width scalars, a varint per integer, and for each ``repeated double`` the
packed-field prefix followed by the array's own bytes (no element-wise copy).

They are generated at import from the message descriptors (field numbers and types
come from the same ``FileDescriptorSet`` the record embeds), so a field added to
:data:`pncli.recorder.topics.SPEC` is encoded without touching this module.  The
output is valid protobuf that any decoder reads into the same message the protobuf
runtime would build from the same values; it is not byte-for-byte canonical (fields
are grouped by kind, scalars equal to their default are still written), which
decoders do not care about.  ``tests/test_recorder.py`` checks every encoder against
the protobuf runtime (parse, compare, re-serialise).

Only what a tick logs goes through here: the pncli topics (:func:`flat_codec`) and
``/tf`` (``foxglove.FrameTransform``, :func:`pose_writer`); ``/contact`` uses the
protobuf runtime.  Field numbers above 15 (two-byte keys) and other field types make
:func:`flat_codec` return None: such a message falls back to the protobuf runtime.
"""

from __future__ import annotations

import math
import operator
import struct

import numpy as np
from google.protobuf.descriptor import FieldDescriptor as _FD

__all__ = ["T_MAX_S", "FlatCodec", "flat_codec", "pose_writer"]

#: Largest device time, s (nanoseconds must fit the MCAP and protobuf integers).
T_MAX_S = 9.2e9
_F8 = np.dtype("<f8")  # protobuf doubles are little endian
_EMPTY = np.zeros(0, dtype=_F8)
_U64 = 1 << 64
_index = operator.index


def _varint(v: int) -> bytes:
    """Unsigned varint of ``0 <= v < 2**64`` (unrolled up to 5 bytes: times in ns fit)."""
    if v < 0x80:
        return bytes((v,))
    if v < 0x4000:
        return bytes((v & 0x7F | 0x80, v >> 7))
    if v < 0x200000:
        return bytes((v & 0x7F | 0x80, v >> 7 & 0x7F | 0x80, v >> 14))
    if v < 0x10000000:
        return bytes((v & 0x7F | 0x80, v >> 7 & 0x7F | 0x80, v >> 14 & 0x7F | 0x80, v >> 21))
    if v < 0x800000000:
        return bytes((v & 0x7F | 0x80, v >> 7 & 0x7F | 0x80, v >> 14 & 0x7F | 0x80,
                      v >> 21 & 0x7F | 0x80, v >> 28))
    out = bytearray()
    while v >= 0x80:
        out.append((v & 0x7F) | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


def _integer(v) -> int:
    """An integer field's value: an int (numpy integers too), None for "not set"."""
    if v is None:
        return 0
    if isinstance(v, bool):
        raise TypeError("expected an int, got a boolean")
    return _index(v)  # TypeError for a float


def _int64(key: int, v) -> bytes:
    """Key byte and varint of an ``int64`` field (a negative number takes 10 bytes)."""
    if v.__class__ is not int:
        v = _integer(v)
    if 0 <= v < 0x80:
        return bytes((key, v))
    if not -(1 << 63) <= v < (1 << 63):
        raise ValueError(f"value out of range for int64: {v}")
    return bytes((key,)) + _varint(v % _U64)


def _uint32(key: int, v) -> bytes:
    """Key byte and varint of a ``uint32`` field."""
    if v.__class__ is not int:
        v = _integer(v)
    if 0 <= v < 0x80:
        return bytes((key, v))
    if not 0 <= v < (1 << 32):
        raise ValueError(f"value out of range for uint32: {v}")
    return bytes((key,)) + _varint(v)


def _string(key: int, v) -> bytes:
    """Key, length and UTF-8 bytes of a ``string`` field (str, UTF-8 bytes or None)."""
    if v.__class__ is str:
        data = v.encode()
    elif v is None:
        return b""
    elif isinstance(v, bytes):
        v.decode()  # must be valid UTF-8, as protobuf requires
        data = v
    else:
        raise TypeError(f"expected str, got {type(v).__name__}")
    return bytes((key,)) + _varint(len(data)) + data


def _doubles(v, name: str) -> np.ndarray:
    """Slow path of a ``repeated double``: any 1-D sequence of numbers, as ``<f8``."""
    if v is None:
        return _EMPTY
    a = np.asarray(v)
    if a.ndim != 1 or a.dtype.kind not in "biuf":
        raise TypeError(f"{name} must be a 1-D sequence of numbers, got {type(v).__name__} "
                        f"of shape {a.shape}")
    return np.ascontiguousarray(a, dtype=_F8)


def _prefix(tag: int, n: int) -> bytes:
    """Key and length of a packed field of ``n`` doubles (nothing when empty)."""
    return bytes((tag,)) + _varint(8 * n) if n else b""


def _no_none(values: tuple, defaults: tuple) -> tuple:
    """Scalars given as None mean "not set" (as for protobuf): their default."""
    return tuple(d if v is None else v for v, d in zip(values, defaults))


def _bad_time(t_s) -> None:
    raise ValueError(f"t_s must be finite and in [0, {T_MAX_S:g}) s (device clock), got {t_s!r}")


def _key(number: int, wire_type: int) -> int:
    key = number << 3 | wire_type
    if key >= 0x80:
        raise ValueError("field numbers above 15 are not supported by the fast encoder")
    return key


class FlatCodec:
    """The fast encoding of one flat pncli message class (see :func:`flat_codec`).

    Attributes
    ----------
    encode : function
        ``encode(t_s, **fields) -> bytes``.
    bind : function
        ``bind(log, count, last) -> write``: ``write(t_s, fields)`` (``fields`` a dict)
        encodes, then calls ``log(data, log_time_ns)``, after adding 1 to ``count[0]``
        and keeping the largest log time in ``last[0]`` with no call in between (a
        ``KeyboardInterrupt`` is raised only after a call returns, so it cannot fall
        between the count and the write).
    source : str
        The generated code.
    """

    def __init__(self, encode, bind, source: str):
        self.encode, self.bind, self.source = encode, bind, source


def flat_codec(cls, lengths: dict | None = None, time_field: str = "t_s") -> FlatCodec | None:
    """Generate the fast encoder of a flat pncli message class.

    The time (first argument) is checked (finite, ``0 <= t_s < T_MAX_S``) and stored in
    ``time_field``.  The other fields are given by name (missing ones keep their
    default, None means not set); arrays as numpy arrays or any sequence of numbers.
    An unknown field or a value of the wrong type raises ``TypeError``, ``ValueError``
    or ``struct.error``, as with the protobuf runtime.

    The generated code has two entries: a fast one for the usual call (every field
    given, taken out of the dict by one ``itemgetter`` call; every array a 1-D float64
    numpy array of its declared length in ``lengths``, so its packed-field prefix is a
    constant), which hands anything else to the general one (keyword arguments with
    defaults, any array).

    Returns None when the message has a field this encoder does not handle (the
    recorder then uses the protobuf runtime for it).
    """
    lengths = lengths or {}
    fixed_fmt, fixed_args, varints, fast_varints, arrays, strings = "<", [], [], [], [], []
    names, params, scalars, defaults = [], [], [], []
    tables = {}
    tfield = cls.DESCRIPTOR.fields_by_name.get(time_field)
    if tfield is None or tfield.type != _FD.TYPE_DOUBLE or _repeated(tfield):
        return None  # the time must be a (non-repeated) double field
    for f in sorted(cls.DESCRIPTOR.fields, key=lambda f: f.number):
        if _repeated(f) and f.type != _FD.TYPE_DOUBLE or f.number > 15:
            return None
        n = f.name
        if _repeated(f):
            key = _key(f.number, 2)
            arrays.append((n, key, lengths.get(n)))
            tables[f"_P{key}"] = tuple(_prefix(key, k) for k in range(64))
            default = "_EMPTY"
        elif f.type in (_FD.TYPE_DOUBLE, _FD.TYPE_BOOL):
            double = f.type == _FD.TYPE_DOUBLE
            fixed_fmt += "Bd" if double else "B?"
            fixed_args += [str(_key(f.number, 1 if double else 0)), n]
            default = "0.0" if double else "False"
            if n != time_field:
                scalars.append(n)
                defaults.append(0.0 if double else False)
        elif f.type in (_FD.TYPE_INT64, _FD.TYPE_UINT32):
            key = _key(f.number, 0)
            fn = "_int64" if f.type == _FD.TYPE_INT64 else "_uint32"
            tables[f"_V{key}"] = tuple(bytes((key, i)) for i in range(128))
            varints.append(f"{fn}({key}, {n})")
            # small values (counters, flags) from a table
            fast_varints.append(f"(_V{key}[{n}] if {n}.__class__ is _int and -1 < {n} < 128 "
                                f"else {fn}({key}, {n}))")
            default = "0"
        elif f.type == _FD.TYPE_STRING:
            strings.append(f"_string({_key(f.number, 2)}, {n})")
            default = "''"
        else:
            return None
        if n != time_field:
            names.append(n)
            params.append(f"{n}={default}")
    name = cls.DESCRIPTOR.name
    # general entry: any value, converted or refused
    general = [f"def {name}({time_field}{', *, ' if params else ''}{', '.join(params)}):",
               f"    if not 0.0 <= {time_field} < _T_MAX:",
               f"        _bad_time({time_field})"]
    parts = ["_fixed", *varints]
    for a, key, _ in arrays:
        general += [f"    if {a}.__class__ is not _ndarray or {a}.ndim != 1 or "
                    f"({a}.dtype is not _F8 and {a}.dtype != _F8):",
                    f"        {a} = _doubles({a}, {a!r})",
                    f"    _n = len({a})",
                    f"    _p_{a} = _P{key}[_n] if _n < 64 else _prefix({key}, _n)"]
        parts += [f"_p_{a}", f"{a}.tobytes()"]
    parts += strings
    slow_args = [f"_nn[{scalars.index(a)}]" if a in scalars else a for a in fixed_args]
    general += ["    try:",
                f"        _fixed = _S.pack({', '.join(fixed_args)})",
                "    except struct.error:  # None for a double: not set",
                f"        _nn = _no_none(({''.join(x + ', ' for x in scalars)}), _DEFAULTS)",
                f"        _fixed = _S.pack({', '.join(slow_args)})",
                f"    _data = b''.join(({', '.join(parts)},))"]
    # fast entry: every field given, arrays 1-D float64 of their declared length
    if len(names) > 1:
        take = f"        {', '.join(names)} = _get(fields)"
    elif names:
        take = f"        {names[0]} = fields[{names[0]!r}]"
    else:
        take = "        pass"
    ok = [f"0.0 <= {time_field} < _T_MAX"]
    fast_parts = ["_fixed", *fast_varints]
    for a, key, length in arrays:
        if length is None:
            return FlatCodec(*_compile(name, time_field, general, None, fixed_fmt, defaults,
                                       names, tables))
        ok.append(f"{a}.__class__ is _ndarray and {a}.shape == ({length},) and "
                  f"({a}.dtype is _F8 or {a}.dtype == _F8)")
        tables[f"_C{key}"] = _prefix(key, length)
        fast_parts += [f"_C{key}", f"{a}.tobytes()"]
    fast_parts += strings
    fast = [f"def fast({time_field}, fields):",
            f"    if len(fields) != {len(names)}:",
            f"        return {name}({time_field}, **fields)",
            "    try:", take, "    except KeyError:",
            f"        return {name}({time_field}, **fields)",
            f"    if not ({' and '.join(ok)}):",
            f"        return {name}({time_field}, **fields)",
            "    try:",
            f"        _fixed = _S.pack({', '.join(fixed_args)})",
            "    except struct.error:",
            f"        return {name}({time_field}, **fields)",
            f"    _data = b''.join(({', '.join(fast_parts)},))"]
    return FlatCodec(*_compile(name, time_field, general, fast, fixed_fmt, defaults, names, tables))


def _compile(name, time_field, general, fast, fixed_fmt, defaults, names, tables):
    """exec the entries: ``(encode, bind, source)`` for :class:`FlatCodec`."""
    tail = [f"    _ns = round({time_field} * 1e9)",
            "    if _ns > _last[0]:",
            "        _last[0] = _ns",
            "    _count[0] += 1",
            "    _log(_data, _ns)"]
    if fast is None:  # no fast entry: the general one takes the dict
        fast = [f"def fast({time_field}, fields):",
                f"    return {name}({time_field}, **fields)"]
        lines = [*general, "    return _data", "", *fast, "",
                 "def bind(_log, _count, _last):",
                 *("    " + x for x in general + tail), "",
                 *("    " + x for x in fast), "    return fast"]
    else:
        lines = [*general, "    return _data", "", *fast, "    return _data", "",
                 "def bind(_log, _count, _last):",
                 *("    " + x for x in general + tail), "",
                 *("    " + x for x in fast + tail), "    return fast"]
    env = {"_S": struct.Struct(fixed_fmt), "_T_MAX": T_MAX_S, "_ndarray": np.ndarray, "_F8": _F8,
           "_EMPTY": _EMPTY, "_doubles": _doubles, "_prefix": _prefix, "_int64": _int64,
           "_uint32": _uint32, "_string": _string, "_no_none": _no_none, "_bad_time": _bad_time,
           "struct": struct, "_DEFAULTS": tuple(defaults), "_int": int,
           "_get": operator.itemgetter(*names) if len(names) > 1 else None, **tables}
    source = "\n".join(lines) + "\n"
    exec(source, env)  # noqa: S102 - generated from the descriptor
    return env[name], env["bind"], source


def _repeated(f) -> bool:
    return f.is_repeated if hasattr(f, "is_repeated") else f.label == _FD.LABEL_REPEATED


def pose_writer(log, count, last, centre_height_m: float, parent: str = "base",
                child: str = "platform"):
    """``write(t_s, h)``: the ``FrameTransform`` of hand vector ``h`` (translation
    ``[x, y, z + centre_height_m]``, rotation ``Rz(yaw) Ry(pitch) Rx(roll)``) encoded
    and handed to ``log(data, ns)``, with ``count`` and ``last`` kept as in
    :class:`FlatCodec`.  One function, no helper calls: it runs every tick."""
    frames = _string(0x12, parent) + _string(0x1A, child)
    body = struct.Struct("<BBBdBdBd" "BBBdBdBdBd").pack
    cos, sin, nan, centre = math.cos, math.sin, math.nan, float(centre_height_m)
    lengths = tuple(bytes((b"\x0a"[0], n)) for n in range(32))

    def write(t_s, h) -> None:
        if not 0.0 <= t_s < T_MAX_S:
            _bad_time(t_s)
        if h.__class__ is not np.ndarray or h.shape != (6,):
            h = np.asarray(h, dtype=float).reshape(6)
        x, y, z, roll, pitch, yaw = h.tolist()
        try:  # rpy_to_quat, inlined
            hr, hp, hy = roll * 0.5, pitch * 0.5, yaw * 0.5
            cr, sr, cp, sp, cy, sy = cos(hr), sin(hr), cos(hp), sin(hp), cos(hy), sin(hy)
            qx, qy = sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy
            qz, qw = cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy
        except ValueError:  # infinite angles: a NaN rotation, as numpy gives
            qx = qy = qz = qw = nan
        ns = round(t_s * 1e9)
        sec, nanos = divmod(ns, 1_000_000_000)
        stamp = (b"\x08" + _varint(sec) if sec else b"") + (b"\x10" + _varint(nanos) if nanos else b"")
        data = b"".join((lengths[len(stamp)], stamp, frames,
                         body(0x22, 27, 0x09, x, 0x11, y, 0x19, z + centre,
                              0x2A, 36, 0x09, qx, 0x11, qy, 0x19, qz, 0x21, qw)))
        if ns > last[0]:
            last[0] = ns
        count[0] += 1
        log(data, ns)
    return write
