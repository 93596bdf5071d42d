"""Which rig parameters each kind of record identifies, at the paper preset (docs/fit-rig.md).

    python benchmarks/fit_rig/identifiability.py [--out DIR] [--json]

For the records of benchmarks/fit_rig/run.py (made there first; ``--out`` the same folder):
open loop A alone, the step response (first 3 s) alone, and the four fit records together.
For each: the relative standard error of each parameter with sensor noise only (a lower
bound: ``sqrt(diag (J^T J)^-1)`` with the residual in sigmas) and the parameters the
near-singular-Jacobian test names as not identifiable.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

NAMES = ("mass", "coulomb", "viscous", "conductance", "critical_ratio", "dead_volume", "spring_rate",
         "spring_preload", "opening_delay", "closing_delay", "coulomb_per_pressure", "heat_transfer")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/pncli-fit-rig-bench")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from pncli.fitrig.fit import FitConfig, identifiability
    from pncli.fitrig.records import load_fit_record
    from pncli.plant.params import load_rig
    rig = load_rig("paper")
    out = Path(a.out)
    recs = {k: load_fit_record(out / k / "record.mcap", rig) for k in ("ol-a", "ol-b", "ol-c", "sr-1")}
    sets = {"open loop A": ["ol-a"], "step response (3 s)": ["sr-1"], "the four fit records": ["ol-a", "ol-b", "ol-c", "sr-1"]}
    res = {k: identifiability([recs[n] for n in v], rig, FitConfig(names=NAMES)) for k, v in sets.items()}
    if a.json:
        print(json.dumps(res, indent=2))
        return
    print(f"{'parameter':22s}" + "".join(f"{k:>22s}" for k in sets))
    for n in NAMES:
        row = f"{n:22s}"
        for k in sets:
            r = res[k]
            row += f"{'not identifiable':>22s}" if n in r["unidentified"] else f"{r['rel_se_noise_only'][n] * 100:21.2g}%"
        print(row)
    for k in sets:
        for n, why in res[k]["unidentified"].items():
            print(f"{k}: {n}: {why}")


if __name__ == "__main__":
    main()
