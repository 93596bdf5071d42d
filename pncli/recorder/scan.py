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

from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata,
                          Schema)
from mcap.stream_reader import breakup_chunk

from pncli.errors import PncliError

__all__ = ["MAGIC", "Scan", "scan"]

#: The 8 bytes every MCAP file starts (and ends) with.
MAGIC = b"\x89MCAP0\r\n"

_PARSERS = {
    Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read, Opcode.METADATA: Metadata.read, Opcode.ATTACHMENT: Attachment.read,
    Opcode.DATA_END: DataEnd.read, Opcode.FOOTER: Footer.read,
}


@dataclass
class Scan:
    """What a scan found.

    Attributes
    ----------
    header : mcap.records.Header or None
    schemas, channels : dict of int to record
        By id (the summary section's repeated copies are merged).
    messages : list of mcap.records.Message
        In file order.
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

    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    complete: bool = False
    problem: str = ""
    chunks: int = 0
    damaged_chunks: int = 0


_OPCODES = frozenset(int(o) for o in Opcode)


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"opcode-{opcode:#x}"


def _keep(out: Scan, rec) -> None:
    if isinstance(rec, Message):
        out.messages.append(rec)
    elif isinstance(rec, Schema):
        out.schemas[rec.id] = rec
    elif isinstance(rec, Channel):
        out.channels[rec.id] = rec


def scan(path, messages: bool = True) -> Scan:
    """Read every complete record of an MCAP file.

    Parameters
    ----------
    path : str or Path
    messages : bool
        Decompress chunks and keep schemas, channels and messages (default).  False
        skips them (fast: header, metadata, attachments and completeness only).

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
    data = path.read_bytes()
    if data[:8] != MAGIC:
        raise PncliError(f"not an MCAP file: {path}")
    out = Scan()
    n, pos = len(data), 8
    while True:
        if pos >= n:
            out.problem = f"file ends after {pos} bytes without a footer"
            break
        if pos + 9 > n:
            out.problem = f"file ends inside a record header at byte {pos}"
            break
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        start, end = pos + 9, pos + 9 + length
        if end > n:
            out.problem = f"file ends inside a {_opname(opcode)} record at byte {pos}"
            break
        rec, inner = None, None
        try:
            if opcode == Opcode.CHUNK:
                inner = (breakup_chunk(Chunk.read(ReadDataStream(BytesIO(data[start:end]))),
                                       validate_crc=True) if messages else [])
            elif opcode == Opcode.MESSAGE:
                if messages:
                    rec = Message.read(ReadDataStream(BytesIO(data[start:end])), length)
            elif opcode in _PARSERS and (messages or opcode not in (Opcode.SCHEMA, Opcode.CHANNEL)):
                rec = _PARSERS[opcode](ReadDataStream(BytesIO(data[start:end])))
        except Exception as e:  # damaged record: keep what came before it
            if opcode == Opcode.CHUNK and (end == n or (end < n and data[end] in _OPCODES)):
                # the chunk's frame is intact, its content is not: skip it, read on
                out.damaged_chunks += 1
                if not out.problem:
                    out.problem = f"damaged chunk at byte {pos} skipped: {e}"
                pos = end
                continue
            out.problem = f"unreadable {_opname(opcode)} record at byte {pos}: {e}"
            break
        pos = end
        if inner is not None:
            out.chunks += 1
            for r in inner:
                _keep(out, r)
        elif isinstance(rec, Header):
            out.header = rec
        elif isinstance(rec, Metadata):
            out.metadata.append(rec)
        elif isinstance(rec, Attachment):
            out.attachments.append(rec)
        elif isinstance(rec, Footer):
            out.complete = data[pos:pos + 8] == MAGIC and not out.damaged_chunks
            if data[pos:pos + 8] != MAGIC:
                out.problem = "file ends without the closing magic"
            break
        elif rec is not None:
            _keep(out, rec)
    return out
