"""The record's MCAP file, written whole chunks at a time: :class:`McapFile`.

The recorder encodes the messages of a batch of ticks, framed as MCAP message records
and in tick order, with numpy (:mod:`pncli.recorder.batch`), and hands them here as one
``bytes`` with their channels, log times and offsets; this class adds them to the chunk
being filled and, once it holds ``chunk_size`` bytes, compresses it (zstd level 1, lz4
or none) and writes the chunk record followed by its message indexes in one ``write``
call.  Schema and channel records go into the chunk before the first message of their
channel (as the ``mcap`` writers do); the summary section repeats them and holds the
statistics, the chunk, attachment and metadata indexes and the summary offsets; then
the footer.  Every other record (header, metadata, attachments) is written at once.

The file is an unbuffered ``io.FileIO``, so each write reaches the operating system
immediately.  A failed write (a full disk: ``OSError``) is not raised: it is noted in
:attr:`McapFile.failure` (the recorder's ``write_failure``) and nothing more is written,
so that the record stays what was written before, a prefix that ``pncli logs recover``
makes whole.  The records are those of the MCAP specification; the ``mcap`` package
serialises the ones written once (:mod:`mcap.records`).

A single message (:meth:`McapFile.add_one`) is logged by one step, a list append, and
everything that counts it (its offset in the chunk, the statistics, the chunk's time
range) is derived from that list later, with SIGINT and SIGTERM held back
(:func:`pncli.errors.signals_deferred`), as is every change of the chunk being filled
and its hand-over: a ``KeyboardInterrupt`` can arrive between any two steps of plain
Python, and one between "in the chunk" and "counted" would leave the statistics one
message short of the data.
"""

from __future__ import annotations

import queue
import struct
import threading
import zlib

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, ChunkIndex, DataEnd, Footer, Header, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)

from pncli.errors import signals_deferred

__all__ = ["McapFile", "MAGIC", "frame_message"]

MAGIC = b"\x89MCAP0\r\n"
_MSG_HEAD = struct.Struct("<BQHIQQ")   # opcode, record length, channel, sequence, log time, publish time


def frame_message(channel_id: int, sequence: int, log_time: int, data: bytes) -> bytes:
    """One MCAP message record (publish time = log time)."""
    return _MSG_HEAD.pack(0x05, 22 + len(data), channel_id, sequence & 0xFFFFFFFF, log_time, log_time) + data


def _record(rec) -> bytes:
    b = RecordBuilder()
    rec.write(b)
    return b.end()


