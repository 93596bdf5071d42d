"""The MCAP writer: :class:`Recorder`.

One run = one MCAP file, chunked (zstd, ~256 KiB chunks) so that a writer killed with
SIGKILL loses at most the chunk it was filling.  Every channel is protobuf-encoded
with its ``FileDescriptorSet`` embedded as the schema.  Time stamps (``log_time`` and
``publish_time``) are wall-clock UTC: the record's start (``log_time_origin_ns`` of the
``run`` metadata record, taken when the :class:`Recorder` is made) plus the device time
``t_s`` the pncli messages carry; the reader gives device time back.

How a message is written, and why it is cheap (about 4 us a message in the simulated
tick loop, against ~20 with the protobuf runtime and the pure-Python ``mcap`` writer;
see docs/record.md for the measurements):

- the per-tick messages (pncli topics, ``/tf``) are encoded to protobuf bytes by
  :mod:`pncli.recorder.wire` (generated from the message descriptors; arrays go as
  their own bytes) instead of being built with the protobuf runtime (3-6 us each);
- a loop that logs the same topics every tick makes a :meth:`Recorder.tick_writer`:
  one call per tick, values as tuples (no dict), the time checked once, every
  message encoded by one generated function;
- the MCAP file is written by the Rust MCAP writer of ``foxglove-sdk`` (chunking,
  compression, message indexes, summary section): one call per message, 0.5-2 us,
  instead of ~10-20 us in the pure-Python ``mcap`` writer.

The file is an unbuffered ``io.FileIO``: each finished chunk, metadata record and
attachment reaches the operating system at once, and, since its methods are C code,
no Python code (so no ``KeyboardInterrupt``) can run while the Rust writer updates
its state: every message is written whole or not at all.

See docs/record.md for the topics, the metadata records, the crash-safety rules and
the cost.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import logging
import math
import os
import re
import signal
import struct
import threading
import time
import weakref
from functools import partial
from pathlib import Path

import numpy as np

from pncli import __version__
from pncli.recorder import batch as _batch
from pncli.recorder import fox_scene
from pncli.recorder import metadata as md
from pncli.recorder import wire
from pncli.recorder.mcapfile import McapFile, frame_message
from pncli.recorder.rotations import quat_from_x_to
from pncli.recorder.scene import geometry_from_metadata
from pncli.recorder.schemas import TYPES, topic_type
from pncli.recorder.topics import array_length

__all__ = ["Recorder", "STATUSES", "RECORD_FORMAT", "DEFAULT_CHUNK_SIZE"]

#: Allowed final statuses of a run.
STATUSES = ("completed", "interrupted", "aborted")
#: Value of ``format`` in the ``run`` metadata record; readers check it.  ``/2``: log
#: times wall clock (``log_time_origin_ns`` + device time), ``/events`` a ``foxglove.Log``,
#: ``/scene`` and ``/legs``; ``/1``: log times the device clock, ``/events`` a ``pncli.Event``.
RECORD_FORMAT = "pncli.record/2"
#: Device time between two ``/legs`` messages, s (25 Hz).
LEGS_PERIOD_S = 0.04
#: A ``/legs`` message is skipped while the pose moved by less than this since the
#: last one: m (x, y, z), rad (roll, pitch, yaw); 0.1 mm and 0.06 deg do not show.
LEGS_TOLERANCE = (1e-4, 1e-3)
_LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
#: Uncompressed chunk size, bytes: a SIGKILL loses at most this much of the tail.
DEFAULT_CHUNK_SIZE = 256 * 1024
#: zstd level of the chunks (level 1: 1.4x faster than the default 3, 1 % larger files).
ZSTD_LEVEL = 1

_MEDIA_TYPES = {".toml": "application/toml", ".json": "application/json",
                ".txt": "text/plain", ".csv": "text/csv", ".md": "text/markdown"}

#: Signals held back while the record is finalised (flush, summary, footer).
_DEFERRED = (signal.SIGINT, signal.SIGTERM)

_NDARRAY = np.ndarray
_T_MAX = wire.T_MAX_S


@contextlib.contextmanager
def _signals_deferred():
    """Hold back Python-level SIGINT/SIGTERM handlers until the block is done.

    Python runs signal handlers in the main thread only, between bytecodes; inside the
    block a handler that just notes the signal replaces the installed one, which is
    called once the block is over (so ``KeyboardInterrupt`` is raised after it).  In
    other threads there is nothing to defer.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    old = {}
    for sig in _DEFERRED:
        handler = signal.getsignal(sig)
        if callable(handler):
            old[sig] = signal.signal(sig, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(caught):
            old[sig](sig, None)


class _WriteFailureWatch(logging.Handler):
    """Notes a failed write of the MCAP writer on every live :class:`Recorder`.

    The Rust writer of ``foxglove-sdk`` does not raise from ``log``: a failed write
    (a full disk) is reported once through Python's ``logging`` (logger ``foxglove``),
    then every later message as ``AttemptedWriteAfterFailure``.  This handler turns the
    first report into :attr:`Recorder.write_failure` (which the tick loop checks) and
    keeps the thousands of repeats off the terminal; other warnings of the SDK go to
    stderr as one ``warning:`` line each.
    """

    def __init__(self):
        super().__init__(logging.WARNING)
        self.recorders: weakref.WeakSet = weakref.WeakSet()

    def emit(self, record) -> None:
        try:
            msg = record.getMessage()
        except Exception:  # noqa: BLE001 - a logging handler must not raise
            return
        if "McapError" not in msg and "MCAP error" not in msg:
            import sys
            print(f"warning: foxglove: {msg}", file=sys.stderr)
            return
        if "AttemptedWriteAfterFailure" in msg:
            why = "a write to the record failed"
        else:
            m = re.search(r"OSError\((\d+), '([^']*)'\)", msg)
            why = f"{m.group(2)} (errno {m.group(1)})" if m else msg.split(":", 1)[-1].strip()[:200]
        for rec in list(self.recorders):
            if rec.write_failure is None and not rec.finished:
                rec.write_failure = why


_WATCH = _WriteFailureWatch()
_FG_LOGGER = logging.getLogger("foxglove")
_FG_LOGGER.addHandler(_WATCH)
_FG_LOGGER.propagate = False


def _bad_time(t_s) -> ValueError:
    return ValueError(f"t_s must be finite and in [0, {_T_MAX:g}) s (device clock), got {t_s!r}")


class _RecordFile:
    """The record's file: an unbuffered ``io.FileIO`` handed to the MCAP writer.

    :meth:`close` is what a crash does: nothing more reaches the file (its descriptor
    is pointed at ``/dev/null``), which keeps what was written so far; the MCAP writer
    may go on "writing" (e.g. a footer when it is garbage collected) into the void.
    """

    def __init__(self, path: Path):
        self.raw = open(path, "wb", buffering=0)  # noqa: SIM115 - closed by finish/close

    def fsync(self) -> None:
        os.fsync(self.raw.fileno())

    def close(self) -> None:
        """Stop the record where it is (no footer, no summary), as if the writer died."""
        if self.raw.closed:
            return
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, self.raw.fileno())
        finally:
            os.close(null)

    def finalised(self) -> None:
        """Close the file after the MCAP writer finished it."""
        try:
            self.fsync()
        except OSError:
            pass
        self.raw.close()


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


