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
- the tick writer buffers ticks and encodes a batch of them in one compiled call
  (:mod:`pncli.recorder.batch`), and :mod:`pncli.recorder.mcapfile` writes the MCAP file
  (chunks, message indexes, summary section) a chunk at a time, not a call per message.

The file is an unbuffered ``io.FileIO``: each finished chunk, metadata record and
attachment reaches the operating system at once (docs/record.md: what a crash loses).

The logging methods are :class:`~pncli.recorder.writer_log.MessageLog`'s, what keeps the
file whole :mod:`pncli.recorder.writer_file`'s.

See docs/record.md for the topics, the metadata records, the crash-safety rules and
the cost.
"""

from __future__ import annotations

import datetime as _dt
import time
from functools import partial
from pathlib import Path


from pncli import __version__
from pncli.recorder import batch as _batch
from pncli.recorder import fox_scene
from pncli.recorder import metadata as md
from pncli.recorder import wire
from pncli.recorder.mcapfile import McapFile, frame_message
from pncli.recorder.scene import geometry_from_metadata
from pncli.recorder.schemas import topic_type
from pncli.errors import signals_deferred as _signals_deferred
from pncli.recorder.writer_file import _WATCH, _RecordFile
from pncli.recorder.writer_log import CODECS, MessageLog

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



class Recorder(MessageLog):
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
        if b is not None and b.n:   # after the ticks it followed
            b.extras.append((b.n, topic, ns, data))
            return
        slot = self._slot(topic)
        log = slot[1] or self._open(topic)
        if ns > self._last[0]:
            self._last[0] = ns
        # the slot's count numbers the messages (their MCAP sequence); what the file holds is
        # counted by the MCAP file itself, where the message is logged in one step
        slot[0] += 1
        log(data, ns)

    # -- logging ------------------------------------------------------------------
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
                self._writer.flush()  # the last chunk goes before the summary record
                # what the file holds, counted where a message is logged in one step (McapFile.add_one)
                record.setdefault("message_counts", self._writer.message_counts())
                encoded = md.encode(record)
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
