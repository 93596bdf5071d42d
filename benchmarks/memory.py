"""Peak memory of a run against its simulated duration.

    python benchmarks/memory.py [--json] [--durations 60,600] [--experiment open-loop]
                                [--tree PATH ...]

Runs ``pncli run open-loop`` (the shipped duty pattern, its last level held to the
end) for each simulated duration, each in a fresh process, and reports that process's
peak resident set size (``ru_maxrss`` from ``wait4``: the run, its analysis of the
record and its figures), the record's size and the wall time, and the ratio of the
longest run's peak to the shortest's.  With several ``--tree`` (source trees) the same
runs alternate between them, for a side-by-side comparison.  A 1 s run of each tree
comes first (not measured), so that numba's compilation (a few hundred MB of its own)
is cached and no measured run pays it.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def experiment_file(src: Path, duration_s: float, dst: Path) -> Path:
    """``src`` with ``duration_s`` set (every other line as it is)."""
    text = src.read_text()
    text, n = re.subn(r"(?m)^duration_s\s*=.*$", f"duration_s = {duration_s:g}", text)
    if n != 1:
        raise SystemExit(f"{src}: no single 'duration_s = ...' line")
    dst.write_text(text)
    return dst


def peak_rss(tree: Path, experiment: str, config: Path, out: Path) -> dict:
    """One ``pncli run`` of ``tree`` in a fresh process: its peak RSS (MB), wall time, exit code."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", "from pncli.app.cli import main; main()", "run", experiment,
                          "--config", str(config), "--out", str(out), "--json"],
                         cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    err = p.stderr.read().decode(errors="replace") if p.stderr else ""
    p.returncode = os.waitstatus_to_exitcode(status)
    rec = out / "record.mcap"
    return {"peak_rss_mb": round(usage.ru_maxrss / 1024, 1), "wall_s": round(wall, 1),
            "record_mb": round(rec.stat().st_size / 1e6, 1) if rec.is_file() else None,
            "exit_code": p.returncode, **({"stderr": err[-500:]} if p.returncode not in (0, 1) else {})}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="60,600", help="simulated durations, s (comma separated)")
    ap.add_argument("--experiment", default="open-loop")
    ap.add_argument("--tree", action="append", type=Path, default=None,
                    help="a source tree to run (repeat to compare; default: this one)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    durations = [float(d) for d in a.durations.split(",")]
    trees = [t.resolve() for t in (a.tree or [ROOT])]
    tmp = Path(tempfile.mkdtemp(prefix="pncli-memory-bench-"))
    result = {"experiment": a.experiment, "trees": {}}
    try:
        for i, t in enumerate(trees):   # a first, short run: numba's cache filled, not measured
            result["trees"][str(t)] = {}
            src = t / "pncli" / "data" / "experiments" / f"{a.experiment}.toml"
            peak_rss(t, a.experiment, experiment_file(src, 1.0, tmp / f"warm-{i}.toml"), tmp / f"warm-{i}")
        for d in durations:
            for i, t in enumerate(trees):
                src = t / "pncli" / "data" / "experiments" / f"{a.experiment}.toml"
                cfg = experiment_file(src, d, tmp / f"{a.experiment}-{d:g}-{i}.toml")
                out = tmp / f"run-{d:g}-{i}"
                r = peak_rss(t, a.experiment, cfg, out)
                result["trees"][str(t)][f"{d:g}"] = r
                if not a.json:
                    print(f"{t}: {d:g} s simulated: peak RSS {r['peak_rss_mb']} MB, record {r['record_mb']} MB, "
                          f"wall {r['wall_s']} s, exit {r['exit_code']}", file=sys.stderr)
                shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    lo, hi = f"{min(durations):g}", f"{max(durations):g}"
    for t, rows in result["trees"].items():
        rows["peak_ratio_longest_over_shortest"] = round(rows[hi]["peak_rss_mb"] / rows[lo]["peak_rss_mb"], 3)
        rows["growth_mb_per_simulated_s"] = round((rows[hi]["peak_rss_mb"] - rows[lo]["peak_rss_mb"])
                                                  / (max(durations) - min(durations)), 4)
    print(json.dumps(result, indent=None if a.json else 2))


if __name__ == "__main__":
    main()
