"""A tolerant, sequential MCAP scanner: reads every complete record, stops at damage.

The reader and :func:`pncli.recorder.recover.recover` use it instead of the seeking
reader of the ``mcap`` package so that a file without a footer (a writer killed with
SIGKILL, a full disk, a power cut) yields every complete chunk instead of an error.
Each record's length is checked against the file size before it is parsed, and each
chunk's CRC is checked before its messages are kept, so a half-written chunk is
dropped as a whole.  A damaged chunk in the middle of the file (flipped bytes) is
skipped and the scan goes on with the next record: every intact chunk after it is
read; the scan is then not ``complete`` (``pncli logs recover`` rewrites the file
without the damaged chunk).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata,
                          Schema)
from mcap.stream_reader import get_chunk_data_stream

from pncli.errors import PncliError

__all__ = ["MAGIC", "ChunkRef", "Scan", "scan"]

#: The 8 bytes every MCAP file starts (and ends) with.
MAGIC = b"\x89MCAP0\r\n"

_PARSERS = {
    Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read, Opcode.METADATA: Metadata.read, Opcode.ATTACHMENT: Attachment.read,
    Opcode.DATA_END: DataEnd.read, Opcode.FOOTER: Footer.read,
}


@dataclass
class ChunkRef:
    """Where a complete chunk is (its record, from its opcode) and what it holds.

    Attributes
    ----------
    offset, length : int
        The chunk record's first byte in the file and its length with the 9-byte
        record header.
    counts : dict of int to [int, int, int]
        Channel id -> number of its messages in the chunk, their earliest and latest
        log time, ns.
    """

    offset: int
    length: int
    counts: dict


@dataclass
class Scan:
    """What a scan found.

    Messages are not kept: the scan notes where each complete chunk is and how many
    messages of each channel it holds (:attr:`chunk_refs`), and :meth:`iter_messages`
    reads them back from the file chunk by chunk, so that reading a record takes the
    memory of one chunk whatever the record's length.

    Attributes
    ----------
    path : Path
    header : mcap.records.Header or None
    schemas, channels : dict of int to record
        By id (the summary section's repeated copies are merged).
    chunk_refs : list of ChunkRef
        The complete chunks, in file order.
    loose : list of mcap.records.Message
        Messages outside chunks (none in a pncli record), in file order.
    counts : dict of int to int
        Channel id -> number of messages (chunks and loose).
    metadata : list of mcap.records.Metadata
    attachments : list of mcap.records.Attachment
    complete : bool
        A footer was reached (the file was finalised).
    problem : str
        Why the scan stopped early ("" when complete).
    chunks : int
        Number of complete chunks read.
    damaged_chunks : int
        Chunks skipped because their content was damaged (CRC, decompression).
    """

    path: Path | None = None
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunk_refs: list[ChunkRef] = field(default_factory=list)
    loose: list[Message] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    complete: bool = False
    problem: str = ""
    chunks: int = 0
    damaged_chunks: int = 0

    @property
    def message_count(self) -> int:
        """Messages in the complete chunks and outside chunks."""
        return sum(self.counts.values())

    def iter_chunks(self, channel_ids=None):
        """Yield, per complete chunk holding a message of ``channel_ids`` (None: any) and
        then for the loose messages, the list of its messages of those channels (file order)."""
        want = None if channel_ids is None else frozenset(channel_ids)
        with open(self.path, "rb") as f:
            for ref in self.chunk_refs:
                if want is not None and not any(c in want for c in ref.counts):
                    continue
                f.seek(ref.offset)
                data = f.read(ref.length)
                body = _chunk_body(Chunk.read(ReadDataStream(BytesIO(memoryview(data)[9:]))))
                msgs = [m for m in _chunk_records(body, None, want) if isinstance(m, Message)]
                if msgs:
                    yield msgs
        loose = [m for m in self.loose if want is None or m.channel_id in want]
        if loose:
            yield loose

    def iter_messages(self, channel_ids=None):
        """Every message of ``channel_ids`` (None: all), in file order, read chunk by chunk."""
        for msgs in self.iter_chunks(channel_ids):
            yield from msgs


_OPCODES = frozenset(int(o) for o in Opcode)
_MESSAGE_HEAD = struct.Struct("<HIQQ")   # channel id, sequence, log time, publish time


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"opcode-{opcode:#x}"


def _chunk_body(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed, CRC checked (raises when damaged)."""
    stream, n = get_chunk_data_stream(chunk, validate_crc=True)
    return stream.read(n)


def _chunk_records(body: bytes, index, want=None):
    """The records of a decompressed chunk: its schemas and channels, and the Message
    objects of the channels in ``want`` (None: every channel; an empty set: none).

    ``index``: a dict channel id -> [count, earliest, latest log time] to fill, or None.
    """
    pos, n, out = 0, len(body), []
    unpack = _MESSAGE_HEAD.unpack_from
    keep_all = want is None
    while pos + 9 <= n:
        opcode = body[pos]
        length = int.from_bytes(body[pos + 1:pos + 9], "little")
        start, end = pos + 9, pos + 9 + length
        if end > n:
            raise ValueError("chunk record runs past the chunk's end")
        if opcode == 0x05:   # Opcode.MESSAGE
            cid, seq, log_time, publish_time = unpack(body, start)
            if keep_all or cid in want:
                out.append(Message(channel_id=cid, sequence=seq, log_time=log_time, publish_time=publish_time,
                                   data=body[start + 22:end]))
            if index is not None:
                c = index.get(cid)
                if c is None:
                    index[cid] = [1, log_time, log_time]
                else:
                    c[0] += 1
                    if log_time < c[1]:
                        c[1] = log_time
                    elif log_time > c[2]:
                        c[2] = log_time
        elif opcode == Opcode.SCHEMA:
            out.append(Schema.read(ReadDataStream(BytesIO(body[start:end]))))
        elif opcode == Opcode.CHANNEL:
            out.append(Channel.read(ReadDataStream(BytesIO(body[start:end]))))
        pos = end
    return out


def _read_at(f, pos: int, n: int) -> bytes:
    f.seek(pos)
    return f.read(n)


def scan(path, messages: bool = True) -> Scan:
    """Read every complete record of an MCAP file (one record in memory at a time).

    Parameters
    ----------
    path : str or Path
    messages : bool
        Decompress chunks (checking them) and keep schemas, channels and where the
        messages are (default).  False skips them (fast: header, metadata,
        attachments and completeness only).

    Returns
    -------
    Scan

    Raises
    ------
    PncliError
        The file does not exist, is not a regular file, or does not start with the
        MCAP magic.
    """
    path = Path(path)
    if not path.exists():
        raise PncliError(f"no such file: {path}")
    if not path.is_file():
        raise PncliError(f"not a file: {path}")
    with open(path, "rb") as f:
        n = os.fstat(f.fileno()).st_size
        if f.read(8) != MAGIC:
            raise PncliError(f"not an MCAP file: {path}")
        return _scan(f, n, path, messages)


def _scan(f, n: int, path: Path, messages: bool) -> Scan:
    out = Scan(path=path)
    pos = 8
    while True:
        if pos >= n:
            out.problem = f"file ends after {pos} bytes without a footer"
            break
        if pos + 9 > n:
            out.problem = f"file ends inside a record header at byte {pos}"
            break
        head = _read_at(f, pos, 9)
        opcode = head[0]
        length = int.from_bytes(head[1:9], "little")
        end = pos + 9 + length
        if end > n:
            out.problem = f"file ends inside a {_opname(opcode)} record at byte {pos}"
            break
        rec, inner, counts = None, None, {}
        try:
            wanted = messages if opcode in (Opcode.CHUNK, Opcode.MESSAGE) else \
                (opcode in _PARSERS and (messages or opcode not in (Opcode.SCHEMA, Opcode.CHANNEL)))
            if wanted:
                body = f.read(length)
                if opcode == Opcode.CHUNK:
                    chunk = Chunk.read(ReadDataStream(BytesIO(body)))
                    inner = _chunk_records(_chunk_body(chunk), counts, frozenset())
                elif opcode == Opcode.MESSAGE:
                    rec = Message.read(ReadDataStream(BytesIO(body)), length)
                else:
                    rec = _PARSERS[opcode](ReadDataStream(BytesIO(body)))
        except Exception as e:  # damaged record: keep what came before it
            nxt = _read_at(f, end, 1) if end < n else b""
            if opcode == Opcode.CHUNK and (end == n or (nxt and nxt[0] in _OPCODES)):
                # the chunk's frame is intact, its content is not: skip it, read on
                out.damaged_chunks += 1
                if not out.problem:
                    out.problem = f"damaged chunk at byte {pos} skipped: {e}"
                pos = end
                continue
            out.problem = f"unreadable {_opname(opcode)} record at byte {pos}: {e}"
            break
        at = pos
        pos = end
        if inner is not None:
            out.chunks += 1
            for r in inner:
                if isinstance(r, Schema):
                    out.schemas[r.id] = r
                elif isinstance(r, Channel):
                    out.channels[r.id] = r
            if counts:
                out.chunk_refs.append(ChunkRef(at, end - at, counts))
                for cid, c in counts.items():
                    out.counts[cid] = out.counts.get(cid, 0) + c[0]
        elif isinstance(rec, Header):
            out.header = rec
        elif isinstance(rec, Metadata):
            out.metadata.append(rec)
        elif isinstance(rec, Attachment):
            out.attachments.append(rec)
        elif isinstance(rec, Footer):
            magic = _read_at(f, pos, 8) == MAGIC
            out.complete = magic and not out.damaged_chunks
            if not magic:
                out.problem = "file ends without the closing magic"
            break
        elif isinstance(rec, Message):
            out.loose.append(rec)
            out.counts[rec.channel_id] = out.counts.get(rec.channel_id, 0) + 1
        elif isinstance(rec, Schema):
            out.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            out.channels[rec.id] = rec
    return out
