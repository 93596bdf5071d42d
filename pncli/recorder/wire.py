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

Two levels:

- :func:`flat_codec` gives each pncli topic its :class:`FlatCodec`, whose ``encode``
  takes the fields by keyword and converts (or refuses) any value;
- :func:`~pncli.recorder.wire_tick.tick_writer` composes the code of several messages (the pncli topics and
  ``/tf``, ``foxglove.FrameTransform``, :class:`PoseCodec`) into one generated
  function that checks the time once, encodes every message in place when its values
  are of the usual kinds (arrays 1-D float64 numpy arrays of their declared length,
  no None), else through its ``encode``, and hands each to its channel: what a tick
  of ``pncli run`` logs costs one Python call.

``/contact`` uses the protobuf runtime.  Field numbers above 15 (two-byte keys) and
other field types make :func:`flat_codec` return None: such a message falls back to
the protobuf runtime.
"""

from __future__ import annotations

import math
import operator
import struct

import numpy as np
from google.protobuf.descriptor import FieldDescriptor as _FD

from pncli.kinematics.rotations import quat_of_rpy

__all__ = ["T_MAX_S", "FlatCodec", "PoseCodec", "flat_codec"]

#: Largest device time, s (nanoseconds must fit the MCAP and protobuf integers).
T_MAX_S = 9.2e9
_F8 = np.dtype("<f8")  # protobuf doubles are little endian
_EMPTY = np.zeros(0, dtype=_F8)
_U64 = 1 << 64
_index = operator.index


def _keyed(key: int, v: int) -> bytes:
    """Key byte then the varint of ``0 <= v < 2**64`` (one call: unrolled up to 5 varint
    bytes, which the nanoseconds of a time stamp fit)."""
    if v < 0x80:
        return bytes((key, v))
    if v < 0x4000:
        return bytes((key, v & 0x7F | 0x80, v >> 7))
    if v < 0x200000:
        return bytes((key, v & 0x7F | 0x80, v >> 7 & 0x7F | 0x80, v >> 14))
    if v < 0x10000000:
        return bytes((key, v & 0x7F | 0x80, v >> 7 & 0x7F | 0x80, v >> 14 & 0x7F | 0x80, v >> 21))
    if v < 0x800000000:
        return bytes((key, v & 0x7F | 0x80, v >> 7 & 0x7F | 0x80, v >> 14 & 0x7F | 0x80,
                      v >> 21 & 0x7F | 0x80, v >> 28))
    out = bytearray((key,))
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
    if not -(1 << 63) <= v < (1 << 63):
        raise ValueError(f"value out of range for int64: {v}")
    return _keyed(key, v % _U64)


def _uint32(key: int, v) -> bytes:
    """Key byte and varint of a ``uint32`` field."""
    if v.__class__ is not int:
        v = _integer(v)
    if not 0 <= v < (1 << 32):
        raise ValueError(f"value out of range for uint32: {v}")
    return _keyed(key, v)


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
    return _keyed(key, len(data)) + data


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
    return _keyed(tag, 8 * n) if n else b""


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


def _array(v, key: int, name: str) -> tuple:
    """Slow path of a ``repeated double``: the ``<f8`` array and its packed-field prefix."""
    a = _doubles(v, name)
    return a, _prefix(key, len(a))


def _repeated(f) -> bool:
    return f.is_repeated if hasattr(f, "is_repeated") else f.label == _FD.LABEL_REPEATED


class FlatCodec:
    """The fast encoding of one flat pncli message class (made by :func:`flat_codec`).

    Besides :attr:`encode`, it writes the code of its encoding into composed functions
    (:func:`~pncli.recorder.wire_tick.tick_writer`): :meth:`lines` and :meth:`globals`.

    Attributes
    ----------
    name : str
        The message's name, e.g. ``SensorSample``.
    fields : tuple of str
        Its fields but the time ``t_s``, in field-number order.
    defaults : dict of str to str
        Field -> the Python expression of its default.
    encode : function
        ``encode(t_s, **fields) -> bytes``; missing fields keep their default, any
        value is converted or refused.
    source : str
        The generated code of :attr:`encode`.
    """

    def __init__(self, name: str, defaults: dict, fixed: list, varints: list, arrays: list,
                 strings: list):
        self.name, self.defaults, self.fields = name, defaults, tuple(defaults)
        self._fixed, self._varints, self._arrays, self._strings = fixed, varints, arrays, strings
        self._struct = struct.Struct("<" + "".join("Bd" if double else "B?" for _, _, double in fixed))
        self._scalars = [n for _, n, _ in fixed if n != "t_s"]
        self._defaults = tuple(0.0 if double else False for _, n, double in fixed if n != "t_s")
        params = ", ".join(f"{n}={d}" for n, d in defaults.items())
        self.source = "\n".join([f"def {name}(t_s{', *, ' + params if params else ''}):",
                                 "    if not 0.0 <= t_s < _T_MAX:",
                                 "        _bad_time(t_s)",
                                 *self._general(), "    return _data"]) + "\n"
        env = {"_S": self._struct, "_DEFAULTS": self._defaults, **self._prefixes()}
        self.encode = _exec(self.source, env)[name]

    def _general(self) -> list[str]:
        """The body of :attr:`encode`: every value converted (or refused) as needed."""
        out = []
        for key, n, length in self._arrays:
            out += _array_code(n, key, length)
        pack = f"_S.pack({', '.join(f'{key}, {n}' for key, n, _ in self._fixed)})"
        if self._scalars:
            slow = ", ".join(f"{key}, {n if n == 't_s' else f'_nn[{self._scalars.index(n)}]'}"
                             for key, n, _ in self._fixed)
            out += ["    try:",
                    f"        _fixed = {pack}",
                    "    except struct.error:  # None for a double: not set",
                    f"        _nn = _no_none(({''.join(n + ', ' for n in self._scalars)}), _DEFAULTS)",
                    f"        _fixed = _S.pack({slow})"]
        else:
            out.append(f"    _fixed = {pack}")
        parts = ["_fixed", *self._varint_parts("")]
        for _, n, _ in self._arrays:
            parts += [f"_p_{n}", f"{n}.tobytes()"]
        parts += self._string_parts("")
        out.append(f"    _data = b''.join(({', '.join(parts)},))")
        return out

    def lines(self, p: str = "") -> list[str]:
        """Code (indented once) setting ``_{p}data`` to the message's bytes.

        It reads the time ``t_s`` (already checked) and each field's value in the local
        ``{p}<field>``; its other locals start with ``_{p}``.  Values of the usual kinds
        (every array a 1-D float64 numpy array of its declared length, no None) are
        encoded in place, anything else by :attr:`encode`.
        """
        general = (f"_{p}data = _{p}encode(t_s, "
                   f"{', '.join(f'{n}={p}{n}' for n in self.fields)})")
        if any(length is None for _, _, length in self._arrays):
            return ["    " + general]
        usual = " and ".join(f"{p}{n}.__class__ is _ndarray and {p}{n}.shape == ({length},) and "
                             f"({p}{n}.dtype is _F8 or {p}{n}.dtype == _F8)"
                             for _, n, length in self._arrays)
        args = ", ".join(f"{key}, {n if n == 't_s' else p + n}" for key, n, _ in self._fixed)
        parts = [f"_{p}S.pack({args})", *self._varint_parts(p)]
        for key, n, length in self._arrays:
            parts += [f"_C{key}_{length}", f"{p}{n}.tobytes()"]
        parts += self._string_parts(p)
        return [f"    _{p}data = None",
                f"    if {usual or 'True'}:",
                "        try:",
                f"            _{p}data = b''.join(({', '.join(parts)},))",
                "        except struct.error:  # a double given as None (not set), or no number",
                "            pass",
                f"    if _{p}data is None:",
                "        " + general]

    def globals(self, p: str = "") -> dict:
        """The names :meth:`lines` ``(p)`` uses besides the module's helpers."""
        return {f"_{p}S": self._struct, f"_{p}encode": self.encode, **self._prefixes()}

    def _prefixes(self) -> dict:
        """``_C<key>_<length>``: the packed-field key and length of each declared array."""
        return {f"_C{key}_{length}": _prefix(key, length)
                for key, _, length in self._arrays if length is not None}

    def _varint_parts(self, p: str) -> list[str]:
        # an int in range, not negative (the usual case): straight to its varint
        return [f"(_keyed({key}, {p}{n}) if {p}{n}.__class__ is _int and -1 < {p}{n} < {end} "
                f"else {fn}({key}, {p}{n}))" for key, n, fn, end in self._varints]

    def _string_parts(self, p: str) -> list[str]:
        return [f"_string({key}, {p}{n})" for key, n in self._strings]


