"""The record writer process: protobuf encoding and MCAP writing, off the run's thread.

:class:`pncli.recorder.writer.Recorder` starts this file as a separate Python process
(``python -S -P sink.py PARENT_PID``) and feeds it through a pipe.  The run's thread
only packs the logged numbers into small binary records (see
:mod:`pncli.recorder.writer`); this process turns them into protobuf messages (the
same generated classes, built from the same ``FileDescriptorSet`` s the record
embeds) and writes them with the MCAP writer of ``foxglove-sdk`` (Rust: chunking,
zstd/lz4 compression, message indexes, summary section).

The module imports nothing from pncli and nothing heavy at import time, so the
process starts in well under 0.1 s: everything it needs (schemas, record layouts,
metadata records, attachments) arrives in the first frame.

Protocol (all integers native byte order): the parent sends frames
``[kind: u8][length: u32][payload]`` on this process's stdin:

``I`` init (pickled dict, always first), ``M`` a batch of records, ``F`` flush
(finish the chunk being filled and hand everything to the OS), ``S`` statistics
(message counts per topic, last log time), ``E`` end (the encoded ``summary``
metadata record, pickled: written after the last chunk, then the file is finalised).
``I``, ``F``, ``S`` and ``E`` are answered on stdout by ``K`` (ok, pickled result)
or ``X`` (error text, then the process exits).

Crash safety: this process writes to the file only while its parent lives.  If the
parent dies (SIGKILL, crash) or closes the pipe without ``E``, it exits at once
without writing anything more (no footer), so the record ends with the complete
chunks written so far, exactly as if the run had written them itself; ``recover``
finalises it.  It runs in its own session, so a Ctrl-C at the terminal reaches only
the run, which then finalises the record through ``E``.
"""

from __future__ import annotations

import math
import os
import pickle
import select
import struct
import sys
import traceback

#: Frame header: kind (1 byte), payload length (4 bytes).
FRAME = struct.Struct("=BI")
INIT, MESSAGES, FLUSH, STATS, END = b"I"[0], b"M"[0], b"F"[0], b"S"[0], b"E"[0]
OK, ERROR = b"K"[0], b"X"[0]
#: Environment variable carrying the parent's ``sys.path`` (JSON list).
PATH_ENV = "PNCLI_SINK_PATH"

_STDIN, _STDOUT = 0, 1
#: Every record starts with its topic index.
_INDEX = struct.Struct("=H")