class McapFile:
    """Writes one MCAP file to ``raw`` (an unbuffered binary file).

    Parameters
    ----------
    raw : io.FileIO
    chunk_size : int
        Uncompressed bytes after which the chunk being filled is written.
    compression : {"zstd", "lz4", ""}
    zstd_level : int
    library : str
        The header's library field.
    """

    def __init__(self, raw, chunk_size: int, compression: str, zstd_level: int = 1, library: str = ""):
        self.raw = raw
        self.chunk_size = int(chunk_size)
        self.compression = compression
        if compression == "zstd":
            import zstandard
            self._compress = zstandard.ZstdCompressor(level=zstd_level).compress
        elif compression == "lz4":
            import lz4.frame
            self._compress = lz4.frame.compress
        else:
            self._compress = None
        #: Why a write failed (an ``OSError``), None while every write succeeded.
        self.failure: str | None = None
        self.pos = 0
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._pending_defs: list[bytes] = []     # schema/channel records for the next chunk
        self._parts: list[bytes] = []            # the chunk being filled
        self._size = 0
        self._index: list = []                   # (channel ids, log times, offsets) arrays of the chunk
        self._one: list = []                     # (channel id, log time, record) of single messages, not yet in _parts
        self._one_size = 0                       # their bytes (for when to write the chunk)
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._start: int | None = None
        self._end = 0
        self._chunks = 0
        self._jobs: queue.Queue = queue.Queue(maxsize=1)
        self._thread: threading.Thread | None = None
        self._write(MAGIC + _record(Header(profile="", library=library)))

    # -- writing ------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        """Write all of ``data``; a failure is noted and ends writing."""
        if self.failure is not None:
            return
        view = memoryview(data)
        try:
            while view:
                n = self.raw.write(view)
                if not n:
                    raise OSError("write returned 0")
                view = view[n:]
                self.pos += n
        except OSError as exc:
            self.failure = f"{exc.strerror or exc} (errno {exc.errno})" if exc.errno else str(exc)

    def metadata(self, name: str, record: dict) -> None:
        """A metadata record, written at once (not in a chunk), after the chunks handed over."""
        self.sync()
        data = _record(Metadata(name=name, metadata=record))
        self._metadata_indexes.append(MetadataIndex(offset=self.pos, length=len(data), name=name))
        self._write(data)

    def attach(self, log_time: int, create_time: int, name: str, media_type: str, data: bytes) -> None:
        """An attachment record, written at once, after the chunks handed over."""
        self.sync()
        rec = _record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                 media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=self.pos, length=len(rec), create_time=create_time, log_time=log_time,
            data_size=len(data), name=name, media_type=media_type))
        self._write(rec)

    def add_channel(self, topic: str, schema_name: str, schema_data: bytes) -> int:
        """Register a protobuf channel (its schema and channel records go into the next
        chunk, before its first message); its id."""
        sid = len(self.schemas) + 1
        self.schemas[sid] = Schema(id=sid, name=schema_name, encoding="protobuf", data=schema_data)
        cid = len(self.channels) + 1
        self.channels[cid] = Channel(id=cid, schema_id=sid, topic=topic, message_encoding="protobuf", metadata={})
        self._pending_defs.append(_record(self.schemas[sid]) + _record(self.channels[cid]))
        return cid

    def add(self, body: bytes, channel_ids: np.ndarray, log_times: np.ndarray, offsets: np.ndarray) -> None:
        """Message records (framed) for the chunk being filled: ``offsets`` where each starts in ``body``.

        The chunk being filled is written first if ``body`` would take it beyond ``chunk_size``.
        The caller holds SIGINT and SIGTERM back (the recorder's batches are written so).
        """
        self._settle_one()
        if self._size and self._size + len(body) > self.chunk_size:
            self.flush()
        self._append(body, np.asarray(channel_ids, dtype=np.int64), np.asarray(log_times, dtype=np.int64),
                     np.asarray(offsets, dtype=np.int64))
        if self._size >= self.chunk_size:
            self.flush()

    def _append(self, body: bytes, cids, times, offsets) -> None:
        """``body``'s records (channels ``cids``, log times ``times``, starting at ``offsets`` in
        it) into the chunk being filled, after the definitions pending; counted."""
        if self._pending_defs:
            defs = b"".join(self._pending_defs)
            self._pending_defs = []
            self._parts.append(defs)
            self._size += len(defs)
        self._parts.append(body)
        self._index.append((cids, times, offsets + self._size))
        self._size += len(body)
        if len(times):
            lo, hi = int(times.min()), int(times.max())
            self._start = lo if self._start is None else min(self._start, lo)
            self._end = max(self._end, hi)
            for cid, k in zip(*np.unique(cids, return_counts=True)):
                self._counts[int(cid)] = self._counts.get(int(cid), 0) + int(k)

    def add_one(self, channel_id: int, log_time: int, record: bytes) -> None:
        """One framed message record (:func:`frame_message`) for the chunk being filled.

        The append to :attr:`_one` is the one step that logs it (the module docstring says why).
        """
        self._one.append((channel_id, log_time, record))
        self._one_size += len(record)
        if self._size + self._one_size >= self.chunk_size:
            self.flush()

    def _settle_one(self) -> None:
        """The single messages logged since the last call into the chunk being filled, in order
        (called with SIGINT and SIGTERM held back)."""
        if not self._one:
            return
        one, self._one, self._one_size = self._one, [], 0
        c, t, records = zip(*one)
        sizes = np.fromiter((len(r) for r in records), dtype=np.int64, count=len(records))
        offsets = np.concatenate(([0], np.cumsum(sizes[:-1])))
        self._append(b"".join(records), np.array(c, dtype=np.int64), np.array(t, dtype=np.int64), offsets)

    def flush(self) -> None:
        """Hand the chunk being filled (if it holds a message) to the compressing thread.

        The chunk is compressed and written, followed by its message indexes, by one
        thread beside the caller (zstd releases the GIL: on a machine with a free core
        the compression costs the tick loop nothing); at most one chunk waits for it.
        """
        with signals_deferred():
            self._settle_one()
            if not self._index:
                return
            body = b"".join(self._parts)
            cids = np.concatenate([c for c, _, _ in self._index])
            times = np.concatenate([t for _, t, _ in self._index]).astype(np.uint64)
            offs = np.concatenate([o for _, _, o in self._index]).astype(np.uint64)
            self._parts, self._index, self._size = [], [], 0
            self._chunks += 1
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="pncli-mcap-chunks", daemon=True)
                self._thread.start()
            self._jobs.put((body, cids, times, offs))

    def message_counts(self) -> dict[str, int]:
        """Topic -> messages in the file so far (those handed over by :meth:`flush`, and the chunk
        being filled)."""
        with signals_deferred():
            self._settle_one()
        return {self.channels[cid].topic: k for cid, k in self._counts.items() if k}

    def sync(self) -> None:
        """Wait until every chunk handed over is written."""
        if self._thread is not None:
            self._jobs.join()

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:   # finished: the thread ends
                self._jobs.task_done()
                return
            try:
                self._write_chunk(*job)
            except Exception as exc:  # noqa: BLE001 - noted, as a failed write
                if self.failure is None:
                    self.failure = f"{type(exc).__name__}: {exc}"
            finally:
                self._jobs.task_done()

    def _write_chunk(self, body: bytes, cids, times, offs) -> None:
        start, end = int(times.min()), int(times.max())
        data = self._compress(body) if self._compress is not None else body
        comp = self.compression.encode()
        chunk = (struct.pack("<BQQQQII", Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + len(data),
                             start, end, len(body), zlib.crc32(body), len(comp))
                 + comp + struct.pack("<Q", len(data)) + data)
        chunk_at = self.pos
        indexes, index_offsets, at = [], {}, chunk_at + len(chunk)
        for cid in np.unique(cids).tolist():
            sel = cids == cid
            pairs = np.empty((int(sel.sum()), 2), dtype="<u8")
            pairs[:, 0], pairs[:, 1] = times[sel], offs[sel]
            order = np.argsort(pairs[:, 0], kind="stable")
            entries = pairs[order].tobytes()
            rec = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(entries), cid, len(entries)) + entries
            index_offsets[cid] = at
            at += len(rec)
            indexes.append(rec)
        tail = b"".join(indexes)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_at, chunk_length=len(chunk),
            message_index_offsets=index_offsets, message_index_length=len(tail), compression=self.compression,
            compressed_size=len(data), uncompressed_size=len(body)))
        self._write(chunk + tail)   # one write: the chunk and its indexes reach the OS together

    def finish(self) -> None:
        """The last chunk, the data end, the summary section and the footer."""
        self.flush()
        self.sync()
        if self._thread is not None:
            self._jobs.put(None)
            self._thread.join()
            self._thread = None
        self._write(_record(DataEnd(data_section_crc=0)))
        start = self.pos
        groups = []
        for opcode, recs in ((Opcode.SCHEMA, list(self.schemas.values())),
                             (Opcode.CHANNEL, list(self.channels.values())),
                             (Opcode.STATISTICS, [Statistics(
                                 message_count=sum(self._counts.values()), schema_count=len(self.schemas),
                                 channel_count=len(self.channels), attachment_count=len(self._attachment_indexes),
                                 metadata_count=len(self._metadata_indexes), chunk_count=self._chunks,
                                 message_start_time=self._start or 0, message_end_time=self._end,
                                 channel_message_counts=dict(self._counts))]),
                             (Opcode.CHUNK_INDEX, self._chunk_indexes),
                             (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
                             (Opcode.METADATA_INDEX, self._metadata_indexes)):
            data = b"".join(_record(r) for r in recs)
            if data:
                groups.append((opcode, data))
        summary, offsets, at = [], [], start
        for opcode, data in groups:
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=at, group_length=len(data)))
            summary.append(data)
            at += len(data)
        offset_start = at
        summary_data = b"".join(summary) + b"".join(_record(o) for o in offsets)
        crc = zlib.crc32(summary_data)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, start if summary_data else 0,
                                     offset_start), crc)
        footer = _record(Footer(summary_start=start if summary_data else 0, summary_offset_start=offset_start,
                                summary_crc=crc))
        self._write(summary_data + footer + MAGIC)
