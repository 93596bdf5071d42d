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
the cost.  The recorder is three rooms: this module (the file, the channels, finishing),
:mod:`pncli.recorder.writer_log` (the logging methods, :class:`~pncli.recorder.writer_log.MessageLog`)
and :mod:`pncli.recorder.writer_file` (signals, write failures, the file a crash leaves).
"""

from __future__ import annotations

import datetime as _dt
import time
from pathlib import Path

import numpy as np

from pncli import __version__
from pncli.recorder import fox_scene
from pncli.recorder import metadata as md
from pncli.recorder import wire
from pncli.recorder.scene import geometry_from_metadata
from pncli.recorder.schemas import topic_type
from pncli.recorder.writer_file import _WATCH, _RecordFile, _signals_deferred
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
#: Uncompressed chunk size, bytes: a SIGKILL loses at most this much of the tail.
DEFAULT_CHUNK_SIZE = 256 * 1024
#: zstd level of the chunks (level 1: 1.4x faster than the default 3, 1 % larger files).
ZSTD_LEVEL = 1

_MEDIA_TYPES = {".toml": "application/toml", ".json": "application/json",
                ".txt": "text/plain", ".csv": "text/csv", ".md": "text/markdown"}

_NDARRAY = np.ndarray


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
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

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
        self._origin_ns = int(time.time_ns() if time_origin_ns is None else time_origin_ns)
        self._last[0] = self._origin_ns
        comp = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}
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
        self._foxglove = foxglove
        self._file = _RecordFile(self.path)
        _WATCH.recorders.add(self)
        try:
            self._context = foxglove.Context()
            options = MCAPWriteOptions(
                compression=comp[compression], chunk_size=int(chunk_size), profile="",
                compression_level=ZSTD_LEVEL if compression == "zstd" else 0,
                compression_threads=0, disable_seeking=True)
            self._writer = foxglove.open_mcap(self._file.raw, context=self._context,
                                              writer_options=options)
            for name, record in records.items():
                # the MCAP writer skips an empty record: keep it (it decodes to {})
                self._writer.write_metadata(name, record or {md.JSON_KEYS: "[]"})
            now = time.time_ns()
            for name, data in (attachments or {}).items():
                if isinstance(data, str):
                    data = data.encode("utf-8")
                media = _MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")
                self._writer.attach(log_time=0, create_time=now, name=str(name), media_type=media,
                                    data=bytes(data))
            self._writer.flush()  # the metadata and attachments reach the OS before any data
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
        """Create the channel of ``topic`` (its first message); its log function."""
        if self.finished:
            raise RuntimeError(f"record {self.path} is already finished")
        tt = topic_type(topic)
        fg = self._foxglove
        with _signals_deferred():
            ch = self._channels[topic] = fg.Channel(
                topic, message_encoding="protobuf", context=self._context,
                schema=fg.Schema(name=tt.schema_name, encoding="protobuf", data=tt.schema_data))
            log = self._slot(topic)[1] = ch.base.log
        return log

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
        slot = self._slot(topic)
        log = slot[1] or self._open(topic)
        if ns > self._last[0]:
            self._last[0] = ns
        # count first, with no call before the write: a KeyboardInterrupt (raised only
        # after a call returns) cannot fall between them
        slot[0] += 1
        log(data, ns)

    def flush(self) -> None:
        """Close the chunk being filled and hand it to the OS (costs compression ratio).

        Everything logged so far is then readable by ``open_record``.
        """
        if not self.finished:
            self._writer.flush()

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
                self._writer.write_metadata("summary", encoded)
                self._writer.close()
                done = True
                for channel in self._channels.values():
                    channel.close()
        finally:
            if self._server is not None:
                server, self._server = self._server, None
                server.stop()
            if done:
                self._file.finalised()
            else:
                self._file.close()
                try:  # into /dev/null now: the writer is spent, and says nothing at exit
                    self._writer.close()
                except Exception:  # noqa: BLE001 - a failed writer refuses to close
                    pass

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
