"""Export a record's topics as tables: one CSV or Parquet file per topic.

File names are the topic without its leading slash, ``/`` replaced by ``_``
(``/truth/pose`` -> ``truth_pose.csv``).  ``metadata.json`` holds every metadata
record; attachments are copied under ``attachments/``.
"""

from __future__ import annotations

import json
from pathlib import Path

from pncli.errors import PncliError
from pncli.recorder.metadata import to_jsonable
from pncli.recorder.reader import RecordReader

__all__ = ["FORMATS", "topic_file_stem", "export_record"]

#: Supported formats.
FORMATS = ("csv", "parquet")


def topic_file_stem(topic: str) -> str:
    """File name stem of a topic: ``/truth/pose`` -> ``truth_pose``."""
    return topic.strip("/").replace("/", "_") or "root"


def export_record(rd: RecordReader, out_dir, fmt: str = "csv") -> list[Path]:
    """Write every topic of ``rd`` to ``out_dir`` as ``fmt``.

    Parameters
    ----------
    rd : RecordReader
    out_dir : str or Path
        Created if needed.
    fmt : {"csv", "parquet"}

    Returns
    -------
    list of Path
        The files written (tables first, then ``metadata.json`` and attachments).

    Raises
    ------
    PncliError
        Unknown format.
    """
    if fmt not in FORMATS:
        raise PncliError(f"unknown export format {fmt!r} (use {' or '.join(FORMATS)})")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for topic in rd.topics():
        df = rd.table(topic)
        path = out / f"{topic_file_stem(topic)}.{fmt}"
        if fmt == "csv":
            df.to_csv(path, index=False, float_format="%.17g")
        else:
            df.to_parquet(path, index=False)
        written.append(path)
    meta = out / "metadata.json"
    meta.write_text(json.dumps(to_jsonable(rd.metadata), indent=2, sort_keys=True) + "\n")
    written.append(meta)
    for name, data in rd.attachments.items():
        path = out / "attachments" / Path(name).name
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(data)
        written.append(path)
    return written
