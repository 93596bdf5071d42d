"""Export a record's topics as tables: one CSV or Parquet file per topic.

File names are the topic without its leading slash, ``/`` replaced by ``_``
(``/truth/pose`` -> ``truth_pose.csv``).  Columns are named after what each array
element is, with the unit last (``h_x_m``, ``h_roll_rad``, ``rod_a_m``,
``pressure_a_Pa``; :mod:`pncli.recorder.units`), or keep the record's own names
(``names="record"``: ``h_0``, ``rod_m_0``).  Each Parquet column carries its unit as the
field metadata ``unit`` (and the file the topic as ``pncli.topic``); ``units.json``
maps every file's columns to their units for both formats.  ``metadata.json`` holds
every metadata record; attachments are copied under ``attachments/``.
"""

from __future__ import annotations

import json
from pathlib import Path

from pncli.errors import PncliError
from pncli.recorder.metadata import to_jsonable
from pncli.recorder.reader import RecordReader
from pncli.recorder.units import named

__all__ = ["FORMATS", "NAMES", "topic_file_stem", "export_record"]

#: Supported formats.
FORMATS = ("csv", "parquet")
#: Column naming: element names with units, or the record's own.
NAMES = ("units", "record")


def topic_file_stem(topic: str) -> str:
    """File name stem of a topic: ``/truth/pose`` -> ``truth_pose``."""
    return topic.strip("/").replace("/", "_") or "root"


def _write_parquet(df, units: dict, topic: str, path: Path) -> None:
    import pyarrow as pa  # pyarrow: only for --format parquet
    import pyarrow.parquet as pq  # pyarrow: only for --format parquet
    table = pa.Table.from_pandas(df, preserve_index=False)
    fields = [f.with_metadata({"unit": units.get(f.name, "")}) for f in table.schema]
    meta = dict(table.schema.metadata or {})
    meta[b"pncli.topic"] = topic.encode()
    table = table.cast(pa.schema(fields, metadata=meta))
    pq.write_table(table, path)


def export_record(rd: RecordReader, out_dir, fmt: str = "csv", names: str = "units") -> list[Path]:
    """Write every topic of ``rd`` to ``out_dir`` as ``fmt``.

    Parameters
    ----------
    rd : RecordReader
        Possibly a :meth:`~pncli.recorder.RecordReader.view` (a time window, some topics).
    out_dir : str or Path
        Created if needed.
    fmt : {"csv", "parquet"}
    names : {"units", "record"}
        Column names with units (default) or the record's field names.

    Returns
    -------
    list of Path
        The files written (tables first, then ``units.json``, ``metadata.json`` and attachments).

    Raises
    ------
    PncliError
        Unknown format or naming.
    """
    if fmt not in FORMATS:
        raise PncliError(f"unknown export format {fmt!r} (use {' or '.join(FORMATS)})")
    if names not in NAMES:
        raise PncliError(f"unknown column naming {names!r} (use {' or '.join(NAMES)})")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written, all_units = [], {}
    for topic in rd.topics():
        df = rd.table(topic)
        ndf, nunits = named(topic, df)  # renaming keeps the order of the columns
        if names == "units":
            df, units = ndf, nunits
        else:
            units = {c: nunits[n] for c, n in zip(df.columns, ndf.columns)}
        path = out / f"{topic_file_stem(topic)}.{fmt}"
        if fmt == "csv":
            df.to_csv(path, index=False, float_format="%.17g")
        else:
            _write_parquet(df, units, topic, path)
        all_units[path.name] = units
        written.append(path)
    upath = out / "units.json"
    upath.write_text(json.dumps(all_units, indent=1) + "\n")
    written.append(upath)
    meta = out / "metadata.json"
    meta.write_text(json.dumps(to_jsonable(rd.metadata), indent=2, sort_keys=True) + "\n")
    written.append(meta)
    for name, data in rd.attachments.items():
        path = out / "attachments" / Path(name).name
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(data)
        written.append(path)
    return written
