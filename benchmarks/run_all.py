"""``pncli run all`` on an empty numba cache (cold) and again on the cache it filled (warm).

    python benchmarks/run_all.py [--json] [--repeats N] [--tree PATH ...]

Each repeat runs, for every source tree given (default: this one), ``pncli run all --json``
in a fresh process with ``NUMBA_CACHE_DIR`` an empty temporary folder (cold: every
kernel is compiled, as on a newcomer's first run), then again with the same folder
(warm).  With several trees (e.g. ``--tree . --tree /path/to/an/older/checkout``) the
runs alternate between them, so that their ratio is measured side by side on a shared
machine.  Prints the wall times (the process's), their medians per tree and, with two
trees, the ratios of the medians (first tree over second).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_all(tree: Path, cache: Path, out: Path) -> tuple[float, dict]:
    """One ``pncli run all --json`` of ``tree`` with ``cache`` as numba's cache; (wall s, summary)."""
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache))
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", "from pncli.app.cli import main; main()", "run", "all", "--json", "--out", str(out)],
                       cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    try:
        summary = json.loads(p.stdout)
    except ValueError:
        summary = {"exit_code": p.returncode, "stderr": p.stderr[-2000:]}
    return wall, summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--tree", action="append", type=Path, default=None,
                    help="a source tree to run (repeat to compare; default: this one)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    trees = [t.resolve() for t in (a.tree or [ROOT])]
    times: dict = {str(t): {"cold_s": [], "warm_s": [], "checks": []} for t in trees}
    tmp = Path(tempfile.mkdtemp(prefix="pncli-run-all-bench-"))
    try:
        for r in range(a.repeats):
            for t in trees:
                cache = tmp / f"cache-{r}-{trees.index(t)}"
                cache.mkdir()
                for kind in ("cold_s", "warm_s"):
                    out = tmp / f"run-{r}-{trees.index(t)}-{kind}"
                    wall, s = run_all(t, cache, out)
                    times[str(t)][kind].append(round(wall, 1))
                    checks = s.get("checks", [])
                    times[str(t)]["checks"].append(f"{sum(c['passed'] for c in checks)}/{len(checks)}"
                                                   f" exit {s.get('exit_code')}")
                    if not a.json:
                        print(f"{t}: {kind[:-2]} {wall:.1f} s ({times[str(t)]['checks'][-1]})", file=sys.stderr)
                    shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    result = {"cores": os.cpu_count(), "repeats": a.repeats, "trees": {}}
    for t, d in times.items():
        result["trees"][t] = dict(d, cold_median_s=statistics.median(d["cold_s"]),
                                  warm_median_s=statistics.median(d["warm_s"]))
    if len(trees) == 2:
        m = [result["trees"][str(t)] for t in trees]
        result["ratio_cold"] = round(m[0]["cold_median_s"] / m[1]["cold_median_s"], 3)
        result["ratio_warm"] = round(m[0]["warm_median_s"] / m[1]["warm_median_s"], 3)
    print(json.dumps(result, indent=None if a.json else 2))


if __name__ == "__main__":
    main()
