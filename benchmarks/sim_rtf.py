"""Real-time factor of the simulated rig on one core.

RTF = simulated seconds per wall-clock second of :meth:`SimulatedRig.step` (the full
44-state model of a rig preset, ``--rig``, default ``paper``), JIT compile time excluded
(warm-up run first).  The duty sequence is that of a closed-loop run (lift from rest, an x step and
a roll step; ``tests/plant_reference.py:closed_loop_duties``) replayed open loop; a
pseudo-random sequence (a new duty on every valve every period: more valve edges, so
more integration segments) is timed too.

Closed loop: the RTF of every experiment as ``pncli run`` runs it (``closed_loop_rtf``:
simulated seconds over the wall time of its session, the tick loop of backend, controller,
estimator and recorder; analysis and figures excluded; a first run of each compiles),
median of ``--closed-loop-repeats`` runs, with the tick's wall time and the controller's
share (``wall_control_s``).

Also reported: the same replay with the sensors and the ground truth read every tick
(what ``pncli run`` costs on the plant side); the former fixed-step RK4 integrator on
the same replay; the wall-time ratio against the tight-tolerance reference integrator
(``tests/plant_reference.py``) on the first 2 s and the pose error against it (on the
``light`` preset, whose open-loop replay is well conditioned: on ``paper`` the replay drifts
and the difference measures that, docs/simulator-performance.md); the
right-hand side run by CPython (``NUMBA_DISABLE_JIT=1``, subprocess) against numba;
the cold JIT compile time (empty numba cache, subprocess); and the wall time of
``pncli run all --json`` in a temporary folder.

Usage::

    python benchmarks/sim_rtf.py [--json] [--rig paper|light] [--seconds N] [--repeats N]
                                 [--no-run-all] [--no-reference] [--no-python]
                                 [--closed-loop-repeats N] [--experiments a,b,...]
    python benchmarks/sim_rtf.py --closed-loop-only [--experiments step-response]
    python benchmarks/sim_rtf.py --accuracy     # pose error table against the reference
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
from pncli.plant.rig import SimulatedRig  # noqa: E402

# The reference integrator is a test harness (tests/plant_reference.py), shared with the tests.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from plant_reference import closed_loop_duties, integrate_reference, pose_errors, simulate_fast  # noqa: E402

__all__ = ["time_replay", "measure", "main"]

# Timed in a subprocess: the rhs per call and one period of SimulatedRig.step, with or
# without the JIT (the same source either way).  Prints JSON.
_RHS_SNIPPET = r"""
import json, time, numpy as np
from pncli.plant import core
from pncli.plant.params import load_rig
from pncli.plant.rig import SimulatedRig
rig = SimulatedRig(load_rig(), seed=0, initial="home")
t0 = time.perf_counter()
rig.step(np.full(6, 0.4))
first_step_s = time.perf_counter() - t0
# the rest of the plant's and the kinematics' kernels that a closed-loop run compiles
from pncli.kinematics import _kernels as K
t0 = time.perf_counter()
rig.measure(); rig.truth()
g = rig.geometry
K.fk_newton(g.L0 + 1e-3, np.zeros(6), g.base, g.plat, 1e-12, 20); K.hand_jacobian(np.zeros(6), g.base, g.plat)
first_outputs_kinematics_s = time.perf_counter() - t0
out = np.empty(core.NX); ws = core.make_workspace(); valve = np.ones(6, dtype=np.int64); fl = np.zeros(6)
args = (rig.x, valve, 0.0, fl, rig.prm, rig._base, rig._plat, rig._L0, rig._fing, out, ws)
n = int(__N__)
core.rhs(*args)
t0 = time.perf_counter()
for _ in range(n):
    core.rhs(*args)
rhs_call_us = (time.perf_counter() - t0) / n * 1e6
st = getattr(rig, "integrator_stats", None)
t0 = time.perf_counter()
for _ in range(__P__):
    rig.step(np.full(6, 0.4))
period_us = (time.perf_counter() - t0) / __P__ * 1e6
print(json.dumps({"first_step_s": first_step_s, "first_outputs_kinematics_s": first_outputs_kinematics_s,
                  "rhs_call_us": rhs_call_us, "period_us": period_us}))
