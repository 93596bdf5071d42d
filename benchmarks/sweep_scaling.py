"""Sweep scaling: a 16-point sweep on this machine's worker processes, 1 and 2 of them.

    python benchmarks/sweep_scaling.py [--json] [--points 16]

Each point is a full ``step-response`` run (its own record) with a different settle time.
Prints the wall time with 1 and 2 workers, their ratio and the cores of the machine.  The
numba cache is warmed first so that both measurements exclude compilation.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=16)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from pncli.app.sweep import Grid, run_sweep
    values = [round(1.5 + 0.05 * i, 3) for i in range(a.points)]
    grid = Grid({"settle_s": values})
    tmp = Path(tempfile.mkdtemp(prefix="pncli-sweep-bench-"))
    try:
        run_sweep("step-response", Grid({"settle_s": [1.5]}), tmp / "warm", workers=1)
        out = {"points": a.points, "cores": os.cpu_count(), "experiment": "step-response"}
        for w in (1, 2):
            t0 = time.perf_counter()
            res = run_sweep("step-response", grid, tmp / f"w{w}", workers=w)
            out[f"wall_s_{w}_worker{'s' if w > 1 else ''}"] = round(time.perf_counter() - t0, 2)
            out[f"completed_{w}"] = int((res.table["status"] == "completed").sum())
        out["speedup_2_over_1"] = round(out["wall_s_1_worker"] / out["wall_s_2_workers"], 2)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out, indent=None if a.json else 2))


if __name__ == "__main__":
    main()
