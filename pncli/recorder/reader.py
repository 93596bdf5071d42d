"""Reading a record back: :func:`open_record` and :class:`RecordReader`.

The file is scanned once, one record in memory at a time (see
:mod:`pncli.recorder.scan`), noting where each chunk is and what it holds; a topic's
messages are read back from the file chunk by chunk when asked for and decoded with the
schema embedded in the file (not pncli's own types), so a record stays readable after
the spec changes, and reading it takes memory for one chunk and the columns asked for,
not for the whole record: :meth:`RecordReader.blocks` streams a topic's columns a chunk
at a time (bounded memory for any length of run), :meth:`RecordReader.table` gathers them.
"""

from __future__ import annotations

import re
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd
from mcap_protobuf.decoder import DecoderFactory

from pncli.errors import PncliError
from pncli.recorder import metadata as md
from pncli.recorder.scan import scan
from pncli.recorder.tables import empty_table, messages_to_table
from pncli.recorder.topics import TOPICS

__all__ = ["RecordReader", "open_record"]


class RecordReader:
    """A pncli record opened for reading (use :func:`open_record`).

    Attributes
    ----------
    path : Path
    truncated : bool
        The file has no footer (the writer died); every complete chunk was read.
    warning : str
        One line explaining the truncation ("" when not truncated).
    metadata : dict of str to dict
        Every metadata record by name, decoded (see :mod:`pncli.recorder.metadata`).
    summary : dict or None
        The ``summary`` record (with ``status`` and ``reason``), None if the writer died.
    status : str
        ``completed``, ``interrupted`` or ``aborted`` from the summary; ``truncated``
        when there is no summary record.
    attachments : dict of str to bytes
    library : str
        The writer library named in the MCAP header.
    """

    def __init__(self, path):
        self.path = Path(path)
        s = scan(self.path)
        self._scan = s
        self.metadata: dict[str, dict] = {}
        for rec in s.metadata:
            self.metadata[rec.name] = md.decode(dict(rec.metadata))
        self.library = s.header.library if s.header else ""
        if "run" not in self.metadata:
            raise PncliError(f"not a pncli record (an MCAP without a 'run' metadata record, "
                             f"written by {self.library or 'an unknown tool'!r}): {self.path}")
        self.attachments: dict[str, bytes] = {a.name: bytes(a.data) for a in s.attachments}
        self.summary: dict | None = self.metadata.get("summary")
        self.status: str = str(self.summary.get("status", "unknown")) if self.summary else "truncated"
        self.truncated = not s.complete
        self.warning = ""
        if self.truncated:
            what = (f"{s.damaged_chunks} damaged chunk(s) skipped" if s.damaged_chunks else "truncated record")
            self.warning = (f"{self.path}: {what} ({s.problem}); read {s.chunks} complete "
                            f"chunks, {s.message_count} messages; `pncli logs recover {self.path}` "
                            f"finalises it")
        #: topic -> ids of its channels that hold messages
        self._topic_channels: dict[str, list[int]] = {}
        self._counts: dict[str, int] = {}
        for cid, k in s.counts.items():
            ch = s.channels.get(cid)
            if ch is not None and k:
                self._topic_channels.setdefault(ch.topic, []).append(cid)
                self._counts[ch.topic] = self._counts.get(ch.topic, 0) + k
        #: log-time window of a view, ns (None: no bound)
        self._lo: int | None = None
        self._hi: int | None = None
        self._tables: dict[str, pd.DataFrame] = {}
        self._decoders = DecoderFactory()
        #: Log time of device time 0, ns (0 in ``pncli.record/1`` records, whose log times
        #: are the device clock).
        self.time_origin_ns: int = md.time_origin_ns(self.metadata.get("run"))

    # -- topics and messages --------------------------------------------------------
    def topics(self) -> list[str]:
        """Topics holding at least one message, in the order of :data:`TOPICS`, then others."""
        known = [t for t in TOPICS if t in self._counts]
        return known + sorted(t for t in self._counts if t not in TOPICS)

    def message_count(self, topic: str) -> int:
        """Number of messages on ``topic``."""
        return self._counts.get(topic, 0)

    def _raw_blocks(self, topic: str):
        """Lists of ``topic``'s raw messages, chunk by chunk, in log-time order, in the
        view's window.  When the topic's chunks overlap in time (not in a pncli record)
        they are gathered and sorted first."""
        cids = self._topic_channels.get(topic)
        if not cids:
            return
        lo, hi = self._lo, self._hi
        spans = [(r.counts[c][1], r.counts[c][2]) for r in self._scan.chunk_refs for c in cids if c in r.counts]
        ordered = (all(a[1] <= b[0] for a, b in zip(spans, spans[1:])) and len(cids) == 1
                   and not any(m.channel_id in cids for m in self._scan.loose))
        blocks = self._scan.iter_chunks(cids)
        if not ordered:
            blocks = [[m for b in blocks for m in b]]
        for msgs in blocks:
            if lo is not None or hi is not None:
                msgs = [m for m in msgs if (lo is None or m.log_time >= lo) and (hi is None or m.log_time <= hi)]
            msgs.sort(key=lambda m: m.log_time)
            if msgs:
                yield msgs

    def _decoder(self, topic: str):
        cid = self._topic_channels[topic][0]
        ch = self._scan.channels[cid]
        schema = self._scan.schemas.get(ch.schema_id)
        try:
            decode = self._decoders.decoder_for(ch.message_encoding, schema)
        except Exception as e:
            raise PncliError(f"{self.path}: cannot decode {topic}: {e}") from None
        if decode is None:
            raise PncliError(f"{self.path}: cannot decode {topic} "
                             f"(message encoding {ch.message_encoding!r})")
        return decode

    @cached_property
    def channels(self) -> dict[str, tuple[str, str, str]]:
        """topic -> (message encoding, schema name, schema encoding)."""
        out = {}
        for ch in self._scan.channels.values():
            sc = self._scan.schemas.get(ch.schema_id)
            out[ch.topic] = (ch.message_encoding, sc.name if sc else "", sc.encoding if sc else "")
        return out

    def messages(self, topic: str):
        """Iterate ``(device time s, decoded protobuf message)`` of ``topic`` in log-time order.

        The device time is the message's log time less :attr:`time_origin_ns`.

        Raises
        ------
        PncliError
            The topic's messages are not protobuf with an embedded schema.
        """
        if topic not in self._topic_channels:
            return
        decode = self._decoder(topic)
        origin = self.time_origin_ns
        for msgs in self._raw_blocks(topic):
            for m in msgs:
                yield (m.log_time - origin) * 1e-9, decode(m.data)

    def log_times_ns(self, topic: str) -> np.ndarray:
        """The MCAP log times of ``topic``'s messages, ns since the Unix epoch (wall clock
        in ``pncli.record/2``), sorted."""
        parts = [np.array([m.log_time for m in msgs], dtype=np.int64) for msgs in self._raw_blocks(topic)]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

    def blocks(self, topic: str):
        """``topic``'s table a chunk at a time: pandas tables with the columns of
        :meth:`table`, in log-time order (for an analysis in bounded memory).

        Raises
        ------
        PncliError
            As :meth:`table`.
        """
        if topic in self._tables:
            yield self._tables[topic]
            return
        if topic not in self._topic_channels:
            if topic not in TOPICS:
                raise PncliError(f"no topic {topic} in {self.path} (topics: {', '.join(self.topics())})")
            return
        decode = self._decoder(topic)
        origin = self.time_origin_ns
        for msgs in self._raw_blocks(topic):
            times = np.array([(m.log_time - origin) * 1e-9 for m in msgs])
            yield messages_to_table(topic, [decode(m.data) for m in msgs], times)

    def table(self, topic: str) -> pd.DataFrame:
        """One row per message: ``t_s`` then one column per field (arrays as ``f_0..f_k``).

        A known topic without messages gives an empty table with the declared columns.

        Raises
        ------
        PncliError
            ``topic`` is neither a pncli topic nor in the record.
        """
        if topic in self._tables:
            return self._tables[topic]
        parts = list(self.blocks(topic))
        if not parts:
            return empty_table(topic)
        df = parts[0] if len(parts) == 1 else _concat(parts)
        self._tables[topic] = df
        return df

    def array(self, topic: str, field: str) -> np.ndarray:
        """The values of ``field`` on ``topic`` as an ``(n, k)`` float array.

        A repeated field gives its ``k`` elements per message; a scalar field gives
        ``k = 1``.

        Raises
        ------
        PncliError
            No such field on that topic.
        """
        return _field(self.table(topic), topic, field, self.path)

    def iter_arrays(self, topic: str, fields):
        """``topic``'s ``fields`` a chunk at a time, as :meth:`array` gives them (``t_s``
        as ``(n,)``): dicts of field -> array, in log-time order.  Memory for one chunk
        whatever the record's length (for the analysis of a long run)."""
        fields = tuple(fields)
        for df in self.blocks(topic):
            yield {f: df["t_s"].to_numpy(float) if f == "t_s" else _field(df, topic, f, self.path) for f in fields}

    def view(self, start_s: float | None = None, end_s: float | None = None,
             topics=None) -> "RecordReader":
        """The same record restricted to device times in ``[start_s, end_s]`` and to ``topics``.

        Parameters
        ----------
        start_s, end_s : float, optional
            Device time window, s (None: no bound).
        topics : iterable of str, optional
            Topics to keep (None: all).

        Raises
        ------
        PncliError
            A topic that is not in the record, or ``end_s < start_s``.
        """
        import copy
        if start_s is not None and end_s is not None and end_s < start_s:
            raise PncliError(f"--end ({end_s:g} s) is before --start ({start_s:g} s)")
        keep = None
        if topics is not None:
            keep = list(dict.fromkeys(topics))
            missing = [t for t in keep if t not in self._counts]
            if missing:
                raise PncliError(f"no topic {', '.join(missing)} in {self.path} "
                                 f"(topics: {', '.join(self.topics())})")
        lo = None if start_s is None else self.time_origin_ns + round(float(start_s) * 1e9)
        hi = None if end_s is None else self.time_origin_ns + round(float(end_s) * 1e9)
        out = copy.copy(self)
        if lo is not None:
            out._lo = lo if self._lo is None else max(lo, self._lo)
        if hi is not None:
            out._hi = hi if self._hi is None else min(hi, self._hi)
        out._tables = {}
        out._topic_channels = {t: c for t, c in self._topic_channels.items() if keep is None or t in keep}
        out._counts = {}
        for t in out._topic_channels:
            k = self._counts[t] if out._lo is None and out._hi is None else \
                sum(len(b) for b in out._raw_blocks(t))
            if k:
                out._counts[t] = k
        out._topic_channels = {t: c for t, c in out._topic_channels.items() if t in out._counts}
        return out

    def __repr__(self) -> str:
        flag = ", truncated" if self.truncated else ""
        return f"RecordReader({str(self.path)!r}, status={self.status!r}{flag})"


