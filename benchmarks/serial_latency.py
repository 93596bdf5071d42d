"""Latency of the serial host loop against the real-time emulator on a pty.

The emulator (``python -m pncli.emulator --mode realtime``) runs in a subprocess and
streams a SAMPLE every 10 ms on absolute deadlines; this process runs the host loop of
:class:`~pncli.backends.serial.SerialBackend`, answering every sample with a COMMAND
(a slow sinusoidal duty pattern, so the plant moves).

Reported (host side): sample-to-command latency median / p99 / max (ms, from the read
that completed the SAMPLE to the write of the COMMAND), deadline misses (commands the
device did not apply on the tick they were due, from ``applied_seq``), late commands
(latency above one period), frames lost (sequence gaps) and corrupted, stale samples
dropped.  Device side (from the emulator's ``--stats``): round trip SAMPLE write ->
COMMAND read, missing and late commands, tick lateness of the emulator's own clock.

Usage::

    python benchmarks/serial_latency.py [--seconds 60] [--json] [--tcp] [--seed N] [--rt-priority N]

``--rt-priority N`` runs both processes at ``SCHED_FIFO`` priority N (what a deployed
control loop should do); without it they compete with everything else on the machine.
"""

from __future__ import annotations

import os

for _v in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from pncli.backends.base import LinkLost  # noqa: E402
from pncli.backends.serial import SerialBackend  # noqa: E402
from pncli.protocol.messages import DeviceState, FaultFlag  # noqa: E402
from pncli.protocol.rt import request_realtime  # noqa: E402

__all__ = ["run", "main"]

TARGET_P99_MS = 2.0


def _pattern(k: int) -> np.ndarray:
    """Duties in [0.2, 0.8], a 0.5 Hz sine with a phase per valve."""
    return 0.5 + 0.3 * np.sin(2 * math.pi * 0.5 * k * 0.01 + np.arange(6) * math.pi / 3)


def run(seconds: float, seed: int = 0, tcp: bool = False, rt_priority: int = 0) -> dict:
    """Start the emulator, run the host loop for ``seconds``, return the statistics."""
    with tempfile.TemporaryDirectory() as tmp:
        stats_path = Path(tmp) / "device.json"
        cmd = [sys.executable, "-m", "pncli.emulator", "--mode", "realtime", "--seed", str(seed),
               "--stats", str(stats_path), "--rt-priority", str(rt_priority)] + (
                   ["--tcp", "127.0.0.1:0"] if tcp else ["--pty"])
        sched = request_realtime(rt_priority)
        emu = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        link_lost: list[str] = []
        try:
            port = emu.stdout.readline().strip()
            if not port:
                raise RuntimeError("emulator did not start: " + emu.stderr.read())
            # the loop below handles trips and link losses itself and counts them: no budget
            backend = SerialBackend(port, max_rearms=1_000_000, max_reconnects=0)
            backend.connect()
            t_end = time.perf_counter() + seconds
            n = 0
            while time.perf_counter() < t_end:
                try:
                    obs = backend.get_observation()
                    if obs.faults & FaultFlag.WATCHDOG and backend.device_state == DeviceState.SAFE:
                        backend.rearm()      # the device went SAFE: re-arm and go on
                    backend.send_action(_pattern(obs.seq))
                    n += 1
                except LinkLost as e:
                    link_lost.append(str(e))
                    backend.reconnect()
            host = backend.timing()
            trips = host["faults_reported"]
            backend.disconnect()
        finally:
            if emu.poll() is None:
                emu.send_signal(signal.SIGINT)
            try:
                emu.wait(10)
            except subprocess.TimeoutExpired:
                emu.kill()
        device = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    ok = (host["deadline_misses"] == 0 and host["late_commands"] == 0 and host["latency_p99_ms"] is not None
          and host["latency_p99_ms"] < TARGET_P99_MS and not link_lost and trips == 0)
    return {
        "seconds": seconds, "transport": "tcp" if tcp else "pty", "cycles": n, "scheduling": sched,
        "load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count(),
        "latency_median_ms": host["latency_median_ms"], "latency_p99_ms": host["latency_p99_ms"],
        "latency_max_ms": host["latency_max_ms"], "deadline_misses": host["deadline_misses"],
        "late_commands": host["late_commands"], "frames_lost": host["frames_lost"],
        "frames_corrupt": host["frames_corrupt"], "samples_stale": host["samples_stale"],
        "sample_interval_max_ms": host["sample_interval_max_ms"], "link_lost": link_lost,
        "watchdog_trips": trips,
        "device": {k: device.get(k) for k in (
            "ticks", "round_trip_median_ms", "round_trip_p99_ms", "round_trip_max_ms", "commands_missing",
            "commands_late", "late_ticks", "overrun_ticks", "tick_lateness_median_ms", "tick_lateness_p99_ms",
            "tick_lateness_max_ms", "device_watchdog_trips")},
        "target": {"deadline_misses": 0, "latency_p99_ms_below": TARGET_P99_MS}, "pass": bool(ok),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tcp", action="store_true", help="use the TCP transport instead of a pty")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="SCHED_FIFO priority of host and emulator (Linux, needs CAP_SYS_NICE; 0 = normal)")
    a = ap.parse_args(argv)
    r = run(a.seconds, a.seed, a.tcp, a.rt_priority)
    if a.json:
        print(json.dumps(r, indent=2))
    else:
        d = r["device"]
        print(f"{r['cycles']} cycles in {r['seconds']:.0f} s over {r['transport']} (scheduling {r['scheduling']}, "
              f"load {r['load_average_1min']:.2f} on {r['cpus']} CPUs)")
        print(f"latency ms: median {r['latency_median_ms']:.3f}  p99 {r['latency_p99_ms']:.3f}  "
              f"max {r['latency_max_ms']:.3f}")
        print(f"deadline misses {r['deadline_misses']}  late commands {r['late_commands']}  "
              f"frames lost {r['frames_lost']}  corrupt {r['frames_corrupt']}  stale {r['samples_stale']}  "
              f"watchdog trips {r['watchdog_trips']}")
        print(f"device: round trip ms median {d['round_trip_median_ms']:.3f} p99 {d['round_trip_p99_ms']:.3f} "
              f"max {d['round_trip_max_ms']:.3f}; missing commands {d['commands_missing']}; "
              f"late ticks {d['late_ticks']}")
        print("PASS" if r["pass"] else "FAIL")
    return 0 if r["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
