"""The rig for Foxglove's 3D panel: ``foxglove.SceneUpdate`` messages of the record.

Two topics, both ``foxglove.SceneUpdate``:

``/scene``
    Written once, at the start of the record: entity ``base`` (frame ``base``: the base
    joints' outline and the letters a..f at the joints) and entity ``platform`` (frame
    ``platform``, frame locked, so it moves with ``/tf``: the platform joints' outline,
    the letters a..f, the wire hemispherical shell).  Lifetime 0 (forever).
``/legs``
    Entity ``legs`` (frame ``base``): one ``LINE_LIST`` of six segments base joint ->
    platform joint, coloured per leg as in ``pncli replay`` (a red, b green, c yellow,
    d blue, e orange, f purple), every ``period_s`` of device time (default 40 ms,
    25 Hz) with the pose of ``/tf``.

The geometry is the ``geometry`` metadata record (see :mod:`pncli.recorder.scene`).
``/legs`` is written every few ticks, so it is encoded without the protobuf runtime:
its layout is fixed (12 points, 12 colours), and only the time stamp and the
coordinates change, which :class:`LegsEncoder` writes into a prebuilt byte template
(``tests/test_recorder.py`` checks it against the runtime).
"""

from __future__ import annotations

import numpy as np
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from pncli.recorder.scene import Geometry, hemisphere_wire
from pncli.recorder.wire import _keyed

__all__ = ["LEG_COLOURS", "LINKS", "static_scene", "LegsEncoder", "legs_message"]

LINKS = "abcdef"
#: Leg colours a..f, RGB 0..255 (the same as ``pncli replay``).
LEG_COLOURS = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25],
                        [0, 130, 200], [245, 130, 48], [145, 30, 180]], dtype=np.uint8)
_LEG_THICKNESS_M = 0.0015


def _varint(v: int) -> bytes:
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _set_colour(c, rgb, a: float = 1.0) -> None:
    c.r, c.g, c.b = float(rgb[0]) / 255.0, float(rgb[1]) / 255.0, float(rgb[2]) / 255.0
    c.a = a


def _identity(pose) -> None:
    pose.orientation.w = 1.0


def _outline(ent, points, rgb, thickness: float = 0.001) -> None:
    line = ent.lines.add(type=1, thickness=thickness)  # LINE_LOOP
    _identity(line.pose)
    for p in np.asarray(points, dtype=float):
        line.points.add(x=p[0], y=p[1], z=p[2])
    _set_colour(line.color, rgb)


def _letters(ent, points, offset_m: float = 0.004) -> None:
    for k, p in enumerate(np.asarray(points, dtype=float)):
        t = ent.texts.add(billboard=True, font_size=14.0, scale_invariant=True, text=LINKS[k])
        t.pose.position.x, t.pose.position.y, t.pose.position.z = p[0], p[1], p[2] + offset_m
        t.pose.orientation.w = 1.0
        _set_colour(t.color, LEG_COLOURS[k])


def static_scene(geom: Geometry, stamp_ns: int) -> bytes:
    """The ``/scene`` message: base and platform outlines, letters, the shell.

    Parameters
    ----------
    geom : Geometry
    stamp_ns : int
        The entities' time stamp (the record's first log time), ns.
    """
    msg = SceneUpdate()
    base = msg.entities.add(frame_id="base", id="base")
    base.timestamp.FromNanoseconds(int(stamp_ns))
    _outline(base, geom.base_joints_m, (120, 120, 120))
    _letters(base, geom.base_joints_m)
    plat = msg.entities.add(frame_id="platform", id="platform", frame_locked=True)
    plat.timestamp.FromNanoseconds(int(stamp_ns))
    _outline(plat, geom.platform_joints_m, (90, 90, 200), 0.0015)
    _letters(plat, geom.platform_joints_m)
    shell = plat.lines.add(type=2, thickness=0.0004)  # LINE_LIST of the wire's segments
    _identity(shell.pose)
    for strip in hemisphere_wire(geom.shell_radius_m, geom.shell_centre_m):
        for a, b in zip(strip[:-1], strip[1:]):
            shell.points.add(x=a[0], y=a[1], z=a[2])
            shell.points.add(x=b[0], y=b[1], z=b[2])
    _set_colour(shell.color, (170, 170, 190), 0.8)
    return msg.SerializeToString()