def _field(df: pd.DataFrame, topic: str, field: str, path) -> np.ndarray:
    """The columns of ``field`` in a table of ``topic`` as an ``(n, k)`` float array."""
    if field in df.columns:
        return df[[field]].to_numpy(dtype=float)
    pat = re.compile(rf"^{re.escape(field)}_(\d+)$")
    cols = sorted((int(m.group(1)), c) for c in df.columns if (m := pat.match(c)))
    if not cols:
        raise PncliError(f"no field {field!r} on {topic} in {path} "
                         f"(columns: {', '.join(df.columns)})")
    return df[[c for _, c in cols]].to_numpy(dtype=float)


def _concat(parts: list) -> pd.DataFrame:
    """Blocks of one topic's table as one table (columns in their first order, a column a
    block lacks NaN there)."""
    cols = list(dict.fromkeys(c for p in parts for c in p.columns))
    df = pd.concat(parts, ignore_index=True)
    return df[cols] if list(df.columns) != cols else df


def open_record(path) -> RecordReader:
    """Open a pncli record.

    Parameters
    ----------
    path : str or Path
        An MCAP file written by :class:`~pncli.recorder.Recorder`.

    Returns
    -------
    RecordReader
        ``truncated`` is True (and ``warning`` says why) if the writer died.

    Raises
    ------
    PncliError
        Missing file, not an MCAP file, or an MCAP from another tool (no ``run``
        metadata record).
    """
    return RecordReader(path)