def rpy_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Quaternion ``(x, y, z, w)`` of ``Rz(yaw) Ry(pitch) Rx(roll)`` (scalar version of
    :func:`pncli.recorder.rotations.rpy_to_quat`)."""
    hr, hp, hy = roll / 2, pitch / 2, yaw / 2
    cr, sr, cp, sp = math.cos(hr), math.sin(hr), math.cos(hp), math.sin(hp)
    cy, sy = math.cos(hy), math.sin(hy)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def quat_from_x_to(vx: float, vy: float, vz: float) -> tuple[float, float, float, float]:
    """Shortest-arc quaternion turning ``+x`` onto ``v`` (scalar version of
    :func:`pncli.recorder.rotations.quat_from_x_to`)."""
    n = math.sqrt(vx * vx + vy * vy + vz * vz)
    if n == 0.0 or not math.isfinite(n):
        return (0.0, 0.0, 0.0, 1.0)
    ux, uy, uz = vx / n, vy / n, vz / n
    w = 1.0 + ux
    if w < 1e-12:
        return (0.0, 0.0, 1.0, 0.0)
    qn = math.sqrt(uz * uz + uy * uy + w * w)
    return (0.0, -uz / qn, uy / qn, w / qn)


class _File:
    """Write-only file for the MCAP writer: no user-space buffer, and no write at all
    once the parent process is gone (the record then keeps what was written)."""

    def __init__(self, fd: int, parent: int):
        self.fd, self.parent, self.pos = fd, parent, 0

    def write(self, data) -> int:
        if os.getppid() != self.parent:
            os._exit(0)
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
            self.pos += n
        return len(data)

    def seek(self, offset: int, whence: int = 0) -> int:
        # the writer runs with disable_seeking: it only asks where it is
        if (whence == 1 and offset == 0) or (whence == 0 and offset == self.pos):
            return self.pos
        raise OSError("the record file is written sequentially")

    def flush(self) -> None:
        pass


class _Sink:
    """State of the writer process (one record)."""

    def __init__(self, cfg: dict, parent: int):
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions
        from google.protobuf import descriptor_pb2, message_factory

        self._foxglove = foxglove
        self.fd = cfg["fd"]
        self.file = _File(self.fd, parent)
        self.centre_height_m = cfg["centre_height_m"]
        self.arrow_m_per_N = cfg["arrow_m_per_N"]
        comp = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}[cfg["compression"]]
        self.ctx = foxglove.Context()
        self.writer = foxglove.open_mcap(self.file, context=self.ctx, writer_options=MCAPWriteOptions(
            compression=comp, chunk_size=cfg["chunk_size"], profile="", disable_seeking=True,
            compression_threads=0))
        for name, record in cfg["metadata"]:
            self.writer.write_metadata(name, record)
        for name, media_type, data, create_time in cfg["attachments"]:
            self.writer.attach(log_time=0, create_time=create_time, name=name,
                               media_type=media_type, data=data)
        self.writer.flush()  # metadata and attachments reach the OS before any data
        self.topics = []     # by index: [topic, schema name, schema data, decoder, log or None]
        for t in cfg["topics"]:
            fds = descriptor_pb2.FileDescriptorSet.FromString(t["schema_data"])
            cls = message_factory.GetMessages(list(fds.file))[t["schema_name"]]
            self.topics.append([t["topic"], t["schema_name"], t["schema_data"],
                                self._decoder(t, cls), None])
        self.counts: dict[str, int] = {}
        self.last_ns = 0

    # -- records -> protobuf --------------------------------------------------------
    def _decoder(self, t: dict, cls):
        """Function ``(buffer, offset) -> (t_s, serialized message, next offset)``."""
        head = struct.Struct(t["format"])
        if t["kind"] == "tf":
            centre = self.centre_height_m

            def tf(buf, off):
                _, t_s, x, y, z, roll, pitch, yaw = head.unpack_from(buf, off)
                msg = cls()
                msg.timestamp.FromNanoseconds(round(t_s * 1e9))
                msg.parent_frame_id = "base"
                msg.child_frame_id = "platform"
                tr = msg.translation
                tr.x, tr.y, tr.z = x, y, z + centre
                ro = msg.rotation
                ro.x, ro.y, ro.z, ro.w = rpy_to_quat(roll, pitch, yaw)
                return t_s, msg.SerializeToString(), off + head.size
            return tf
        if t["kind"] == "contact":
            scale = self.arrow_m_per_N
            import json

            def contact(buf, off):
                _, t_s, px, py, pz, fx, fy, fz = head.unpack_from(buf, off)
                length = math.sqrt(fx * fx + fy * fy + fz * fz) * scale
                msg = cls()
                ent = msg.entities.add()
                ent.timestamp.FromNanoseconds(round(t_s * 1e9))
                ent.frame_id = "base"
                ent.id = "contact"
                ent.metadata.add(key="point_m", value=json.dumps([px, py, pz]))
                ent.metadata.add(key="force_N", value=json.dumps([fx, fy, fz]))
                arrow = ent.arrows.add()
                pos = arrow.pose.position
                pos.x, pos.y, pos.z = px - fx * scale, py - fy * scale, pz - fz * scale
                ori = arrow.pose.orientation
                ori.x, ori.y, ori.z, ori.w = quat_from_x_to(fx, fy, fz)
                tip = min(0.3 * length, 0.004)
                arrow.head_length = tip
                arrow.shaft_length = length - tip
                arrow.head_diameter = 0.004
                arrow.shaft_diameter = 0.0015
                arrow.color.r, arrow.color.g, arrow.color.b, arrow.color.a = 0.9, 0.15, 0.1, 1.0
                return t_s, msg.SerializeToString(), off + head.size
            return contact
        scalars, arrays, strings = t["scalars"], t["arrays"], t["strings"]
        n_s, n_a = 2 + len(scalars), 2 + len(scalars) + len(arrays)
        doubles: dict[int, struct.Struct] = {}

        def fields(buf, off):
            v = head.unpack_from(buf, off)
            off += head.size
            kw = dict(zip(scalars, v[2:n_s]))
            kw["t_s"] = v[1]
            for name, n in zip(arrays, v[n_s:n_a]):
                s = doubles.get(n)
                if s is None:
                    s = doubles[n] = struct.Struct(f"={n}d")
                kw[name] = s.unpack_from(buf, off)
                off += s.size
            for name, n in zip(strings, v[n_a:]):
                kw[name] = str(buf[off:off + n], "utf-8")
                off += n
            return v[1], cls(**kw).SerializeToString(), off
        return fields

    def messages(self, buf: bytearray) -> None:
        """Encode and write one batch of records."""
        off, end = 0, len(buf)
        topics, counts, index = self.topics, self.counts, _INDEX.unpack_from
        while off < end:
            entry = topics[index(buf, off)[0]]
            t_s, data, off = entry[3](buf, off)
            ns = round(t_s * 1e9)
            log = entry[4]
            if log is None:
                log = entry[4] = self._channel(entry)
            log(data, ns)
            topic = entry[0]
            counts[topic] = counts.get(topic, 0) + 1
            if ns > self.last_ns:
                self.last_ns = ns

    def _channel(self, entry):
        fg = self._foxglove
        ch = fg.Channel(entry[0], message_encoding="protobuf", context=self.ctx,
                        schema=fg.Schema(name=entry[1], encoding="protobuf", data=entry[2]))
        entry.append(ch)  # keep it alive
        return ch.base.log

    def end(self, summary: dict) -> None:
        self.writer.flush()  # the last chunk goes before the summary record
        self.writer.write_metadata("summary", summary)
        self.writer.close()
        try:
            os.fsync(self.fd)
        except OSError:
            pass
        os.close(self.fd)


def _reply(kind: int, payload: bytes = b"") -> None:
    data = memoryview(FRAME.pack(kind, len(payload)) + payload)
    while data:
        data = data[os.write(_STDOUT, data):]


def _frames(parent: int):
    """Yield ``(kind, payload)`` from stdin; exit when the parent is gone."""
    buf = bytearray()
    head = FRAME.size
    while True:
        ready, _, _ = select.select([_STDIN], [], [], 1.0)
        if not ready:
            if os.getppid() != parent:
                os._exit(0)
            continue
        chunk = os.read(_STDIN, 1 << 20)
        if not chunk:  # the parent died or gave up without finishing: write nothing more
            os._exit(0)
        buf += chunk
        start = 0
        while len(buf) - start >= head:
            kind, n = FRAME.unpack_from(buf, start)
            if len(buf) - start - head < n:
                break
            yield kind, buf[start + head:start + head + n]  # a copy: buf may then shrink
            start += head + n
        if start:
            del buf[:start]


def main(argv: list[str]) -> None:
    parent = int(argv[1])
    sink = None
    try:
        for kind, payload in _frames(parent):
            if kind == MESSAGES:
                sink.messages(payload)
            elif kind == INIT:
                sink = _Sink(pickle.loads(payload), parent)
                _reply(OK)
            elif kind == FLUSH:
                sink.writer.flush()
                _reply(OK)
            elif kind == STATS:
                _reply(OK, pickle.dumps((dict(sink.counts), sink.last_ns)))
            elif kind == END:
                sink.end(pickle.loads(payload))
                _reply(OK)
                break
            else:
                raise ValueError(f"unknown frame kind {kind!r}")
    except BaseException:  # noqa: BLE001 - report, then leave the record as it is
        try:
            _reply(ERROR, traceback.format_exc().encode())
        finally:
            os._exit(1)
    os._exit(0)


if __name__ == "__main__":
    sys.path[:0] = __import__("json").loads(os.environ.get(PATH_ENV, "[]"))
    main(sys.argv)