"""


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


def _subprocess_json(code: str, env_extra: dict) -> dict | None:
    env = dict(os.environ, **env_extra)
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    if r.returncode != 0:
        return None
    return json.loads(r.stdout.strip().splitlines()[-1])


def simulate_rk4(*args, **kwargs):
    """The former fixed-step RK4 (``benchmarks/rk4_baseline.py``, beside this script)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from rk4_baseline import simulate_rk4 as f
    return f(*args, **kwargs)


def _run_all() -> dict:
    """Wall time of ``pncli run all --json`` in a temporary folder, and whether every check passed."""
    exe = shutil.which("pncli", path=str(Path(sys.executable).parent)) or shutil.which("pncli")
    if exe is None:
        return {"run_all_s": None}
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        r = subprocess.run([exe, "run", "all", "--json"], cwd=d, env=dict(os.environ),
                           capture_output=True, text=True)
        wall = time.perf_counter() - t0
    out = {"run_all_s": round(wall, 2), "run_all_returncode": r.returncode}
    try:
        checks = json.loads(r.stdout).get("checks", [])
        out["run_all_checks_failed"] = [c["name"] for c in checks if not c.get("passed")]
    except (ValueError, AttributeError):
        err = r.stderr.strip().splitlines()
        out["run_all_error"] = err[-1] if err else "no JSON on stdout"
    return out


def closed_loop(experiments=None, repeats: int = 3, preset: str = "paper") -> dict:
    """Closed-loop RTF of each experiment as ``pncli run EXPERIMENT`` runs it (sim backend, seed 0).

    Per experiment: a first run (compilation, caches), then ``repeats`` runs; the RTF is the
    simulated time over the session's wall time (summary ``wall_s``), median over the runs.
    """
    from pncli.experiments.registry import EXPERIMENTS, get_experiment
    from pncli.experiments.runner import RunOptions, run_experiment

    names = list(EXPERIMENTS) if experiments is None else list(experiments)
    out = {}
    with tempfile.TemporaryDirectory() as d:
        for name in names:
            opts = RunOptions(experiment=name, out=Path(d) / name, force=True, progress=False, seed=0,
                              rig=preset)   # a preset name: its controller and calibration too
            runs = [run_experiment(get_experiment(name), opts) for _ in range(repeats + 1)][1:]
            wall = float(np.median([r["wall_s"] for r in runs]))
            ctl = float(np.median([r["wall_control_s"] for r in runs]))
            sim = runs[0]["simulated_s"]
            ticks = max(int(round(sim / 0.01)), 1)
            out[name] = {"closed_loop_rtf": round(sim / wall, 1) if wall > 0 else None, "simulated_s": sim,
                         "wall_s": round(wall, 3), "us_per_tick": round(wall / ticks * 1e6, 1),
                         "control_us_per_tick": round(ctl / ticks * 1e6, 1), "status": runs[0]["status"]}
    return out


def _preset(name: str):
    """A preset's rig and its own controller."""
    from pncli.config.presets import preset_paths
    from pncli.control.params import load_controller
    return load_rig(name), load_controller(preset_paths(name).controller)


