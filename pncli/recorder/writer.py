"""The MCAP writer: :class:`Recorder`.

One run = one MCAP file, chunked (zstd, ~256 KiB chunks) so that a writer killed with
SIGKILL loses at most the chunk it was filling.  The file is written without a user
space buffer: every finished chunk, metadata record and attachment reaches the
operating system at once.  Every channel is protobuf-encoded with its
``FileDescriptorSet`` embedded as the schema.  Time stamps (``log_time`` and
``publish_time``) are the device clock, ``t_s`` in ns.

See docs/record.md for the topics, the metadata records and the crash-safety rules.
"""

from __future__ import annotations

import datetime as _dt
import json
import contextlib
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from pncli import __version__
from pncli.recorder import metadata as md
from pncli.recorder.rotations import quat_from_x_to, rpy_to_quat
from pncli.recorder.schemas import TYPES, topic_type

__all__ = ["Recorder", "STATUSES", "RECORD_FORMAT", "DEFAULT_CHUNK_SIZE"]

#: Allowed final statuses of a run.
STATUSES = ("completed", "interrupted", "aborted")
#: Value of ``format`` in the ``run`` metadata record; readers check it.
RECORD_FORMAT = "pncli.record/1"
#: Uncompressed chunk size, bytes: a SIGKILL loses at most this much of the tail.
DEFAULT_CHUNK_SIZE = 256 * 1024

_MEDIA_TYPES = {".toml": "application/toml", ".json": "application/json",
                ".txt": "text/plain", ".csv": "text/csv", ".md": "text/markdown"}


#: Signals held back while the MCAP writer updates its state (a KeyboardInterrupt in the
#: middle of ``add_message`` would leave a message index pointing past the chunk data).
_DEFERRED = (signal.SIGINT, signal.SIGTERM)
#: Messages buffered before they are handed to the MCAP writer in one go.
_BATCH = 32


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