def _array_code(name: str, key: int, length: int | None) -> list[str]:
    """Code of :attr:`FlatCodec.encode` turning the value of the ``repeated double``
    ``name`` into an array and setting ``_p_<name>`` to its packed-field key and length."""
    slow = f"{name}, _p_{name} = _array({name}, {key}, {name!r})"
    if length is None:
        return [f"    {slow}"]
    return [f"    if {name}.__class__ is _ndarray and {name}.shape == ({length},) and "
            f"({name}.dtype is _F8 or {name}.dtype == _F8):",
            f"        _p_{name} = _C{key}_{length}",
            "    else:",
            f"        {slow}"]


def flat_codec(cls, lengths: dict | None = None) -> FlatCodec | None:
    """The fast encoder of a flat pncli message class (time in its double field ``t_s``).

    The time is checked (finite, ``0 <= t_s < T_MAX_S``); the other fields are keyword
    parameters of :attr:`FlatCodec.encode` (missing ones keep their default, None means
    not set), arrays as numpy arrays or any sequence of numbers.  An unknown field or a
    value of the wrong type raises ``TypeError``, ``ValueError`` or ``struct.error``, as
    with the protobuf runtime.  An array that is a 1-D float64 numpy array of its
    declared length in ``lengths`` (the usual case) is written with a constant
    packed-field prefix; anything else is converted first (:func:`_array`).

    Returns None when the message has a field this encoder does not handle (the
    recorder then uses the protobuf runtime for it).
    """
    lengths = lengths or {}
    tfield = cls.DESCRIPTOR.fields_by_name.get("t_s")
    if tfield is None or tfield.type != _FD.TYPE_DOUBLE or _repeated(tfield):
        return None  # the time must be a (non-repeated) double field
    defaults, fixed, varints, arrays, strings = {}, [], [], [], []
    for f in sorted(cls.DESCRIPTOR.fields, key=lambda f: f.number):
        if _repeated(f) and f.type != _FD.TYPE_DOUBLE or f.number > 15:
            return None
        n = f.name
        if _repeated(f):
            arrays.append((_key(f.number, 2), n, lengths.get(n)))
            default = "_EMPTY"
        elif f.type in (_FD.TYPE_DOUBLE, _FD.TYPE_BOOL):
            double = f.type == _FD.TYPE_DOUBLE
            fixed.append((_key(f.number, 1 if double else 0), n, double))
            default = "0.0" if double else "False"
        elif f.type in (_FD.TYPE_INT64, _FD.TYPE_UINT32):
            kind = ("_int64", 1 << 63) if f.type == _FD.TYPE_INT64 else ("_uint32", 1 << 32)
            varints.append((_key(f.number, 0), n, *kind))
            default = "0"
        elif f.type == _FD.TYPE_STRING:
            strings.append((_key(f.number, 2), n))
            default = "''"
        else:
            return None
        if n != "t_s":
            defaults[n] = default
    return FlatCodec(cls.DESCRIPTOR.name, defaults, fixed, varints, arrays, strings)


