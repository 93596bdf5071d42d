"""Finalise a record whose writer died: :func:`recover`.

The complete chunks of a truncated record are rewritten into a new, finalised MCAP
(indexes, summary section, footer) with the same metadata records, attachments,
schemas, channels and messages, plus a ``summary`` record with status
``interrupted`` and reason ``"recovered after the writer died"``.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from mcap.writer import CompressionType, Writer

from pncli.errors import PncliError
from pncli.recorder import metadata as md
from pncli.recorder.scan import scan
from pncli.recorder.writer import DEFAULT_CHUNK_SIZE

__all__ = ["recover", "RECOVERED_REASON"]

#: ``reason`` written in the summary of a recovered record.
RECOVERED_REASON = "recovered after the writer died"


def recover(path, out=None) -> Path:
    """Rewrite a truncated record into a valid, finalised MCAP.

    Parameters
    ----------
    path : str or Path
        The truncated record.
    out : str or Path, optional
        Where to write the recovered record.  By default the record is replaced in
        place and the damaged original kept next to it as ``<name>.truncated``.

    Returns
    -------
    Path
        The finalised record.  A record that is already finalised is left alone (and
        copied to ``out`` if given).

    Raises
    ------
    PncliError
        Missing file, not an MCAP file, not a pncli record.
    """
    path = Path(path)
    s = scan(path)
    if not any(m.name == "run" for m in s.metadata):
        raise PncliError(f"not a pncli record (no 'run' metadata record): {path}")
    if s.complete:
        if out is not None and Path(out).resolve() != path.resolve():
            shutil.copyfile(path, out)
            return Path(out)
        return path
    target = Path(out) if out is not None else path
    tmp = target.with_name(target.name + ".recovering")
    try:
        _rewrite(s, tmp)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    if out is None:
        os.replace(path, path.with_name(path.name + ".truncated"))
    os.replace(tmp, target)
    return target


def _rewrite(s, tmp: Path) -> None:
    library = (s.header.library if s.header else "") + " (recovered by pncli)"
    with open(tmp, "wb") as f:
        w = Writer(f, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.ZSTD)
        w.start(profile=s.header.profile if s.header else "", library=library.strip())
        for rec in s.metadata:
            if rec.name != "summary":
                w.add_metadata(rec.name, dict(rec.metadata))
        for a in s.attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        schema_ids = {sid: w.register_schema(sc.name, sc.encoding, sc.data)
                      for sid, sc in s.schemas.items()}
        channel_ids, counts = {}, {}
        for cid, ch in s.channels.items():
            channel_ids[cid] = w.register_channel(ch.topic, ch.message_encoding,
                                                  schema_ids.get(ch.schema_id, 0), dict(ch.metadata))
        end_ns = 0
        origin_ns = md.time_origin_ns(md.decode(dict(next(r for r in s.metadata if r.name == "run").metadata)))
        for m in s.iter_messages():
            if m.channel_id not in channel_ids:
                continue
            w.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
            topic = s.channels[m.channel_id].topic
            counts[topic] = counts.get(topic, 0) + 1
            end_ns = max(end_ns, m.log_time)
        w.flush()  # the last chunk goes before the summary record
        w.add_metadata("summary", md.encode(recovered_summary(s, (end_ns - origin_ns) if end_ns else 0, counts)))
        w.finish()
        f.flush()
        os.fsync(f.fileno())


def recovered_summary(s, end_ns: int, counts: dict) -> dict:
    """The summary of a recovered record.

    A record that kept the writer's own ``summary`` record (a finished run whose index,
    summary section or footer was lost) keeps it, status and metrics included; only a
    record whose writer died before finishing is marked ``interrupted``.
    """
    written = [m for m in s.metadata if m.name == "summary"]
    if written:
        rec = md.decode(dict(written[-1].metadata))
        rec["recovered"] = True
        rec["recovered_from"] = s.problem
        rec["message_counts"] = counts
        return rec
    return {"status": "interrupted", "reason": RECOVERED_REASON, "end_t_s": end_ns * 1e-9,
            "message_counts": counts, "recovered": True, "recovered_from": s.problem}