class _DirectFile:
    """A write-only file without a user space buffer (each write goes to the OS).

    The MCAP writer buffers messages in memory until a chunk is full and then writes
    the chunk in a few large writes, so this costs a handful of syscalls per chunk.
    """

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _ns(t_s: float) -> int:
    ns = round(float(t_s) * 1e9)
    if ns < 0 or not math.isfinite(t_s):
        raise ValueError(f"t_s must be finite and >= 0 (device clock), got {t_s!r}")
    return ns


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
                 compression: str = "zstd", arrow_m_per_N: float = 0.005):
        self.path = Path(path)
        self.centre_height_m = float(centre_height_m)
        self.arrow_m_per_N = float(arrow_m_per_N)
        #: Summary items used by :meth:`close` (callers may fill it as the run goes).
        self.summary: dict = {}
        self.finished = False
        self.status: str | None = None
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._pending: list[tuple] = []
        self._last_t_s = 0.0
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}.get(compression)
        if comp is None:
            raise ValueError(f"compression must be zstd, lz4 or none, got {compression!r}")
        meta = dict(metadata or {})
        run = dict(meta.pop("run", {}) or {})
        run.setdefault("format", RECORD_FORMAT)
        run.setdefault("pncli_version", __version__)
        run.setdefault("created_utc", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
        records = {"run": md.encode(run)}
        for name, record in meta.items():
            if name == "summary":
                raise ValueError("metadata record name 'summary' is reserved for finish()")
            if not isinstance(record, dict):
                raise TypeError(f"metadata record {name!r} must be a dict, got {type(record).__name__}")
            records[str(name)] = md.encode(record)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _DirectFile(self.path)
        self._writer = Writer(self._file, chunk_size=int(chunk_size), compression=comp)
        self._writer.start(profile="", library=f"pncli/{__version__}")
        for name, record in records.items():
            self._writer.add_metadata(name, record)
        now = time.time_ns()
        for name, data in (attachments or {}).items():
            if isinstance(data, str):
                data = data.encode("utf-8")
            media = _MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")
            self._writer.add_attachment(create_time=now, log_time=0, name=str(name),
                                        media_type=media, data=bytes(data))

    # -- channels -----------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            tt = topic_type(topic)
            with _signals_deferred():
                sid = self._writer.register_schema(tt.schema_name, "protobuf", tt.schema_data)
                cid = self._writer.register_channel(topic, "protobuf", sid)
            self._channels[topic] = cid
            self._seq[topic] = 0
        return cid

    def _drain(self) -> None:
        """Hand the pending messages to the MCAP writer (signals deferred)."""
        with _signals_deferred():
            pending, self._pending = self._pending, []
            add = self._writer.add_message
            for args in pending:
                add(*args)

    def _write(self, topic: str, ns: int, msg) -> None:
        if self.finished:
            raise RuntimeError(f"record {self.path} is already finished")
        cid = self._channel(topic)
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        # one append is atomic for a KeyboardInterrupt; the MCAP writer's update is not,
        # so messages go to it in batches with SIGINT/SIGTERM held back
        self._pending.append((cid, ns, msg.SerializeToString(), ns, seq))
        if len(self._pending) >= _BATCH:
            self._drain()
        self._last_t_s = max(self._last_t_s, ns * 1e-9)

    # -- logging ------------------------------------------------------------------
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
            Unknown topic or field, negative time.
        """
        tt = TYPES.get(topic)
        if tt is None or not tt.fields:
            if topic in TYPES:
                raise ValueError(f"{topic} has a Foxglove schema; use log_pose / log_contact")
            topic_type(topic)  # raises with the list of topics
        ns = _ns(t_s)
        for k, v in fields.items():  # upb copies lists much faster than numpy arrays
            if isinstance(v, np.ndarray):
                fields[k] = v.tolist()
            elif isinstance(v, np.generic):
                fields[k] = v.item()
        try:
            msg = tt.cls(t_s=float(t_s), **fields)
        except (ValueError, TypeError) as e:
            raise ValueError(f"{topic}: {e}") from None
        self._write(topic, ns, msg)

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
        ns = _ns(t_s)
        h = np.asarray(h, dtype=float).reshape(6)
        msg = TYPES["/tf"].cls()
        msg.timestamp.FromNanoseconds(ns)
        msg.parent_frame_id = "base"
        msg.child_frame_id = "platform"
        tr = msg.translation
        tr.x, tr.y, tr.z = float(h[0]), float(h[1]), float(h[2]) + self.centre_height_m
        q = rpy_to_quat(h[3], h[4], h[5])
        ro = msg.rotation
        ro.x, ro.y, ro.z, ro.w = (float(v) for v in q)
        self._write("/tf", ns, msg)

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
        ns = _ns(t_s)
        p = np.asarray(point_m, dtype=float).reshape(3)
        f = np.asarray(force_N, dtype=float).reshape(3)
        length = float(np.linalg.norm(f)) * self.arrow_m_per_N
        tail = p - f * self.arrow_m_per_N
        msg = TYPES["/contact"].cls()
        ent = msg.entities.add()
        ent.timestamp.FromNanoseconds(ns)
        ent.frame_id = "base"
        ent.id = "contact"
        ent.metadata.add(key="point_m", value=json.dumps(p.tolist()))
        ent.metadata.add(key="force_N", value=json.dumps(f.tolist()))
        arrow = ent.arrows.add()
        pos = arrow.pose.position
        pos.x, pos.y, pos.z = (float(v) for v in tail)
        ori = arrow.pose.orientation
        ori.x, ori.y, ori.z, ori.w = (float(v) for v in quat_from_x_to(f))
        head = min(0.3 * length, 0.004)
        arrow.head_length = head
        arrow.shaft_length = length - head
        arrow.head_diameter = 0.004
        arrow.shaft_diameter = 0.0015
        arrow.color.r, arrow.color.g, arrow.color.b, arrow.color.a = 0.9, 0.15, 0.1, 1.0
        self._write("/contact", ns, msg)

    def event(self, t_s: float, text: str) -> None:
        """Log a text event on ``/events`` (phase change, warning, abort reason)."""
        self.log("/events", t_s, text=str(text))

    def flush(self) -> None:
        """Close the chunk being filled and hand it to the OS (costs compression ratio)."""
        if not self.finished:
            self._drain()
            with _signals_deferred():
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
        self.finished = True
        self.status = status
        record = dict(self.summary)
        record.update(summary or {})
        record["status"] = status
        record["reason"] = str(reason)
        record.setdefault("end_t_s", self._last_t_s)
        record.setdefault("message_counts", dict(self._seq))
        try:
            self._drain()
            with _signals_deferred():
                self._writer.flush()  # the last chunk goes before the summary record
                self._writer.add_metadata("summary", md.encode(record))
                self._writer.finish()
                try:
                    self._file.fsync()
                except OSError:
                    pass
        finally:
            self._file.close()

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

    def __del__(self):  # a forgotten recorder still closes its file descriptor
        f = getattr(self, "_file", None)
        if f is not None and not getattr(self, "finished", True):
            f.close()
