"""A run killed or interrupted mid-way still leaves a record that says why."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from emulator_process import long_open_loop
from pncli.recorder import open_record, recover

CHILD = """
import sys
from pncli.app.cli import main
main(["run", "open-loop", "--config", sys.argv[2], "--out", sys.argv[1], "--json"])
"""


def start_run(out: Path):
    """A long open-loop run (:func:`emulator_process.long_open_loop`): still ticking when signalled."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    out.parent.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen([sys.executable, "-c", CHILD, str(out), long_open_loop(out.parent)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)


def wait_for_messages(path: Path, proc, min_bytes=300_000, timeout=60):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if path.exists() and path.stat().st_size > min_bytes:
            return
        if proc.poll() is not None:
            raise AssertionError(f"run ended early: {proc.stderr.read().decode()[-500:]}")
        time.sleep(0.05)
    raise AssertionError("record did not grow")


def signal_mid_run(out: Path, sig) -> int:
    """Start a long run, wait until its record holds data, send ``sig``; exit code."""
    p = start_run(out)
    wait_for_messages(out / "record.mcap", p)
    p.send_signal(sig)
    return p.wait(timeout=60)


def test_sigint_gives_a_finalised_record_marked_interrupted(tmp_path):
    out = tmp_path / "run"
    assert signal_mid_run(out, signal.SIGINT) == 130
    rd = open_record(out / "record.mcap")
    assert not rd.truncated and rd.status == "interrupted"
    assert "Ctrl-C" in rd.summary["reason"]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["checks"] == []
    assert rd.message_count("/sensors") > 100


def test_sigkill_leaves_complete_chunks_that_recover_makes_whole(tmp_path):
    out = tmp_path / "run"
    assert signal_mid_run(out, signal.SIGKILL) == -signal.SIGKILL
    rd = open_record(out / "record.mcap")
    assert rd.truncated and rd.status == "truncated"
    n = rd.message_count("/sensors")
    assert n > 100
    fixed = recover(out / "record.mcap")
    rd2 = open_record(fixed)
    assert not rd2.truncated and rd2.status == "interrupted"
    assert rd2.message_count("/sensors") == n
    seq = rd2.array("/sensors", "seq")[:, 0]
    assert (seq == seq[0] + range(len(seq))).all()  # every message of the complete chunks, in order


def _children(pid: int) -> list[str]:
    """The process ids whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[1] == str(pid):
            out.append(stat.parent.name)
    return out


SWEEP = """
import sys
from pncli.app.cli import main
main(["sweep", "compliance-frequency", "--grid", "kd_N_per_mm=3:6:1", "--workers", "2", "--out", sys.argv[1]])
"""


def test_sigterm_on_a_sweep_stops_its_points_and_its_workers(tmp_path):
    """`pncli sweep` on this machine's workers: SIGTERM ends the points running as a run ends
    (interrupted, record finalised), leaves no worker behind, exits 130."""
    out = tmp_path / "sweep"
    p = subprocess.Popen([sys.executable, "-c", SWEEP, str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    t0 = time.time()
    while not list(out.glob("*/record.mcap")) or min(f.stat().st_size for f in out.glob("*/record.mcap")) < 300_000:
        assert p.poll() is None, p.stderr.read().decode()[-500:]
        assert time.time() - t0 < 90, "no point started recording"
        time.sleep(0.05)
    workers = _children(p.pid)
    assert workers, "the sweep runs its points in worker processes"
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=60) == 130
    assert "terminated by SIGTERM" in p.stderr.read().decode()
    for pid in workers:   # every worker ended with the sweep
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text()
    statuses = {}
    for f in out.glob("*/record.mcap"):
        rd = open_record(f)
        assert not rd.truncated
        statuses[f.parent.name] = rd.status
    assert "interrupted" in statuses.values()


def test_an_interrupt_behind_a_compiled_call_is_an_interrupt():
    """Ctrl-C pending when a numba function returns arrives as SystemError(s) caused by it."""
    from pncli.errors import interrupt_behind
    ki = KeyboardInterrupt()
    inner = SystemError("<function _numba_unpickle> returned a result with an exception set")
    inner.__cause__ = ki
    outer = SystemError("CPUDispatcher(<function aux_outputs>) returned a result with an exception set")
    outer.__cause__ = inner
    assert interrupt_behind(outer) is ki and interrupt_behind(inner) is ki
    other = SystemError("a real bug")
    other.__cause__ = ValueError("x")
    assert interrupt_behind(other) is None and interrupt_behind(ValueError("x")) is None
    assert interrupt_behind(SystemError("no cause")) is None
