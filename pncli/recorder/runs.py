"""The runs under a logs directory: one folder per run holding ``record.mcap``.

A run folder holds ``record.mcap`` and, when the run ended properly,
``summary.json``.  The listing reads ``summary.json`` when present and falls back to
the record's own ``run`` and ``summary`` metadata records (a cheap scan that does not
decompress chunks), so runs whose writer died are listed too (status ``truncated``).
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from pncli.errors import PncliError
from pncli.recorder import metadata as md
from pncli.recorder.scan import scan

__all__ = ["RECORD_NAME", "SUMMARY_NAME", "RunInfo", "list_runs", "resolve_record", "count_checks"]

#: File names inside a run folder.
RECORD_NAME = "record.mcap"
SUMMARY_NAME = "summary.json"


@dataclass
class RunInfo:
    """One line of the ``logs`` listing."""

    path: str
    time: str
    experiment: str
    backend: str
    checks_passed: int | None
    checks_total: int | None
    status: str

    def to_dict(self) -> dict:
        """Plain dict (for ``--json``)."""
        return asdict(self)


def resolve_record(log) -> Path:
    """The MCAP file of ``log``: the file itself, or ``<folder>/record.mcap``.

    Raises
    ------
    PncliError
        Nothing there.
    """
    p = Path(log)
    if p.is_dir():
        if (p / RECORD_NAME).is_file():
            return p / RECORD_NAME
        raise PncliError(f"no {RECORD_NAME} in {p}")
    if not p.exists():
        raise PncliError(f"no such file: {p}")
    return p


def _passed(v) -> bool | None:
    if isinstance(v, bool):
        return v
    if isinstance(v, dict):
        for k in ("passed", "pass", "ok", "success"):
            if isinstance(v.get(k), bool):
                return v[k]
    return None


def count_checks(summary: dict) -> tuple[int | None, int | None]:
    """``(passed, total)`` from a summary's ``checks`` (list or dict of bools or dicts
    with ``passed``), or its ``checks_passed``/``checks_total`` keys; None when absent."""
    if isinstance(summary.get("checks_passed"), int) and isinstance(summary.get("checks_total"), int):
        return summary["checks_passed"], summary["checks_total"]
    checks = summary.get("checks")
    if isinstance(checks, dict):
        checks = list(checks.values())
    if not isinstance(checks, list):
        return None, None
    flags = [_passed(c) for c in checks]
    return sum(1 for f in flags if f), len(flags)


def _name(v) -> str:
    if isinstance(v, dict):
        v = v.get("name") or v.get("kind") or v.get("type") or ""
    return "" if v is None else str(v)


def _run_info(folder: Path) -> RunInfo:
    summary: dict = {}
    sj = folder / SUMMARY_NAME
    if sj.is_file():
        try:
            summary = json.loads(sj.read_text())
        except ValueError:
            summary = {}
    run, rec_summary, status = {}, {}, ""
    try:
        s = scan(folder / RECORD_NAME, messages=False)
        meta = {m.name: md.decode(dict(m.metadata)) for m in s.metadata}
        run, rec_summary = meta.get("run", {}), meta.get("summary", {})
        status = rec_summary.get("status") or ("truncated" if not s.complete else "unknown")
        if "run" not in meta:
            status = "foreign"
    except PncliError:
        status = "unreadable"
    merged = {**rec_summary, **summary}
    when = (merged.get("started_utc") or merged.get("start_time") or merged.get("time")
            or run.get("started_utc") or run.get("created_utc"))
    if not when:
        when = _dt.datetime.fromtimestamp((folder / RECORD_NAME).stat().st_mtime,
                                          _dt.timezone.utc).isoformat(timespec="seconds")
    passed, total = count_checks(merged)
    return RunInfo(
        path=str(folder), time=str(when),
        experiment=_name(merged.get("experiment") or run.get("experiment")) or folder.name,
        backend=_name(merged.get("backend") or run.get("backend")),
        checks_passed=passed, checks_total=total,
        status=str(summary.get("status") or status))


def list_runs(logs_dir="logs") -> list[RunInfo]:
    """Every run folder under ``logs_dir`` (any depth), sorted by time.

    Raises
    ------
    PncliError
        ``logs_dir`` does not exist.
    """
    root = Path(logs_dir)
    if not root.is_dir():
        raise PncliError(f"no logs directory: {root}")
    runs = [_run_info(p.parent) for p in root.rglob(RECORD_NAME) if p.is_file()]
    return sorted(runs, key=lambda r: (r.time, r.path))
