"""Reading a record back: :func:`open_record` and :class:`RecordReader`.

The whole file is scanned once (see :mod:`pncli.recorder.scan`); messages are decoded
per topic on demand with the schema embedded in the file (not pncli's own types), so
a record stays readable after the spec changes.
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
                            f"chunks, {len(s.messages)} messages; `pncli logs recover {self.path}` "
                            f"finalises it")
        self._by_topic: dict[str, list] = {}
        for m in s.messages:
            ch = s.channels.get(m.channel_id)
            if ch is not None:
                self._by_topic.setdefault(ch.topic, []).append(m)
        self._tables: dict[str, pd.DataFrame] = {}
        self._decoders = DecoderFactory()
        #: Log time of device time 0, ns (0 in ``pncli.record/1`` records, whose log times
        #: are the device clock).
        self.time_origin_ns: int = md.time_origin_ns(self.metadata.get("run"))

    # -- topics and messages --------------------------------------------------------
    def topics(self) -> list[str]:
        """Topics holding at least one message, in the order of :data:`TOPICS`, then others."""
        known = [t for t in TOPICS if t in self._by_topic]
        return known + sorted(t for t in self._by_topic if t not in TOPICS)

    def message_count(self, topic: str) -> int:
        """Number of messages on ``topic``."""
        return len(self._by_topic.get(topic, ()))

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
        raw = sorted(self._by_topic.get(topic, ()), key=lambda m: m.log_time)
        if not raw:
            return
        ch = self._scan.channels[raw[0].channel_id]
        schema = self._scan.schemas.get(ch.schema_id)
        try:
            decode = self._decoders.decoder_for(ch.message_encoding, schema)
        except Exception as e:
            raise PncliError(f"{self.path}: cannot decode {topic}: {e}") from None
        if decode is None:
            raise PncliError(f"{self.path}: cannot decode {topic} "
                             f"(message encoding {ch.message_encoding!r})")
        origin = self.time_origin_ns
        for m in raw:
            yield (m.log_time - origin) * 1e-9, decode(m.data)

    def log_times_ns(self, topic: str) -> np.ndarray:
        """The MCAP log times of ``topic``'s messages, ns since the Unix epoch (wall clock
        in ``pncli.record/2``), sorted."""
        return np.sort(np.array([m.log_time for m in self._by_topic.get(topic, ())], dtype=np.int64))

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
        if topic not in self._by_topic:
            if topic not in TOPICS:
                raise PncliError(f"no topic {topic} in {self.path} (topics: {', '.join(self.topics())})")
            return empty_table(topic)
        pairs = list(self.messages(topic))
        times = np.array([t for t, _ in pairs])
        df = messages_to_table(topic, [m for _, m in pairs], times)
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
        df = self.table(topic)
        if field in df.columns:
            return df[[field]].to_numpy(dtype=float)
        pat = re.compile(rf"^{re.escape(field)}_(\d+)$")
        cols = sorted((int(m.group(1)), c) for c in df.columns if (m := pat.match(c)))
        if not cols:
            raise PncliError(f"no field {field!r} on {topic} in {self.path} "
                             f"(columns: {', '.join(df.columns)})")
        return df[[c for _, c in cols]].to_numpy(dtype=float)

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
            missing = [t for t in keep if t not in self._by_topic]
            if missing:
                raise PncliError(f"no topic {', '.join(missing)} in {self.path} "
                                 f"(topics: {', '.join(self.topics())})")
        lo = None if start_s is None else self.time_origin_ns + round(float(start_s) * 1e9)
        hi = None if end_s is None else self.time_origin_ns + round(float(end_s) * 1e9)
        out = copy.copy(self)
        out._by_topic = {t: [m for m in ms if (lo is None or m.log_time >= lo) and (hi is None or m.log_time <= hi)]
                         for t, ms in self._by_topic.items() if keep is None or t in keep}
        out._by_topic = {t: ms for t, ms in out._by_topic.items() if ms}
        out._tables = {}
        return out

    def __repr__(self) -> str:
        flag = ", truncated" if self.truncated else ""
        return f"RecordReader({str(self.path)!r}, status={self.status!r}{flag})"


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