def measure(seconds: float = 5.0, repeats: int = 7, run_all: bool = True, reference: bool = True,
            python: bool = True, preset: str = "paper", closed_loop_repeats: int = 3,
            experiments=None) -> dict:
    rig_params, cp = _preset(preset)
    T = rig_params.valve.pwm_period_s
    x0, D, _ = closed_loop_duties(rig_params, seconds, cp=cp)
    n = D.shape[0]
    rnd = np.random.default_rng(1).random((n, 6))
    # warm-up: compile (or load the cache) and touch every path once
    time_replay(rig_params, D[:20], x0, sensors=True)
    simulate_rk4(rig_params, D[:5], x0)
    walls, wr, ws, wk = [], [], [], []
    rig = None
    for _ in range(repeats):
        w, rig = time_replay(rig_params, D, x0)
        walls.append(w)
        wr.append(time_replay(rig_params, rnd, x0)[0])
        ws.append(time_replay(rig_params, D, x0, sensors=True)[0])
        t0 = time.perf_counter()
        simulate_rk4(rig_params, D, x0)
        wk.append(time.perf_counter() - t0)
    sim_s = n * T
    stats = getattr(rig, "integrator_stats", None)
    res = {
        "rig": preset,
        "rtf": round(sim_s / min(walls), 1),
        "rtf_median": round(sim_s / float(np.median(walls)), 1),
        "repeats": repeats,
        "seconds": sim_s,
        "max_step_s": rig_params.integrator.max_step_s,
        # SimulatedRig.rk4_steps counts the integrator's accepted steps (Dormand-Prince 5(4) now)
        "rk4_steps_per_period": round(rig.rk4_steps / n, 2),
        "rhs_evals_per_period": round(int(stats[2]) / n, 1) if stats is not None else None,
        "rejected_steps_pct": (round(100.0 * int(stats[1]) / max(int(stats[0] + stats[1]), 1), 1)
                               if stats is not None else None),
        "us_per_period_median": round(float(np.median(walls)) / n * 1e6, 1),
        "rtf_random_duties_median": round(sim_s / float(np.median(wr)), 1),
        "rtf_with_sensors_median": round(sim_s / float(np.median(ws)), 1),
        "rtf_rk4_2e-4_median": round(sim_s / float(np.median(wk)), 1),
    }
    if reference:
        lrig, lcp = _preset("light")
        lx0, LD, _ = closed_loop_duties(lrig, 2.0, cp=lcp)
        w_fast = float(np.median([time_replay(lrig, LD, lx0)[0] for _ in range(5)]))
        Xf = simulate_fast(lrig, LD, lx0)
        Xr, info = integrate_reference(lrig, LD, lx0, full_output=True)
        e = pose_errors(Xf, Xr)
        # how many times faster the simulator is than the reference: reference wall / fast wall
        res["reference_speed_ratio"] = round(info["wall_s"] / w_fast, 1)
        res["reference_wall_s"] = round(info["wall_s"], 2)
        res["fast_wall_s"] = round(w_fast, 4)
        res["reference_pose_err_um"] = round(e["position_m"] * 1e6, 4)
        res["reference_angle_err_deg"] = float(f"{e['angle_deg']:.3g}")
    if python:
        jit = _subprocess_json(_RHS_SNIPPET.replace("__N__", "20000").replace("__P__", "50"), {})
        with tempfile.TemporaryDirectory() as d:
            cold = _subprocess_json(_RHS_SNIPPET.replace("__N__", "10").replace("__P__", "1"),
                                    {"NUMBA_CACHE_DIR": d})
        py = _subprocess_json(_RHS_SNIPPET.replace("__N__", "200").replace("__P__", "1"),
                              {"NUMBA_DISABLE_JIT": "1"})
        if jit and py:
            res["rhs_call_us_numba"] = round(jit["rhs_call_us"], 2)     # from Python: includes dispatch
            res["rhs_eval_us_in_integrator"] = round(res["us_per_period_median"] / res["rhs_evals_per_period"], 3) \
                if res["rhs_evals_per_period"] else None
            res["rhs_call_us_python"] = round(py["rhs_call_us"], 1)
            if res["rhs_eval_us_in_integrator"]:
                res["python_over_numba_rhs"] = round(py["rhs_call_us"] / res["rhs_eval_us_in_integrator"])
            res["period_ms_python"] = round(py["period_us"] / 1e3, 1)
            res["python_over_numba_period"] = round(py["period_us"] / jit["period_us"])
        if cold:
            res["jit_compile_s_cold"] = round(cold["first_step_s"], 1)   # step_period
            # aux_outputs (measure, truth), fk_newton, hand_jacobian
            res["jit_compile_s_cold_outputs_kinematics"] = round(cold["first_outputs_kinematics_s"], 1)
    if closed_loop_repeats > 0:
        res["closed_loop"] = closed_loop(experiments, closed_loop_repeats, preset)
    if run_all:
        res.update(_run_all())
    return res


