"""Real-time factor of the simulated rig on one core.

RTF = simulated seconds per wall-clock second of :meth:`SimulatedRig.step` (the full
44-state model at the default ``rig.toml``), JIT compile time excluded (warm-up run
first).  The duty sequence is that of a closed-loop run (lift from rest, an x step and
a roll step; :func:`pncli.plant.reference.closed_loop_duties`) replayed open loop; a
pseudo-random sequence (more valve edges, so more RK4 steps) is timed too.

Also reported: the same replay with the sensors and the ground truth read every tick
(what ``pncli run`` costs on the plant side), the wall-time ratio against the
tight-tolerance reference integrator (:mod:`pncli.plant.reference`) on the first 2 s
and the pose error against it, and the wall time of ``pncli run all --json`` in a
temporary folder.

Usage::

    python benchmarks/sim_rtf.py [--json] [--seconds N] [--repeats N] [--no-run-all] [--no-reference]
"""

from __future__ import annotations

import os

for _v in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from pncli.plant.params import load_rig  # noqa: E402
from pncli.plant.reference import closed_loop_duties, integrate_reference, pose_errors  # noqa: E402
from pncli.plant.rig import SimulatedRig  # noqa: E402

__all__ = ["time_replay", "measure", "main"]


def time_replay(rig_params, duties, x0, sensors: bool = False):
    """Wall time (s) of replaying ``duties`` open loop from ``x0``; also the final rig."""
    rig = SimulatedRig(rig_params, seed=0, initial="vented")
    rig.x[:] = x0
    t0 = time.perf_counter()
    if sensors:
        for d in duties:
            rig.step(d)
            rig.measure()
            rig.truth()
    else:
        for d in duties:
            rig.step(d)
    return time.perf_counter() - t0, rig


def _run_all_s() -> float | None:
    exe = shutil.which("pncli", path=str(Path(sys.executable).parent)) or shutil.which("pncli")
    if exe is None:
        return None
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        r = subprocess.run([exe, "run", "all", "--json"], cwd=d, env=dict(os.environ),
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
    return round(wall, 2) if r.returncode == 0 else None


def measure(seconds: float = 5.0, repeats: int = 7, run_all: bool = True, reference: bool = True) -> dict:
    rig_params = load_rig()
    T = rig_params.valve.pwm_period_s
    x0, D, _ = closed_loop_duties(rig_params, seconds)
    n = D.shape[0]
    rnd = np.random.default_rng(1).random((n, 6))
    # warm-up: compile (or load the cache) and touch every path once
    time_replay(rig_params, D[:20], x0, sensors=True)
    walls, wr, ws = [], [], []
    steps = 0
    for _ in range(repeats):
        w, rig = time_replay(rig_params, D, x0)
        walls.append(w)
        steps = rig.rk4_steps
        wr.append(time_replay(rig_params, rnd, x0)[0])
        ws.append(time_replay(rig_params, D, x0, sensors=True)[0])
    sim_s = n * T
    res = {
        "rtf": round(sim_s / min(walls), 1),
        "rtf_median": round(sim_s / float(np.median(walls)), 1),
        "repeats": repeats,
        "seconds": sim_s,
        "max_step_s": rig_params.integrator.max_step_s,
        "rk4_steps_per_period": round(steps / n, 2),
        "rtf_random_duties_median": round(sim_s / float(np.median(wr)), 1),
        "rtf_with_sensors_median": round(sim_s / float(np.median(ws)), 1),
        "us_per_period_median": round(float(np.median(walls)) / n * 1e6, 1),
    }
    if reference:
        m = min(n, int(round(2.0 / T)))
        w_fast, rig = time_replay(rig_params, D[:m], x0)
        Xf = np.empty((m, rig.x.size))
        r2 = SimulatedRig(rig_params, seed=0, initial="vented")
        r2.x[:] = x0
        for k in range(m):
            r2.step(D[k])
            Xf[k] = r2.x
        Xr, info = integrate_reference(rig_params, D[:m], x0, full_output=True)
        e = pose_errors(Xf, Xr)
        res["reference_speed_ratio"] = round(info["wall_s"] / w_fast, 1)
        res["reference_wall_s"] = round(info["wall_s"], 2)
        res["fast_wall_s"] = round(w_fast, 4)
        res["reference_pose_err_um"] = round(e["position_m"] * 1e6, 4)
        res["reference_angle_err_deg"] = float(f"{e['angle_deg']:.3g}")
    if run_all:
        res["run_all_s"] = _run_all_s()
    return res


def main(argv=None) -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-run-all", action="store_true", help="skip timing `pncli run all`")
    ap.add_argument("--no-reference", action="store_true", help="skip the reference integrator")
    a = ap.parse_args(argv)
    res = measure(a.seconds, a.repeats, run_all=not a.no_run_all, reference=not a.no_reference)
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:28s} {v}")


if __name__ == "__main__":
    main()
