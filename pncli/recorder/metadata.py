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


def time_origin_ns(run: dict | None) -> int:
    """Log time of device time 0 in a record, ns: ``log_time_origin_ns`` of its ``run``
    record (format ``pncli.record/2``), 0 for older records (log time = device time)."""
    try:
        return int((run or {}).get("log_time_origin_ns", 0) or 0)
    except (TypeError, ValueError):
        return 0


#: The distributions whose versions a record's stamp lists.
STAMP_DEPENDENCIES = ("numpy", "scipy", "numba", "pandas", "matplotlib", "click", "mcap",
                      "mcap-protobuf-support", "protobuf", "foxglove-sdk",
                      "foxglove-schemas-protobuf", "rerun-sdk", "pyserial", "pyarrow")


def _git(args: list[str], cwd) -> str | None:
    import subprocess
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def provenance(argv: list[str] | None = None) -> dict:
    """The reproducibility stamp of a run, for its ``run`` metadata record.

    Parameters
    ----------
    argv : list of str, optional
        The command line (default ``sys.argv``).

    Returns
    -------
    dict
        ``git_sha`` (full, "" outside a git checkout), ``git_revision`` (short),
        ``git_dirty`` (True when tracked files differ from the commit; None when unknown),
        ``python``, ``platform``, ``dependencies`` (distribution -> version, "" when not
        installed) and ``command_line`` (the arguments, a list).
    """
    import platform
    import sys
    from importlib import metadata as im
    from pathlib import Path

    here = Path(__file__).resolve().parent
    sha = (_git(["rev-parse", "HEAD"], here) or "").strip()
    status = _git(["status", "--porcelain", "--untracked-files=no"], here) if sha else None
    deps = {}
    for name in STAMP_DEPENDENCIES:
        try:
            deps[name] = im.version(name)
        except im.PackageNotFoundError:
            deps[name] = ""
    return {"git_sha": sha, "git_revision": sha[:7], "git_dirty": None if status is None else bool(status.strip()),
            "python": platform.python_version(), "platform": platform.platform(),
            "dependencies": deps, "command_line": list(sys.argv if argv is None else argv)}