class PoseCodec:
    """The ``foxglove.FrameTransform`` of a hand vector, for :func:`~pncli.recorder.wire_tick.tick_writer`.

    Frame ``parent`` -> ``child``; translation ``[x, y, z + centre_height_m]``, rotation
    ``Rz(yaw) Ry(pitch) Rx(roll)``, time stamp the log time.  Its one field is ``h``.

    Attributes
    ----------
    encode : function
        ``encode(log_time_ns, h) -> bytes``.
    """

    fields = ("h",)
    defaults = {"h": "None"}

    def __init__(self, centre_height_m: float, parent: str = "base", child: str = "platform"):
        self.centre_height_m, self.parent, self.child = float(centre_height_m), parent, child
        self.encode = _pose_encoder(float(centre_height_m), parent, child)

    def lines(self, p: str = "") -> list[str]:
        """As :meth:`FlatCodec.lines` (it reads the log time ``_ns``)."""
        return [f"    _{p}data = _{p}pose(_ns, {p}h)"]

    def globals(self, p: str = "") -> dict:
        """As :meth:`FlatCodec.globals`."""
        return {f"_{p}pose": self.encode}


def _pose_encoder(centre: float, parent: str, child: str):
    """:attr:`PoseCodec.encode`: one function, few helper calls (it runs every tick)."""
    frames = _string(0x12, parent) + _string(0x1A, child)
    body = struct.Struct("<BBBdBdBd" "BBBdBdBdBd").pack
    nan, ndarray, quat = math.nan, np.ndarray, quat_of_rpy
    lengths = tuple(bytes((0x0A, n)) for n in range(32))

    def encode(ns, h) -> bytes:
        if h.__class__ is not ndarray or h.shape != (6,):
            h = np.asarray(h, dtype=float).reshape(6)
        x, y, z, roll, pitch, yaw = h.tolist()
        try:  # the project's convention (pncli.kinematics.rotations)
            qx, qy, qz, qw = quat(roll, pitch, yaw)
        except ValueError:  # infinite angles: a NaN rotation, as numpy gives
            qx = qy = qz = qw = nan
        sec, nanos = divmod(ns, 1_000_000_000)
        stamp = (_keyed(0x08, sec) if sec else b"") + (_keyed(0x10, nanos) if nanos else b"")
        return b"".join((lengths[len(stamp)], stamp, frames,
                         body(0x22, 27, 0x09, x, 0x11, y, 0x19, z + centre,
                              0x2A, 36, 0x09, qx, 0x11, qy, 0x19, qz, 0x21, qw)))
    return encode


#: What a bad value raises in the generated code.
_ERRORS = (TypeError, ValueError, OverflowError, struct.error)


def _exec(source: str, env: dict) -> dict:
    """exec generated code with the module's helpers and ``env``; its namespace."""
    env = {"_T_MAX": T_MAX_S, "_ndarray": np.ndarray, "_F8": _F8, "_EMPTY": _EMPTY, "_int": int,
           "_array": _array, "_keyed": _keyed, "_int64": _int64, "_uint32": _uint32,
           "_string": _string, "_no_none": _no_none, "_bad_time": _bad_time, "struct": struct,
           "_ERRORS": _ERRORS, **env}
    exec(source, env)  # noqa: S102 - generated from the descriptors
    return env
