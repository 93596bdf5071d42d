"""How a :class:`~pncli.recorder.writer.Recorder` logs messages: the per-tick writer, one message,
the pose, the finger contact, an event; and the live Foxglove server.

:class:`MessageLog` holds these methods of the recorder (the channels, the file and the
finishing are in :mod:`pncli.recorder.writer`).  ``CODECS`` maps each pncli topic to its
encoder (:func:`pncli.recorder.wire.flat_codec`, or the protobuf runtime where that one
does not serve).
"""

from __future__ import annotations

import json
import math
import struct
from functools import partial

import numpy as np

from pncli.kinematics.rotations import quat_from_x_to
from pncli.recorder import batch as _batch
from pncli.recorder import fox_scene
from pncli.recorder import wire, wire_tick
from pncli.recorder.schemas import TYPES, topic_type
from pncli.recorder.topics import array_length
from pncli.errors import signals_deferred as _signals_deferred

__all__ = ["MessageLog", "CODECS"]

_LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
_NDARRAY = np.ndarray
_T_MAX = wire.T_MAX_S


def _bad_time(t_s) -> ValueError:
    return ValueError(f"t_s must be finite and in [0, {_T_MAX:g}) s (device clock), got {t_s!r}")


def _check_time(t_s) -> None:
    """Raise the one error of a device time that is not a number in ``[0, T_MAX)``."""
    try:
        ok = 0.0 <= t_s < _T_MAX
    except TypeError:
        ok = False
    if not ok:
        raise _bad_time(t_s)


class _RuntimeCodec:
    """Fallback for a message the fast encoder does not handle: the protobuf runtime."""

    def __init__(self, cls):
        self.cls = cls

    def encode(self, t_s, **fields) -> bytes:
        if not 0.0 <= t_s < _T_MAX:
            raise _bad_time(t_s)
        for k, v in fields.items():  # upb copies lists much faster than numpy arrays
            if isinstance(v, np.ndarray):
                fields[k] = v.tolist()
            elif isinstance(v, np.generic):
                fields[k] = v.item()
        return self.cls(t_s=float(t_s), **fields).SerializeToString()


#: topic -> codec (``encode(t_s, **fields)``, see :class:`pncli.recorder.wire.FlatCodec`).
CODECS = {topic: wire.flat_codec(tt.cls, {n: array_length(c) for n, _, c in tt.fields})
          or _RuntimeCodec(tt.cls) for topic, tt in TYPES.items() if tt.fields}