def legs_message(geom: Geometry, stamp_ns: int, top_m) -> SceneUpdate:
    """The ``/legs`` message built with the protobuf runtime (the reference of :class:`LegsEncoder`).

    Parameters
    ----------
    geom : Geometry
    stamp_ns : int
    top_m : (6, 3) array_like
        Platform joints in the base frame, m.
    """
    msg = SceneUpdate()
    ent = msg.entities.add(frame_id="base", id="legs")
    ent.timestamp.FromNanoseconds(int(stamp_ns))
    line = ent.lines.add(type=2, thickness=_LEG_THICKNESS_M, scale_invariant=False)
    _identity(line.pose)
    for k in range(6):
        for p in (geom.base_joints_m[k], np.asarray(top_m, float)[k]):
            line.points.add(x=p[0], y=p[1], z=p[2])
            c = line.colors.add()
            _set_colour(c, LEG_COLOURS[k])
    return msg


_POINT = np.dtype([("key", "u1"), ("len", "u1"), ("kx", "u1"), ("x", "<f8"), ("ky", "u1"),
                   ("y", "<f8"), ("kz", "u1"), ("z", "<f8")])
assert _POINT.itemsize == 29


class LegsEncoder:
    """Encode ``/legs`` from a hand vector, fast (a few us; :meth:`tops` for many poses at once).

    Parameters
    ----------
    geom : Geometry
    centre_height_m : float
        Added to ``z`` as in ``/tf`` (the platform frame's origin is the compliance centre).
    """

    def __init__(self, geom: Geometry, centre_height_m: float):
        self.geom = geom
        self.centre = float(centre_height_m)
        plat = np.asarray(geom.platform_joints_m, dtype=float)
        self._plat = np.ascontiguousarray(plat)
        pts = np.zeros(12, _POINT)
        pts["key"], pts["len"], pts["kx"], pts["ky"], pts["kz"] = 0x2A, 27, 0x09, 0x11, 0x19
        pts["x"][0::2], pts["y"][0::2], pts["z"][0::2] = np.asarray(geom.base_joints_m, float).T
        self._buf = bytearray(pts.tobytes())
        # the bytes of the 6 platform joints' x, y, z (points 1, 3, .. 11) as a (6, 3, 8)
        # byte view into the encoded points: one strided byte copy sets them all
        self._top_bytes = np.ndarray((6, 3, 8), dtype=np.uint8, buffer=self._buf, offset=29 + 3,
                                     strides=(58, 9, 1))
        # the parts of the line primitive that never change: type, pose, thickness, colours
        ref = legs_message(geom, 0, np.zeros((6, 3)))
        line = ref.entities[0].lines[0]
        head = line.__class__(type=2, thickness=_LEG_THICKNESS_M)
        _identity(head.pose)
        colours = b"".join(b"\x3a" + _varint(len(c.SerializeToString())) + c.SerializeToString()
                           for c in line.colors)
        head_bytes = head.SerializeToString()
        body_len = len(head_bytes) + len(self._buf) + len(colours)
        self._line_head = b"\x5a" + _varint(body_len) + head_bytes
        self._colours = colours
        self._ids = b"\x12\x04base\x1a\x04legs"
        self._fixed_len = len(self._ids) + len(self._line_head) + len(self._buf) + len(colours)
        self._heads: dict[int, bytes] = {}

    def tops(self, H) -> np.ndarray:
        """Platform joints in the base frame for each hand vector ``H[q]`` (m, 6), (m, 6, 3) m."""
        from pncli.kinematics._kernels import platform_joints_into  # numba: loaded at the first legs, not at import
        H = np.ascontiguousarray(H, dtype=float).reshape(-1, 6)
        out = np.empty((len(H), 6, 3))
        platform_joints_into(H, self._plat, self.centre, out)
        return out

    def top(self, h) -> np.ndarray:
        """Platform joints in the base frame for hand vector ``h``, (6, 3) m."""
        return self.tops(h)[0]

    def encode(self, ns: int, h) -> bytes:
        """The ``/legs`` message at log time ``ns`` for hand vector ``h`` (m, rad)."""
        return self.encode_top(ns, self.top(h))

    def encode_top(self, ns: int, top: np.ndarray) -> bytes:
        """The ``/legs`` message at log time ``ns`` for the platform joints ``top`` (6, 3) of :meth:`tops`."""
        self._top_bytes[...] = top.astype("<f8", copy=False).view(np.uint8).reshape(6, 3, 8)
        sec, nanos = divmod(ns, 1_000_000_000)
        stamp = (_keyed(0x08, sec) if sec else b"") + (_keyed(0x10, nanos) if nanos else b"")
        head = self._heads.get(len(stamp))
        if head is None:  # SceneUpdate.entities key, entity length, SceneEntity.timestamp key, length
            n = len(stamp)
            head = self._heads[n] = b"\x12" + _varint(2 + n + self._fixed_len) + bytes((0x0A, n))
        return b"".join((head, stamp, self._ids, self._line_head, self._buf, self._colours))

