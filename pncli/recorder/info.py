"""What a record holds, as ``mcap info`` / ``ros2 bag info`` would say: :func:`record_info`.

Topics with their schema, message count and rate, the time range (wall clock and
device time), the run's metadata (experiment, backend, rig preset, seed, version, git
sha and dirty flag, dependency versions, command line), the other metadata records,
the attachments and the run's status and checks.
"""

from __future__ import annotations

import datetime as _dt
import os

__all__ = ["record_info", "format_info", "RUN_KEYS"]

#: Keys of the ``run`` metadata record shown first, in this order.
RUN_KEYS = ("experiment", "backend", "rig_preset", "seed", "pncli_version", "git_sha", "git_dirty",
            "created_utc", "command_line", "dependencies")


def _utc(ns: int | None) -> str | None:
    if ns is None:
        return None
    return _dt.datetime.fromtimestamp(ns * 1e-9, _dt.timezone.utc).isoformat(timespec="milliseconds")


def record_info(rd) -> dict:
    """A JSON-able description of the record ``rd`` (a :class:`~pncli.recorder.RecordReader`).

    Returns
    -------
    dict
        ``path``, ``size_bytes``, ``library``, ``format``, ``status``, ``reason``,
        ``truncated``, ``warning``; ``start_utc``/``end_utc`` (first and last log time),
        ``start_t_s``/``end_t_s`` (device time), ``duration_s``; ``topics`` (one dict per
        topic: ``topic``, ``schema``, ``encoding``, ``count``, ``rate_hz``, ``first_t_s``,
        ``last_t_s``); ``messages``; ``run`` (the whole ``run`` metadata record);
        ``metadata_records`` (names); ``attachments`` (name -> bytes); ``checks``,
        ``checks_passed``, ``checks_total`` (from the summary record).
    """
    origin = rd.time_origin_ns
    topics, lo, hi = [], None, None
    for topic in rd.topics():
        times = rd.log_times_ns(topic)
        enc, schema, _ = rd.channels.get(topic, ("", "", ""))
        n = len(times)
        first, last = int(times[0]), int(times[-1])
        lo = first if lo is None else min(lo, first)
        hi = last if hi is None else max(hi, last)
        span = (last - first) * 1e-9
        topics.append({"topic": topic, "schema": schema, "encoding": enc, "count": n,
                       "rate_hz": (n - 1) / span if n > 1 and span > 0 else None,
                       "first_t_s": (first - origin) * 1e-9, "last_t_s": (last - origin) * 1e-9})
    summary = rd.summary or {}
    checks = list(summary.get("checks") or [])
    run = dict(rd.metadata.get("run", {}))
    wall = bool(origin)  # format 2: log times are wall clock
    return {
        "path": str(rd.path), "size_bytes": os.path.getsize(rd.path), "library": rd.library,
        "format": run.get("format", ""), "status": rd.status, "reason": summary.get("reason", ""),
        "truncated": rd.truncated, "warning": rd.warning,
        "start_utc": _utc(lo) if wall else run.get("created_utc"),
        "end_utc": _utc(hi) if wall else None,
        "start_t_s": None if lo is None else (lo - origin) * 1e-9,
        "end_t_s": None if hi is None else (hi - origin) * 1e-9,
        "duration_s": None if lo is None else (hi - lo) * 1e-9,
        "messages": sum(t["count"] for t in topics),
        "topics": topics,
        "run": run,
        "metadata_records": list(rd.metadata),
        "attachments": {k: len(v) for k, v in rd.attachments.items()},
        "checks": checks,
        "checks_passed": sum(bool(c.get("passed")) for c in checks),
        "checks_total": len(checks),
    }


def _v(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.6g}"
    if isinstance(x, list):
        return " ".join(str(a) for a in x)
    return str(x)


def format_info(info: dict) -> str:
    """The text ``pncli info`` prints."""
    run = info["run"]
    size = info["size_bytes"]
    lines = [f"record:        {info['path']} ({size / 1e6:.2f} MB, {info['library']})",
             f"format:        {info['format']}",
             f"status:        {info['status']}" + (f" ({info['reason']})" if info["reason"] else "")
             + (" TRUNCATED" if info["truncated"] else "")]
    if info["warning"]:
        lines.append(f"warning:       {info['warning']}")
    lines += [f"start:         {_v(info['start_utc'])}  (device time {_v(info['start_t_s'])} s)",
              f"end:           {_v(info['end_utc'])}  (device time {_v(info['end_t_s'])} s)",
              f"duration:      {_v(info['duration_s'])} s",
              f"messages:      {info['messages']}"]
    for k in RUN_KEYS:
        if k == "dependencies":
            continue
        if k in run:
            lines.append(f"{k + ':':<15s}{_v(run[k])}")
    deps = run.get("dependencies") or {}
    if deps:
        lines.append("dependencies: " + ", ".join(f"{k} {v or '-'}" for k, v in deps.items()))
    rows = [("topic", "schema", "messages", "rate (Hz)", "device time (s)")]
    for t in info["topics"]:
        rows.append((t["topic"], t["schema"], str(t["count"]),
                     "-" if t["rate_hz"] is None else f"{t['rate_hz']:.4g}",
                     f"{t['first_t_s']:.3f} .. {t['last_t_s']:.3f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines.append("topics:")
    lines += ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.append("metadata records: " + ", ".join(info["metadata_records"]))
    if info["attachments"]:
        lines.append("attachments: " + ", ".join(f"{k} ({v} B)" for k, v in info["attachments"].items()))
    lines.append(f"checks:        {info['checks_passed']}/{info['checks_total']} passed")
    for c in info["checks"]:
        val = c.get("value")
        lines.append(f"  [{'ok' if c.get('passed') else 'FAIL'}] {c.get('name')} = {_v(val)} "
                     f"(limit {c.get('op', '')} {_v(c.get('limit'))})")
    return "\n".join(lines)
