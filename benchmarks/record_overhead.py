"""Cost of recording one 10 ms control tick.

One tick logs /sensors, /command, /controller, /truth/pose, /truth/legs,
/truth/external and /tf (7 messages) with realistic numpy values.  The script times
many ticks into a temporary record (including chunk compression and writes, amortised)
and prints the median per tick in microseconds and as a percentage of the 10 ms tick.

Usage::

    python benchmarks/record_overhead.py [--json] [--ticks N]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from pncli.recorder import Recorder

__all__ = ["log_tick", "measure", "main"]

TICK_S = 0.010


def log_tick(rec: Recorder, k: int, rng: np.random.Generator) -> None:
    """Log the messages of tick ``k`` (random but realistic values)."""
    t = k * TICK_S
    v6 = rng.random((12, 6))
    h = v6[0] * 1e-3
    rec.log("/sensors", t, seq=k, rod_m=v6[1] * 0.015, pressure_Pa=v6[2] * 4e5, force_N=1.2,
            faults=0, applied_seq=k - 1)
    rec.log("/command", t, seq=k, duties=v6[3], armed=True)
    rec.log("/controller", t, h_ref=h, h_d=h, h_model=h, h=v6[4] * 1e-3, sl_d_m_per_s=v6[5],
            p_cmd_Pa=v6[6] * 4e5, dob_N=v6[7], fk_iterations=3, fk_residual_m=1e-9)
    rec.log("/truth/pose", t, h=h, h_dot=v6[8])
    rec.log("/truth/legs", t, rod_m=v6[1] * 0.015, rod_velocity_m_per_s=v6[9],
            pressure_Pa=v6[2] * 4e5, temperature_K=293 + v6[10], air_mass_kg=v6[11] * 1e-6,
            mdot_in_kg_per_s=v6[9] * 1e-5, mdot_out_kg_per_s=v6[10] * 1e-5,
            valve_open_fraction=v6[3])
    rec.log("/truth/external", t, finger_force_N=1.0, contact_point_m=v6[0][:3],
            link_force_N=v6[7])
    rec.log_pose(t, h)


def measure(ticks: int = 3000, repeats: int = 5) -> dict:
    """Median cost of one tick over ``repeats`` batches of ``ticks`` ticks.

    Returns
    -------
    dict
        ``us_per_tick_median``, ``percent_of_10ms_tick``, ``messages_per_tick``,
        ``bytes_per_tick`` (compressed, on disk), ``ticks``, ``repeats``.
    """
    rng = np.random.default_rng(0)
    per_tick, size = [], 0
    with tempfile.TemporaryDirectory() as d:
        for r in range(repeats):
            path = Path(d) / f"bench{r}.mcap"
            rec = Recorder(path, {"run": {"experiment": "benchmark"}}, centre_height_m=0.0046)
            t0 = time.perf_counter()
            for k in range(ticks):
                log_tick(rec, k, rng)
            rec.finish({})
            per_tick.append((time.perf_counter() - t0) / ticks)
            size = path.stat().st_size
    us = float(np.median(per_tick) * 1e6)
    return {"us_per_tick_median": round(us, 1),
            "percent_of_10ms_tick": round(100.0 * us * 1e-6 / TICK_S, 2),
            "messages_per_tick": 7, "bytes_per_tick": round(size / ticks, 1),
            "ticks": ticks, "repeats": repeats}


def main(argv=None) -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    res = measure(a.ticks, a.repeats)
    if a.json:
        print(json.dumps(res))
    else:
        print(f"{res['us_per_tick_median']} us per 10 ms tick "
              f"({res['percent_of_10ms_tick']} % of the tick), {res['bytes_per_tick']} B/tick on disk")


if __name__ == "__main__":
    main()