class Recorder:
    """Write one run to an MCAP file.

    Parameters
    ----------
    path : str or Path
        Output file (parent directories are created; an existing file is replaced).
    metadata : dict of str to dict
        One MCAP metadata record per key; each value a dict whose non-``str`` values are
        stored as JSON (see :mod:`pncli.recorder.metadata`).  The record ``run`` is always
        written: the given one, completed with ``format``, ``pncli_version`` and
        ``created_utc`` when absent.  Readers refuse an MCAP without it.
    attachments : dict of str to bytes or str, optional
        Files to embed, e.g. ``{"experiment.toml": b"..."}`` (``str`` is UTF-8 encoded).
    centre_height_m : float, optional
        Height of the compliance centre above the base frame origin at ``h = 0``, m;
        added to ``z`` in :meth:`log_pose`.
    chunk_size : int, optional
        Uncompressed chunk size in bytes (default 256 KiB).
    compression : {"zstd", "lz4", "none"}, optional
        Chunk compression (default zstd).
    arrow_m_per_N : float, optional
        Length of the ``/contact`` arrow per newton of force, m/N (default 5 mm/N).
    legs_period_s : float, optional
        Device time between two ``/legs`` messages, s (default 40 ms); 0 logs them with
        every pose.  ``/scene`` and ``/legs`` are written only when ``metadata`` has a
        usable ``geometry`` record.
    legs_tolerance : (float, float), optional
        ``/legs`` is not written while the pose moved by less than this (m, rad) since
        the last ``/legs`` (default 0.1 mm, 1 mrad); (0, 0) writes every period.
    time_origin_ns : int, optional
        Log time of device time 0, ns since the Unix epoch (default: now, wall clock).

    Notes
    -----
    Use as a context manager: leaving the block normally finishes with status
    ``completed`` (unless :meth:`finish` was called), ``KeyboardInterrupt`` or
    ``SystemExit`` finish with ``interrupted``, any other exception with ``aborted``
    and the exception text as reason; the exception is re-raised.  Not thread safe:
    call it from one thread.
    """

    def __init__(self, path, metadata: dict | None = None, attachments: dict | None = None, *,
                 centre_height_m: float = 0.0, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: str = "zstd", arrow_m_per_N: float = 0.005,
                 legs_period_s: float = LEGS_PERIOD_S, legs_tolerance=LEGS_TOLERANCE,
                 time_origin_ns: int | None = None):
        self.path = Path(path)
        self.centre_height_m = float(centre_height_m)
        self.arrow_m_per_N = float(arrow_m_per_N)
        #: Summary items used by :meth:`close` (callers may fill it as the run goes).
        self.summary: dict = {}
        #: Why writing the record failed (a full disk), None while every write succeeded.
        self.write_failure: str | None = None
        self.finished = False
        self.status: str | None = None
        #: topic -> [message count, log function of its channel, None until it exists]
        self._slots: dict[str, list] = {}
        #: topic -> its channel, created at the topic's first message
        self._channels: dict = {}
        self._last = [0]  # largest log time so far, ns
        self._pose = None  # the /tf writer of log_pose, once bound
        self._contact = None
        #: Callables ``f(t_s, text, level)`` told of every event (e.g. a live view).
        self.event_listeners: list = []
        self._server = None
        #: ``[the batch of a tick writer holding ticks not written yet, or None]``
        self._active: list = [None]
        #: ``[ticks per batch]`` (fewer while serving Foxglove live)
        self._batch_ticks = [_batch.BATCH_TICKS]
        self._origin_ns = int(time.time_ns() if time_origin_ns is None else time_origin_ns)
        self._last[0] = self._origin_ns
        comp = {"zstd": "zstd", "lz4": "lz4", "none": ""}
        if compression not in comp:
            raise ValueError(f"compression must be zstd, lz4 or none, got {compression!r}")
        meta = dict(metadata or {})
        run = dict(meta.pop("run", {}) or {})
        run.setdefault("format", RECORD_FORMAT)
        run.setdefault("pncli_version", __version__)
        run.setdefault("created_utc", _dt.datetime.fromtimestamp(
            self._origin_ns * 1e-9, _dt.timezone.utc).isoformat(timespec="seconds"))
        run["log_time_origin_ns"] = self._origin_ns
        records = {"run": md.encode(run)}
        for name, record in meta.items():
            if name == "summary":
                raise ValueError("metadata record name 'summary' is reserved for finish()")
            if not isinstance(record, dict):
                raise TypeError(f"metadata record {name!r} must be a dict, got {type(record).__name__}")
            records[str(name)] = md.encode(record)
        geom = geometry_from_metadata(meta)
        self._legs = None if geom is None else fox_scene.LegsEncoder(geom, self.centre_height_m)
        self._legs_period_ns = round(float(legs_period_s) * 1e9)
        self._legs_next = [0.0]  # device time of the next /legs message, s
        self._legs_last = [None]  # the pose of the last /legs message
        self._legs_tolerance = (float(legs_tolerance[0]), float(legs_tolerance[1]))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._foxglove = None      # the foxglove module, once serving live
        self._context = None
        self._fg_logs: dict = {}   # topic -> the live channel's log function, while serving
        self._fg_channels: list = []
        self._file = _RecordFile(self.path)
        _WATCH.recorders.add(self)
        try:
            self._writer = McapFile(self._file.raw, chunk_size, comp[compression], ZSTD_LEVEL,
                                    library=f"pncli/{__version__} (numpy-batched MCAP writer)")
            for name, record in records.items():
                self._writer.metadata(name, record or {md.JSON_KEYS: "[]"})
            now = time.time_ns()
            for name, data in (attachments or {}).items():
                if isinstance(data, str):
                    data = data.encode("utf-8")
                media = _MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")
                self._writer.attach(log_time=0, create_time=now, name=str(name), media_type=media,
                                    data=bytes(data))
            self._note_failure()
            if geom is not None:
                self._put("/scene", self._origin_ns, fox_scene.static_scene(geom, self._origin_ns))
        except BaseException:
            self._file.close()
            raise

    # -- channels -----------------------------------------------------------------
    def _slot(self, topic: str) -> list:
        """``[message count, log function]`` of ``topic`` (see :attr:`_slots`)."""
        slot = self._slots.get(topic)
        if slot is None:
            slot = self._slots[topic] = [0, None]
        return slot

    def _open(self, topic: str):
        """Register the channel of ``topic`` (its first message); its log function
        ``log(data, ns)`` (one message, framed at once; the count is the caller's)."""
        if self.finished:
            raise RuntimeError(f"record {self.path} is already finished")
        tt = topic_type(topic)
        slot = self._slot(topic)
        with _signals_deferred():
            cid = self._channels[topic] = self._writer.add_channel(topic, tt.schema_name, tt.schema_data)
            if self._context is not None:
                self._live_channel(topic)
            log = slot[1] = partial(self._log_one, topic, cid, slot)
        return log

    def _log_one(self, topic: str, cid: int, slot: list, data: bytes, ns: int) -> None:
        self._writer.add_one(cid, ns, frame_message(cid, slot[0], ns, data))
        live = self._fg_logs.get(topic)
        if live is not None:
            live(data, ns)
        self._note_failure()

    def _channel(self, topic: str):
        """``(channel id, slot)`` of ``topic``, the channel registered at its first message."""
        slot = self._slot(topic)
        if slot[1] is None:
            self._open(topic)
        return self._channels[topic], slot

    def _live_channel(self, topic: str) -> None:
        tt = topic_type(topic)
        fg = self._foxglove
        ch = fg.Channel(topic, message_encoding="protobuf", context=self._context,
                        schema=fg.Schema(name=tt.schema_name, encoding="protobuf", data=tt.schema_data))
        self._fg_logs[topic] = ch.base.log
        self._fg_channels.append(ch)

    def _note_failure(self) -> None:
        if self._writer.failure is not None and self.write_failure is None and not self.finished:
            self.write_failure = self._writer.failure

    def _tick_codec(self, topic: str):
        """The codec :meth:`tick_writer` composes for ``topic``."""
        if topic == "/tf":
            return wire.PoseCodec(self.centre_height_m)
        codec = CODECS.get(topic)
        if not isinstance(codec, wire.FlatCodec):
            topic_type(topic)  # raises for an unknown topic
            raise ValueError(f"{topic} has no fast encoder; log it with log or log_contact")
        return codec

    def _put(self, topic: str, ns: int, data: bytes) -> None:
        b = self._active[0]
        if b is not None and b.rows:   # after the ticks it followed
            b.extras.append((len(b.rows), topic, ns, data))
            return
        slot = self._slot(topic)
        log = slot[1] or self._open(topic)
        if ns > self._last[0]:
            self._last[0] = ns
        # count first, with no call before the write: a KeyboardInterrupt (raised only
        # after a call returns) cannot fall between them
        slot[0] += 1
        log(data, ns)

    # -- logging ------------------------------------------------------------------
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
        direct = wire.tick_writer(parts, self._last, self._origin_ns)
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

        return _batch.batch_writer(parts, encoders, b, self._origin_ns, switch, self._drain, slow,
                                   self._batch_ticks, active)

    def _drain(self) -> None:
        """Encode and write the ticks buffered (and what was logged between them), in order."""
        b = self._active[0]
        if b is None or not (b.rows or b.extras):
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
        nxt, period, origin, encode = self._legs_next, self._legs_period_ns * 1e-9, self._origin_ns, self._legs.encode
        put, last, ndarray = self._put, self._legs_last, np.ndarray
        tol_m, tol_rad = self._legs_tolerance

        def write_with_legs(t_s, *values):
            write(t_s, *values)
            if t_s >= nxt[0] and values[i] is not None:
                nxt[0] = t_s + period - 1e-9
                h = values[i][0]
                x, y, z, a, b, c = h.tolist() if h.__class__ is ndarray else np.asarray(h, float).reshape(6).tolist()
                p = last[0]
                if p is not None and (abs(x - p[0]) < tol_m and abs(y - p[1]) < tol_m and abs(z - p[2]) < tol_m
                                      and abs(a - p[3]) < tol_rad and abs(b - p[4]) < tol_rad
                                      and abs(c - p[5]) < tol_rad):
                    return  # not moved: the legs drawn last are still right
                last[0] = (x, y, z, a, b, c)
                ns = origin + round(t_s * 1e9)
                put("/legs", ns, encode(ns, h))
        write_with_legs.__doc__ = write.__doc__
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
        try:
            ok = 0.0 <= t_s < _T_MAX
        except TypeError:
            ok = False
        if not ok:
            raise _bad_time(t_s)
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
        try:
            ok = 0.0 <= t_s < _T_MAX
        except TypeError:
            ok = False
        if not ok:
            raise _bad_time(t_s)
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

    def flush(self) -> None:
        """Close the chunk being filled and hand it to the OS (costs compression ratio).

        Everything logged so far is then readable by ``open_record``.
        """
        if not self.finished:
            self._drain()
            self._writer.flush()
            self._writer.sync()
            self._note_failure()

    # -- finishing ----------------------------------------------------------------
    def finish(self, summary: dict | None = None, status: str = "completed", reason: str = "") -> None:
        """Write the ``summary`` metadata record and close the file properly.

        Parameters
        ----------
        summary : dict, optional
            Run summary (JSON-able values); merged over :attr:`summary`.
        status : {"completed", "interrupted", "aborted"}
        reason : str
            Why the run ended that way ("" when completed).

        Notes
        -----
        Idempotent: calls after the first do nothing.  The record holds the summary
        items plus ``status``, ``reason``, ``end_t_s`` (last logged device time) and
        ``message_counts`` (topic -> count).
        """
        if self.finished:
            return
        if status not in STATUSES:
            raise ValueError(f"status must be one of {', '.join(STATUSES)}, got {status!r}")
        done = False
        try:
            with _signals_deferred():
                self._drain()   # the ticks buffered go first
                self._active[0] = None   # a tick writer called from now on raises (switch)
                self.finished = True
                self.status = status
                for slot in self._slots.values():
                    slot[1] = None  # a writer called from now on raises (_open)
                record = dict(self.summary)
                record.update(summary or {})
                record["status"] = status
                record["reason"] = str(reason)
                record.setdefault("end_t_s", (self._last[0] - self._origin_ns) * 1e-9)
                record.setdefault("message_counts", {t: s[0] for t, s in self._slots.items() if s[0]})
                encoded = md.encode(record)
                self._writer.flush()  # the last chunk goes before the summary record
                self._writer.metadata("summary", encoded)
                self._writer.finish()
                done = self._writer.failure is None
                for channel in self._fg_channels:
                    channel.close()
        finally:
            if self._server is not None:
                server, self._server = self._server, None
                server.stop()
            if done:
                self._file.finalised()
            else:
                self._file.close()   # into /dev/null from now on: the record stays as it is
                self._writer.failure = self._writer.failure or "finished after a failure"

    def close(self) -> None:
        """Finish with :attr:`summary` and status ``completed`` if not finished yet."""
        self.finish()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc is None:
            self.finish()
        elif isinstance(exc, (KeyboardInterrupt, SystemExit)):
            self.finish(status="interrupted", reason=str(exc) or exc_type.__name__)
        else:
            self.finish(status="aborted", reason=str(exc) or exc_type.__name__)
        return False

    def __del__(self):  # a forgotten recorder: the record stays as a crash leaves it
        f = getattr(self, "_file", None)
        if f is not None and not getattr(self, "finished", True):
            try:
                f.close()
            except Exception:  # noqa: BLE001 - interpreter shutdown
                pass
