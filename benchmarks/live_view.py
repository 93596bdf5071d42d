"""What watching a run live costs: ``pncli run`` with and without ``--view-connect``.

A rerun gRPC server (``rerun --serve-grpc``, the server a viewer connects to; no window
on this headless machine) takes the live stream; each repeat runs ``pncli run
step-response [--axis AXIS] --json`` once without and once with ``--view-connect`` to it
(the order alternating between repeats), for the simulator and for the serial backend
against ``pncli emulate --mode lockstep`` (a new emulator per run), and reports the
medians of the runs' wall times (``wall_s`` of the summary: the tick loop, the live view's
sends and its final flush; not the start-up of the process) and the overhead
``median(with) / median(without) - 1``.  Also the process wall times (start-up
included) and the number of live sends.

``--inside`` measures instead, in one process on the simulator (no process start-up in
the figures), runs with and without the view alternately: the time spent inside the live
view's calls (sampling, sending, the final flush) as a share of the run's wall time (the
direct cost, steady on a loaded machine where wall-time differences are not), and the
runs' wall and CPU times (all threads, rerun's included).

Usage::

    python benchmarks/live_view.py [--backend sim|serial|both] [--repeats 5] [--axis all|z|...] [--json]
    python benchmarks/live_view.py --inside [--repeats 5] [--axis all|z|...] [--json]

Never a timed test: the machine is shared, each figure is a median.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PNCLI = [sys.executable, "-c", "from pncli.app.cli import main; main()"]
ENV = dict(os.environ, RERUN_ANALYTICS="0")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError(f"nothing listens on port {port}")


def start_rerun_server():
    """``rerun --serve-grpc`` on a free port (its own process group); (process, URL)."""
    exe = Path(sys.executable).with_name("rerun")
    exe = str(exe) if exe.exists() else shutil.which("rerun")
    port = _free_port()
    proc = subprocess.Popen([exe, "--serve-grpc", "--port", str(port)], env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    _wait_port(port)
    return proc, f"rerun+http://127.0.0.1:{port}/proxy"


def stop(proc) -> None:
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def run_once(backend: str, axis: str, out: Path, view_url: str | None) -> dict:
    """One ``pncli run step-response``; its summary plus ``process_wall_s``."""
    emu = None
    args = [*PNCLI, "run", "step-response", "--json", "--out", str(out)]
    if axis != "all":
        args += ["--axis", axis]
    if backend == "serial":
        emu = subprocess.Popen([*PNCLI, "emulate", "--mode", "lockstep"], env=ENV, stdout=subprocess.PIPE,
                               stderr=subprocess.DEVNULL, text=True, start_new_session=True)
        port = emu.stdout.readline().strip()
        args += ["--backend", "serial", "--port", port]
    if view_url:
        args += ["--view-connect", view_url]
    try:
        t0 = time.perf_counter()
        res = subprocess.run(args, env=ENV, capture_output=True, text=True, timeout=600)
        wall = time.perf_counter() - t0
    finally:
        if emu is not None:
            stop(emu)
    try:
        summary = json.loads(res.stdout)
    except ValueError:
        raise RuntimeError(f"pncli run failed ({res.returncode}): {res.stderr.strip()[-500:]}") from None
    summary["process_wall_s"] = wall
    return summary


def measure(backend: str, axis: str, repeats: int, url: str) -> dict:
    walls = {"without": [], "with": []}
    procs = {"without": [], "with": []}
    status, live, aborted = set(), [], []
    with tempfile.TemporaryDirectory() as d:
        for r in range(repeats):
            order = ("without", "with") if r % 2 == 0 else ("with", "without")
            for what in order:
                s = run_once(backend, axis, Path(d) / f"{what}{r}", url if what == "with" else None)
                status.add(s["status"])
                if s["status"] != "completed":  # e.g. a link lost on a loaded machine: not a wall time
                    aborted.append({"with_view": what == "with", "reason": s.get("reason", "")})
                    continue
                walls[what].append(s["wall_s"])
                if what == "with":
                    live.append(s.get("live_view", {}))
                procs[what].append(s["process_wall_s"])
    med = {k: statistics.median(v) for k, v in walls.items()}
    pmed = {k: statistics.median(v) for k, v in procs.items()}
    return {"backend": backend, "axis": axis, "repeats": repeats, "statuses": sorted(status),
            "run_wall_s_without": walls["without"], "run_wall_s_with": walls["with"],
            "median_run_wall_s_without": round(med["without"], 3), "median_run_wall_s_with": round(med["with"], 3),
            "overhead_pct": round(100 * (med["with"] / med["without"] - 1), 2),
            "median_process_wall_s_without": round(pmed["without"], 3),
            "median_process_wall_s_with": round(pmed["with"], 3),
            "live_view": live[-1] if live else {}, "aborted_runs": aborted}


def measure_inside(axis: str, repeats: int, url: str) -> dict:
    """In this process (simulator), runs with and without the live view alternately: the
    time spent inside the live view's calls (:meth:`LiveView.tick`, which samples and
    sends, and :meth:`LiveView.close`) as a share of the run's wall time, and the run's
    wall and CPU times (``time.process_time``: every thread of the process, rerun's
    encoding and gRPC threads included), medians over ``repeats`` pairs."""
    from pncli.experiments.registry import get_experiment
    from pncli.experiments.runner import RunOptions, run_experiment
    from pncli.recorder import live
    spent = [0.0]
    originals = {n: getattr(live.LiveView, n) for n in ("tick", "close")}

    def timed(f):
        def g(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                spent[0] += time.perf_counter() - t0
        return g
    for n, f in originals.items():
        setattr(live.LiveView, n, timed(f))
    res = {"with": {"wall": [], "cpu": [], "inside": []}, "without": {"wall": [], "cpu": [], "inside": []}}
    try:
        cls = get_experiment("step-response")
        overrides = {} if axis == "all" else {"axes": [axis]}
        with tempfile.TemporaryDirectory() as d:
            for r in range(repeats + 1):  # the first pair warms up (JIT, imports)
                for what in (("with", "without") if r % 2 else ("without", "with")):
                    spent[0] = 0.0
                    c0 = time.process_time()
                    s = run_experiment(cls, RunOptions(experiment="step-response", out=Path(d) / f"{what}{r}",
                                                       progress=False, overrides=overrides,
                                                       view_connect=url if what == "with" else None))
                    cpu = time.process_time() - c0
                    if r:
                        res[what]["wall"].append(s["wall_s"])
                        res[what]["cpu"].append(cpu)
                        res[what]["inside"].append(spent[0])
    finally:
        for n, f in originals.items():
            setattr(live.LiveView, n, f)
    med = {w: {k: statistics.median(v) for k, v in d.items()} for w, d in res.items()}
    shares = [100 * i / w for i, w in zip(res["with"]["inside"], res["with"]["wall"])]
    return {"backend": "sim", "axis": axis, "repeats": repeats,
            "median_run_wall_s_without": round(med["without"]["wall"], 3),
            "median_run_wall_s_with": round(med["with"]["wall"], 3),
            "wall_overhead_pct": round(100 * (med["with"]["wall"] / med["without"]["wall"] - 1), 2),
            "median_cpu_s_without": round(med["without"]["cpu"], 3), "median_cpu_s_with": round(med["with"]["cpu"], 3),
            "cpu_overhead_pct": round(100 * (med["with"]["cpu"] / med["without"]["cpu"] - 1), 2),
            "median_inside_live_view_s": round(med["with"]["inside"], 4),
            "median_inside_percent_of_run": round(statistics.median(shares), 2),
            "inside_percent_of_run": [round(x, 2) for x in shares]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", choices=("sim", "serial", "both"), default="both")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--axis", default="all", help="an axis, or all (the six, the default)")
    ap.add_argument("--inside", action="store_true",
                    help="measure the time inside the live view's calls in this process instead (simulator)")
    ap.add_argument("--json", action="store_true", help="print JSON only")
    a = ap.parse_args(argv)
    server, url = start_rerun_server()
    try:
        if a.inside:
            res = measure_inside(a.axis, a.repeats, url)
        else:
            backends = ("sim", "serial") if a.backend == "both" else (a.backend,)
            out = [measure(b, a.axis, a.repeats, url) for b in backends]
    finally:
        stop(server)
    if a.inside:
        if a.json:
            print(json.dumps(res, indent=2))
        else:
            print(f"live view: {res['median_inside_live_view_s']:.3f} s inside its calls = "
                  f"{res['median_inside_percent_of_run']:.1f} % of the run; run wall {res['median_run_wall_s_without']:.3f}"
                  f" -> {res['median_run_wall_s_with']:.3f} s ({res['wall_overhead_pct']:+.1f} %), CPU "
                  f"{res['median_cpu_s_without']:.3f} -> {res['median_cpu_s_with']:.3f} s "
                  f"({res['cpu_overhead_pct']:+.1f} %); medians of {res['repeats']} pairs")
        return 0
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for m in out:
            print(f"{m['backend']:>6s}: run wall median {m['median_run_wall_s_without']:.3f} s without, "
                  f"{m['median_run_wall_s_with']:.3f} s with the live view ({m['overhead_pct']:+.1f} %), "
                  f"{m['repeats']} repeats; process {m['median_process_wall_s_without']:.2f} / "
                  f"{m['median_process_wall_s_with']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