class MessageLog:
    """The logging methods of :class:`~pncli.recorder.writer.Recorder` (its channels, file and
    finishing are the recorder's own)."""

    def tick_writer(self, messages):
        """One function that logs several messages of one device time in one call.

        For a loop that logs the same topics every tick: the time is checked once, the
        values are passed as tuples (no dict, no lookup of the topic), and the
        encoding of all the messages runs as one generated function.

        Parameters
        ----------
        messages : sequence of (str, sequence of str)
            Per message: a pncli topic or ``/tf``, and the names of the fields whose
            values its tuple gives, in that order (``/tf``: ``("h",)``, the hand vector
            of :meth:`log_pose`); the fields not named keep their default.

        Returns
        -------
        function
            ``write(t_s, *values)``: one value per message, the tuple of its fields'
            values, or None to log nothing on that topic this time.  Values are checked
            and converted as by :meth:`log` and taken at the call.  A bad value logs
            nothing of the call and raises ``ValueError`` naming the topic.  Each
            topic's channel is created at its first message.

        Raises
        ------
        ValueError
            Unknown topic or field, ``/contact``.
        """
        parts = [(topic, self._tick_codec(topic), tuple(names), self._slot(topic),
                  partial(self._open, topic)) for topic, names in messages]
        direct = wire_tick.tick_writer(parts, self._last, self._origin_ns)
        encoders = _batch.batch_parts(parts)
        write = direct if encoders is None else self._batched(parts, encoders, direct)
        topics = [topic for topic, _ in messages]
        if self._legs is None or "/tf" not in topics:
            return write
        return self._with_legs(write, topics.index("/tf"))

    def _batched(self, parts, encoders, direct):
        """The tick writer that buffers ticks (:mod:`pncli.recorder.batch`); ``direct`` writes a
        tick of unusual values (after the ticks buffered), message by message."""
        b = _batch.TickBatch(parts, encoders, origin_ns=self._origin_ns)
        active = self._active

        def switch():
            if self.finished:
                raise RuntimeError(f"record {self.path} is already finished")
            self._drain()
            active[0] = b

        def slow(t_s, *values):
            self._drain()
            return direct(t_s, *values)

        write = _batch.batch_writer(parts, encoders, b, self._origin_ns, switch, self._drain, slow,
                                    self._batch_ticks, active)
        write.block = _batch.block_writer(parts, encoders, b, switch, self._drain, self._batch_ticks, active, write,
                                          self._put)
        return write

    def _drain(self) -> None:
        """Encode and write the ticks buffered (and what was logged between them), in order."""
        b = self._active[0]
        if b is None or not (b.n or b.extras):
            return
        with _signals_deferred():
            body, cids, times, offsets = b.take(self._channel)
            if len(times):
                hi = int(times.max())
                if hi > self._last[0]:
                    self._last[0] = hi
                self._writer.add(body, cids, times, offsets)
                if self._fg_logs:
                    self._serve_batch(body, cids, times, offsets)
            self._note_failure()

    def _serve_batch(self, body: bytes, cids, times, offsets) -> None:
        """Offer the messages of a batch to the live Foxglove clients."""
        topics = {cid: t for t, cid in self._channels.items()}
        for cid, ns, off in zip(cids.tolist(), times.tolist(), offsets.tolist()):
            length = int.from_bytes(body[off + 1:off + 9], "little")
            live = self._fg_logs.get(topics.get(cid))
            if live is not None:
                live(body[off + 31:off + 9 + length], ns)

    def _with_legs(self, write, i: int):
        """``write`` followed, every :attr:`_legs_period_ns`, by ``/legs`` from the pose
        of its ``i``-th message (``/tf``) when it moved by more than the legs' tolerance
        since the last ``/legs`` (an entity stays drawn until replaced)."""
        nxt, period, origin, legs = self._legs_next, self._legs_period_ns * 1e-9, self._origin_ns, self._legs
        put, last, ndarray = self._put, self._legs_last, np.ndarray
        tol_m, tol_rad = self._legs_tolerance

        def due(t_s, x, y, z, a, b, c):
            """The log time of ``/legs`` for the pose ``(x, .., c)`` at ``t_s``, or None (not due, or not moved)."""
            if t_s < nxt[0]:
                return None
            nxt[0] = t_s + period - 1e-9
            p = last[0]
            if p is not None and (abs(x - p[0]) < tol_m and abs(y - p[1]) < tol_m and abs(z - p[2]) < tol_m
                                  and abs(a - p[3]) < tol_rad and abs(b - p[4]) < tol_rad
                                  and abs(c - p[5]) < tol_rad):
                return None  # not moved: the legs drawn last are still right
            last[0] = (x, y, z, a, b, c)
            return origin + round(t_s * 1e9)

        def write_with_legs(t_s, *values):
            write(t_s, *values)
            if values[i] is not None and t_s >= nxt[0]:
                h = values[i][0]
                ns = due(t_s, *(h.tolist() if h.__class__ is ndarray else np.asarray(h, float).reshape(6).tolist()))
                if ns is not None:
                    put("/legs", ns, legs.encode(ns, h))

        def block_with_legs(t_s, *values, extras=()):
            """``write.block`` with the ``/legs`` messages of the block's ticks among its extras (their
            platform joints computed in one call)."""
            got = []
            if values[i] is not None:
                t = np.asarray(t_s, float)
                hs = values[i][0]
                ts, rows = t.tolist(), hs.tolist()
                for j in range(int(np.searchsorted(t, nxt[0])), len(ts)):   # the ticks before are not due
                    if ts[j] >= nxt[0]:
                        ns = due(ts[j], *rows[j])
                        if ns is not None:
                            got.append((j, ns))
            if got:
                tops = legs.tops(np.asarray(hs)[[j for j, _ in got]])
                extras = [*extras, *((j, "/legs", ns, legs.encode_top(ns, top)) for (j, ns), top in zip(got, tops))]
            write.block(t_s, *values, extras=extras)

        write_with_legs.__doc__ = write.__doc__
        if getattr(write, "block", None) is not None:   # the same /legs a block at a time
            write_with_legs.block = block_with_legs
        return write_with_legs

    def log(self, topic: str, t_s: float, **fields) -> None:
        """Log one message on a pncli topic.

        Parameters
        ----------
        topic : str
            A topic of :data:`pncli.recorder.topics.SPEC` (not ``/tf`` or ``/contact``).
        t_s : float
            Device time, s; the message's ``log_time`` and ``publish_time`` and its
            ``t_s`` field.
        **fields
            Field values by name (arrays as any sequence or numpy array).

        Raises
        ------
        ValueError
            Unknown topic or field, value of the wrong type, negative time.
        """
        if topic == "/events":  # a foxglove.Log: log("/events", t_s, text=..., level=...)
            unknown = set(fields) - {"text", "level"}
            if unknown or not isinstance(fields.get("text"), str):
                raise ValueError(f"/events: fields text (str) and level, got {fields!r}")
            self.event(t_s, **fields)
            return
        codec = CODECS.get(topic)
        if codec is None:
            if topic in TYPES:
                raise ValueError(f"{topic} has a Foxglove schema; use log_pose / log_contact")
            topic_type(topic)  # raises with the list of topics
        try:
            data = codec.encode(t_s, **fields)
        except (TypeError, ValueError, OverflowError, struct.error) as e:
            raise ValueError(f"{topic}: {e}") from None
        self._put(topic, self._origin_ns + round(t_s * 1e9), data)

    def log_pose(self, t_s: float, h) -> None:
        """Log the platform pose on ``/tf`` (``foxglove.FrameTransform``, ``base`` -> ``platform``).

        Parameters
        ----------
        t_s : float
            Device time, s.
        h : array_like, shape (6,)
            Hand vector ``[x, y, z, roll, pitch, yaw]`` (m, rad); the translation is
            ``[x, y, z + centre_height_m]``, the rotation ``Rz(yaw) Ry(pitch) Rx(roll)``.
        """
        write = self._pose
        if write is None:
            write = self._pose = self.tick_writer([("/tf", ("h",))])
        write(t_s, (h,))

    def log_contact(self, t_s: float, point_m, force_N) -> None:
        """Log the finger contact on ``/contact`` as an arrow (``foxglove.SceneUpdate``).

        The update holds one entity ``contact`` in frame ``base`` with one
        ``ArrowPrimitive`` whose tip is at the contact point and which points along the
        force (length ``|force| * arrow_m_per_N``).  The exact values are kept in the
        entity's metadata under ``point_m`` and ``force_N`` (JSON lists).

        Parameters
        ----------
        t_s : float
            Device time, s.
        point_m : array_like, shape (3,)
            Contact point, base frame, m.
        force_N : array_like, shape (3,)
            Force applied to the platform, base frame, N.
        """
        _check_time(t_s)
        p = np.asarray(point_m, dtype=float).reshape(3)
        f = np.asarray(force_N, dtype=float).reshape(3)
        msg = self._contact
        if msg is None:  # one message, built once, refilled for every contact
            msg = self._contact = TYPES["/contact"].cls()
            ent = msg.entities.add()
            ent.frame_id = "base"
            ent.id = "contact"
            ent.metadata.add(key="point_m")
            ent.metadata.add(key="force_N")
            arrow = ent.arrows.add()
            arrow.head_diameter = 0.004
            arrow.shaft_diameter = 0.0015
            arrow.color.r, arrow.color.g, arrow.color.b, arrow.color.a = 0.9, 0.15, 0.1, 1.0
        ent = msg.entities[0]
        ns = self._origin_ns + round(t_s * 1e9)
        ent.timestamp.FromNanoseconds(ns)
        ent.metadata[0].value = json.dumps(p.tolist())
        ent.metadata[1].value = json.dumps(f.tolist())
        px, py, pz = p.tolist()
        fx, fy, fz = f.tolist()
        scale = self.arrow_m_per_N
        length = math.sqrt(fx * fx + fy * fy + fz * fz) * scale
        arrow = ent.arrows[0]
        pos = arrow.pose.position
        pos.x, pos.y, pos.z = px - fx * scale, py - fy * scale, pz - fz * scale
        ori = arrow.pose.orientation
        ori.x, ori.y, ori.z, ori.w = quat_from_x_to(f).tolist()
        head = min(0.3 * length, 0.004)
        arrow.head_length = head
        arrow.shaft_length = length - head
        self._put("/contact", ns, msg.SerializeToString())

    def event(self, t_s: float, text: str, level: str | None = None) -> None:
        """Log a text event on ``/events`` as a ``foxglove.Log`` (phase change, warning, abort reason).

        Parameters
        ----------
        t_s : float
            Device time, s; the log time is the record's origin plus it, and the message
            keeps it as ``file = "device_time_ms"``, ``line`` = device time in ms.
        text : str
            The message.
        level : {"debug", "info", "warning", "error", "fatal"}, optional
            Default ``warning`` for a text starting with ``aborted``, ``interrupted`` or
            ``warning``, else ``info``.
        """
        _check_time(t_s)
        text = str(text)
        if level is None:
            level = "warning" if text.lower().startswith(("aborted", "interrupted", "warning")) else "info"
        if level not in _LOG_LEVELS:
            raise ValueError(f"level must be one of {', '.join(_LOG_LEVELS)}, got {level!r}")
        ns = self._origin_ns + round(t_s * 1e9)
        msg = TYPES["/events"].cls(level=_LOG_LEVELS[level], message=text, name="pncli",
                                   file="device_time_ms", line=min(round(t_s * 1e3), 2**32 - 1))
        msg.timestamp.FromNanoseconds(ns)
        self._put("/events", ns, msg.SerializeToString())
        for listener in self.event_listeners:
            listener(t_s, text, level)

    def serve(self, host: str = "127.0.0.1", port: int = 8765):
        """Stream every message to Foxglove live as it is recorded (a WebSocket server on
        the recorder's context: ``ws://host:port``).

        A client that subscribes to ``/scene`` (written once, at the start) gets it again
        (so the record then holds it once more).  The server stops at :meth:`finish`.

        Returns
        -------
        foxglove.websocket.WebSocketServer
        """
        rec = self

        class _Listener:
            def on_subscribe(self, client, channel):
                if channel.topic == "/scene" and rec._legs is not None and not rec.finished:
                    ns = max(rec._last[0], rec._origin_ns)
                    rec._put("/scene", ns, fox_scene.static_scene(rec._legs.geom, ns))

        import foxglove
        self._drain()
        self._batch_ticks[0] = 4   # live: a batch every 40 ms of device time
        self._foxglove = foxglove
        self._context = foxglove.Context()
        for topic in self._channels:
            self._live_channel(topic)
        self._server = self._foxglove.start_server(name="pncli", host=host, port=int(port),
                                                   context=self._context, server_listener=_Listener())
        return self._server

