"""fit-rig round trip and scaling: four ~30 s records of a changed rig, fitted from the paper preset.

    python benchmarks/fit_rig/run.py [--out DIR] [--workers 1,2] [--params NAME,...] [--json]

Makes (once, kept in ``--out``) five records on ``truth-rig.toml`` (the paper preset with the
mass +30 %, Coulomb friction +50 %, viscous damping -25 %, both valve conductances -30 % and
the dead volume +36 %; sensor noise as configured): four to fit, open loop A, B and C
(``ol-*.toml``, 30 s each) and the step response on seed 1 (33 s; its first 3 s are
replayed, docs/fit-rig.md), and the step response on seed 2, held out.  Then ``pncli fit-rig`` from the default (paper) preset on a local
Dask cluster of each worker count: the wall time, each parameter against the truth, what was
not identified, and the held-out residual of the start and fitted rigs.
Not a timed test; docs/fit-rig.md quotes a run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PARAMS = "mass,coulomb,viscous,conductance,dead_volume,spring_preload,opening_delay,closing_delay,coulomb_per_pressure"


def pncli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pncli.app.cli", *map(str, args)], capture_output=True, text=True)


def make_records(out: Path) -> dict:
    truth = HERE / "truth-rig.toml"
    recs = {"ol-a": ["run", "open-loop", "--config", HERE / "ol-a.toml", "--seed", 1],
            "ol-b": ["run", "open-loop", "--config", HERE / "ol-b.toml", "--seed", 1],
            "ol-c": ["run", "open-loop", "--config", HERE / "ol-c.toml", "--seed", 2],
            "sr-1": ["run", "step-response", "--seed", 1],
            "sr-2": ["run", "step-response", "--seed", 2]}
    paths = {}
    for name, cmd in recs.items():
        d = out / name
        if not (d / "record.mcap").is_file():
            p = pncli(*cmd, "--rig", truth, "--out", d, "--force", "--json")
            if p.returncode not in (0, 1):
                raise SystemExit(f"{name}: {p.stderr.strip()}")
        paths[name] = d / "record.mcap"
    return paths


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/pncli-fit-rig-bench")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--params", default=PARAMS)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    recs = make_records(out)
    from pncli.fitrig.params import get_value
    from pncli.plant.params import load_rig
    truth = load_rig(HERE / "truth-rig.toml")
    result = {"cores": os.cpu_count(), "load_average_before": os.getloadavg(), "records": {k: str(v) for k, v in recs.items()}, "runs": []}
    for w in [int(x) for x in a.workers.split(",")]:
        t0 = time.perf_counter()
        p = pncli("fit-rig", recs["ol-a"], recs["ol-b"], recs["ol-c"], recs["sr-1"], "--validate", recs["sr-2"],
                  "--params", a.params, "--workers", w, "--out", out / f"fitted-w{w}.toml", "--json")
        wall = time.perf_counter() - t0
        if p.returncode not in (0, 1):
            raise SystemExit(p.stderr.strip())
        s = json.loads(p.stdout)
        held = [r for r in s["records"] if r["held_out"]][0]
        result["runs"].append({
            "workers": w, "wall_s": round(wall, 1), "fit_wall_s": round(s["wall_s"], 1),
            "simulations": s["simulations"], "steps": s["nfev"],
            "parameters": {n: {"truth": get_value(truth, n), "prior": s["prior"][n], "fitted": s["value"][n],
                               "error_pct": round(100 * (s["value"][n] / get_value(truth, n) - 1), 2),
                               "se_pct": round(100 * s["rel_se"].get(n, float("nan")), 3),
                               "resolution_pct": round(100 * s["resolution"].get(n, float("nan")), 2),
                               "identified": n not in s["unidentified"]} for n in s["parameters"]},
            "unidentified": s["unidentified"], "correlations": s["correlations"],
            "held_out": {"start_rms_sigma": held["start_rms_sigma"], "fitted_rms_sigma": held["fitted_rms_sigma"],
                         "ratio": held["start_rms_sigma"] / held["fitted_rms_sigma"]},
            "records": s["records"], "rig_file": s["rig_file"], "figures": s["figures"]})
    if len(result["runs"]) > 1:
        result["speedup"] = round(result["runs"][0]["fit_wall_s"] / result["runs"][-1]["fit_wall_s"], 2)
    result["load_average_after"] = os.getloadavg()
    if a.json:
        print(json.dumps(result, indent=2))
        return
    for r in result["runs"]:
        print(f"workers {r['workers']}: {r['wall_s']} s wall ({r['fit_wall_s']} s fitting), "
              f"{r['simulations']} simulations, {r['steps']} steps")
        for n, v in r["parameters"].items():
            tag = (f"{v['error_pct']:+.1f} % (s.e. {v['se_pct']:.2g} %, resolution {v['resolution_pct']:.2g} %)") if v["identified"] else "not identified: kept at prior"
            print(f"  {n:16s} truth {v['truth']:.4g}  prior {v['prior']:.4g}  fitted {v['fitted']:.4g}  {tag}")
        for n, why in r["unidentified"].items():
            print(f"  {n}: {why}")
        h = r["held_out"]
        print(f"  held-out step response: start {h['start_rms_sigma']:.3g} sigma, fitted {h['fitted_rms_sigma']:.3g} "
              f"sigma ({h['ratio']:.1f}x smaller)")
    if "speedup" in result:
        print(f"speedup {result['runs'][0]['workers']} -> {result['runs'][-1]['workers']} workers: {result['speedup']}x "
              f"({result['cores']} cores; load average before {result['load_average_before'][0]:.1f}, "
              f"after {result['load_average_after'][0]:.1f}: other processes share the cores)")


if __name__ == "__main__":
    main()
