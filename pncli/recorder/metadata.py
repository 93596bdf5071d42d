"""Encoding of MCAP metadata records (string -> string maps) from and to Python dicts.

MCAP metadata values are strings.  A ``str`` value is stored as is; any other value
(number, bool, list, dict, numpy array) is stored as JSON, and the names of those
keys are listed, as a JSON list, under the reserved key :data:`JSON_KEYS`, so that
decoding gives back the original types exactly (a string ``"3"`` stays a string).
"""

from __future__ import annotations

import json

import numpy as np

__all__ = ["JSON_KEYS", "to_jsonable", "dumps", "encode", "decode"]

#: Reserved key naming the JSON-encoded keys of a record.
JSON_KEYS = "_json_keys"


def to_jsonable(value):
    """Convert numpy scalars and arrays, tuples and sets, recursively, to JSON types.

    Non-finite floats are kept (JSON ``NaN``/``Infinity``, which Python reads back).
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if hasattr(value, "to_dict"):
        return to_jsonable(value.to_dict())
    return str(value)


def dumps(value) -> str:
    """JSON text of ``value`` (see :func:`to_jsonable`), compact and key-sorted."""
    return json.dumps(to_jsonable(value), sort_keys=True, separators=(",", ":"))


def encode(record: dict) -> dict[str, str]:
    """Encode a dict into an MCAP metadata map (see the module docstring).

    Parameters
    ----------
    record : dict
        Keys are converted to ``str``; values of any JSON-able type.

    Returns
    -------
    dict of str to str
    """
    out: dict[str, str] = {}
    json_keys = []
    for k, v in record.items():
        k = str(k)
        if k == JSON_KEYS:
            continue
        if isinstance(v, str):
            out[k] = v
        else:
            out[k] = dumps(v)
            json_keys.append(k)
    if json_keys:
        out[JSON_KEYS] = json.dumps(json_keys)
    return out


def decode(data: dict[str, str]) -> dict:
    """Inverse of :func:`encode`; a map without :data:`JSON_KEYS` is returned as is."""
    out = dict(data)
    try:
        json_keys = json.loads(out.pop(JSON_KEYS, "[]"))
    except ValueError:
        json_keys = []
    for k in json_keys:
        if k in out:
            try:
                out[k] = json.loads(out[k])
            except ValueError:
                pass
    return out
