"""Decoded messages -> one pandas table per topic.

One row per message; column ``t_s`` first (the message's ``t_s`` field, or its
``log_time`` in s when it has none), then one column per field.  A repeated number
field ``f`` becomes ``f_0 .. f_{k-1}`` (shorter messages are padded with NaN).  Nested
messages are flattened with ``_`` (``translation_x``), ``google.protobuf.Timestamp``
becomes seconds.  The ``/contact`` topic (``foxglove.SceneUpdate``) is decoded to
``t_s, point_m_0..2, force_N_0..2``; ``foxglove.Log`` (``/events``) to ``t_s, text, level,
name``.  ``t_s`` from log times is device time (the reader subtracts the record's origin).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from google.protobuf.descriptor import FieldDescriptor

from pncli.recorder.topics import SPEC, array_length

__all__ = ["messages_to_table", "empty_table", "contact_table"]

_NUMERIC = {FieldDescriptor.CPPTYPE_DOUBLE, FieldDescriptor.CPPTYPE_FLOAT,
            FieldDescriptor.CPPTYPE_INT32, FieldDescriptor.CPPTYPE_INT64,
            FieldDescriptor.CPPTYPE_UINT32, FieldDescriptor.CPPTYPE_UINT64}
_TIME_TYPES = ("google.protobuf.Timestamp", "google.protobuf.Duration")


def _stack(rows: list, width: int | None) -> np.ndarray:
    k = max([len(r) for r in rows] + [width or 0])
    out = np.full((len(rows), k), np.nan)
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
    return out


def _flatten(desc, msgs: list, prefix: str, cols: dict, widths: dict) -> None:
    for f in desc.fields:
        name = prefix + f.name
        repeated = f.is_repeated if hasattr(f, "is_repeated") else f.label == f.LABEL_REPEATED
        if f.cpp_type == FieldDescriptor.CPPTYPE_MESSAGE:
            sub = [getattr(m, f.name) for m in msgs]
            if repeated:
                from google.protobuf.json_format import MessageToDict
                cols[name] = [json.dumps([MessageToDict(x) for x in s]) for s in sub]
            elif f.message_type.full_name in _TIME_TYPES:
                cols[name + "_s"] = np.array([s.seconds + s.nanos * 1e-9 for s in sub])
            else:
                _flatten(f.message_type, sub, name + "_", cols, widths)
        elif repeated:
            rows = [list(getattr(m, f.name)) for m in msgs]
            if f.cpp_type in _NUMERIC or f.cpp_type == FieldDescriptor.CPPTYPE_BOOL:
                arr = _stack(rows, widths.get(name))
                for j in range(arr.shape[1]):
                    cols[f"{name}_{j}"] = arr[:, j]
            else:
                cols[name] = [json.dumps(r) for r in rows]
        else:
            vals = [getattr(m, f.name) for m in msgs]
            if f.cpp_type == FieldDescriptor.CPPTYPE_BOOL:
                cols[name] = np.array(vals, dtype=bool)
            elif f.cpp_type in (FieldDescriptor.CPPTYPE_DOUBLE, FieldDescriptor.CPPTYPE_FLOAT):
                cols[name] = np.array(vals, dtype=float)
            elif f.cpp_type in _NUMERIC:
                cols[name] = np.array(vals, dtype=np.int64)
            else:
                cols[name] = vals


def _spec_widths(topic: str) -> dict[str, int]:
    fields = SPEC.get(topic, ("", []))[1]
    return {n: array_length(c) for n, t, c in fields if t.startswith("repeated") and array_length(c)}


def contact_table(msgs: list, log_times_s: np.ndarray) -> pd.DataFrame:
    """Table of ``/contact`` updates: ``t_s``, ``point_m_0..2``, ``force_N_0..2``."""
    pts, frc = np.full((len(msgs), 3), np.nan), np.full((len(msgs), 3), np.nan)
    for i, m in enumerate(msgs):
        for ent in m.entities:
            kv = {p.key: p.value for p in ent.metadata}
            if "point_m" in kv and "force_N" in kv:
                pts[i], frc[i] = json.loads(kv["point_m"]), json.loads(kv["force_N"])
                break
    cols = {"t_s": np.asarray(log_times_s, dtype=float)}
    cols.update({f"point_m_{j}": pts[:, j] for j in range(3)})
    cols.update({f"force_N_{j}": frc[:, j] for j in range(3)})
    return pd.DataFrame(cols)


_LEVELS = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}


def log_table(msgs: list, log_times_s: np.ndarray) -> pd.DataFrame:
    """Table of ``foxglove.Log`` messages (``/events``): ``t_s``, ``text``, ``level``, ``name``."""
    return pd.DataFrame({"t_s": np.asarray(log_times_s, dtype=float),
                         "text": [m.message for m in msgs],
                         "level": [_LEVELS.get(m.level, str(m.level)) for m in msgs],
                         "name": [m.name for m in msgs]})


def messages_to_table(topic: str, msgs: list, log_times_s: np.ndarray) -> pd.DataFrame:
    """Flatten decoded protobuf messages of one topic into a DataFrame.

    Parameters
    ----------
    topic : str
    msgs : list of protobuf messages (all of the same type)
    log_times_s : ndarray
        Each message's MCAP ``log_time``, s.

    Returns
    -------
    pandas.DataFrame
    """
    if topic == "/contact" and msgs and msgs[0].DESCRIPTOR.full_name == "foxglove.SceneUpdate":
        return contact_table(msgs, log_times_s)
    if msgs and msgs[0].DESCRIPTOR.full_name == "foxglove.Log":
        return log_table(msgs, log_times_s)
    if not msgs:
        return empty_table(topic)
    cols: dict = {}
    _flatten(msgs[0].DESCRIPTOR, msgs, "", cols, _spec_widths(topic))
    out = {"t_s": cols.pop("t_s", np.asarray(log_times_s, dtype=float))}
    out.update(cols)
    return pd.DataFrame(out)


def empty_table(topic: str) -> pd.DataFrame:
    """A table with no rows and the columns the spec declares for ``topic``."""
    if topic == "/contact":
        return contact_table([], np.zeros(0))
    if topic == "/events":
        return log_table([], np.zeros(0))
    cols: dict = {"t_s": np.zeros(0)}
    for name, ftype, comment in SPEC.get(topic, ("", []))[1]:
        if name == "t_s":
            continue
        if ftype.startswith("repeated"):
            for j in range(array_length(comment) or 0):
                cols[f"{name}_{j}"] = np.zeros(0)
        else:
            cols[name] = np.zeros(0, dtype={"bool": bool, "string": object}.get(
                ftype, np.int64 if ftype in ("int64", "uint32") else float))
    return pd.DataFrame(cols)