def _open_loop_duties(T: float) -> np.ndarray:
    """The default ``experiments/open-loop.toml`` pattern (every valve alike), 4.5 s."""
    times, duties = [0.0, 0.5, 1.5, 2.5, 3.5], [0.0, 0.45, 0.38, 0.6, 0.0]
    n = int(round(4.5 / T))
    return np.array([np.full(6, duties[int(np.searchsorted(times, k * T + 1e-12, side="right")) - 1])
                     for k in range(n)])


def accuracy_table() -> str:
    """Markdown table: pose error of each integrator against the reference, per scenario."""
    from plant_reference import impact_duties

    rig_params, cp = _preset("light")   # a well-conditioned replay (see the module docstring)
    T = rig_params.valve.pwm_period_s
    x_rest = SimulatedRig(rig_params, seed=0, initial="vented").x.copy()
    x2, d2, _ = closed_loop_duties(rig_params, 2.0, cp=cp)
    x5, d5, _ = closed_loop_duties(rig_params, 5.0, cp=cp)
    scenarios = [("closed loop, 2 s", x2, d2), ("closed loop 5 s, first 2 s", x5, d5[:int(round(2.0 / T))]),
                 ("end-stop impacts, 1 s", x_rest, impact_duties()),
                 ("open-loop experiment, 4.5 s", x_rest, _open_loop_duties(T))]
    from pncli.plant.integrator import RTOL

    integrators = [(f"Dormand-Prince 5(4), rtol {RTOL:g} (default)", "default", None),
                   ("RK4, 2e-4 s (former default)", "rk4", 2e-4), ("RK4, 1e-4 s", "rk4", 1e-4),
                   ("RK4, 5e-5 s", "rk4", 5e-5)]
    refs = [integrate_reference(rig_params, D, x0) for _, x0, D in scenarios]
    head = ("| integrator | " + " | ".join(nm for nm, _, _ in scenarios)
            + " | rhs evaluations per period (closed loop 2 s) |")
    lines = [head, "|" + "---|" * (len(scenarios) + 2)]
    for label, kind, h in integrators:
        cells, evals = [], None
        for (_, x0, D), Xr in zip(scenarios, refs):
            if kind == "rk4":
                X, ev = simulate_rk4(rig_params, D, x0, h, full_output=True)
            else:
                X, ev = simulate_fast(rig_params, D, x0, kind, h, full_output=True)
            evals = ev / len(D) if evals is None else evals
            e = pose_errors(X, Xr)
            cells.append(f"{e['position_m'] * 1e6:.3g} um / {e['angle_deg']:.2g} deg")
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {evals:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per repeat")
    ap.add_argument("--rig", default="paper", choices=("paper", "light"), help="rig preset timed")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-run-all", action="store_true", help="skip timing `pncli run all`")
    ap.add_argument("--no-reference", action="store_true", help="skip the reference integrator")
    ap.add_argument("--no-python", action="store_true",
                    help="skip the pure-Python rhs and the cold-compile subprocesses")
    ap.add_argument("--accuracy", action="store_true",
                    help="print only the accuracy table against the reference (markdown)")
    ap.add_argument("--closed-loop-repeats", type=int, default=3,
                    help="runs per experiment for the closed-loop RTF (0: skip)")
    ap.add_argument("--experiments", default=None,
                    help="comma-separated experiments for the closed-loop RTF (default: all)")
    ap.add_argument("--closed-loop-only", action="store_true", help="time only the closed-loop runs")
    a = ap.parse_args(argv)
    if a.accuracy:
        print(accuracy_table())
        return
    exps = a.experiments.split(",") if a.experiments else None
    if a.closed_loop_only:
        res = {"rig": a.rig, "closed_loop": closed_loop(exps, max(a.closed_loop_repeats, 1), a.rig)}
    else:
        res = measure(a.seconds, a.repeats, run_all=not a.no_run_all, reference=not a.no_reference,
                      python=not a.no_python, preset=a.rig, closed_loop_repeats=a.closed_loop_repeats,
                      experiments=exps)
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            if k == "closed_loop":
                for name, r in v.items():
                    print(f"{'closed_loop ' + name:28s} {r}")
            else:
                print(f"{k:28s} {v}")


if __name__ == "__main__":
    main()
