"""The emulator for the serial tests: in its own process (:class:`EmulatorProcess`, ``python -m
pncli.emulator``: a real-time device must not share the GIL with the host under test) or on a
thread of this one (:func:`serving`); and the short open-loop run they drive (:func:`run_open_loop`)."""

import contextlib
import json
import signal
import subprocess
import sys

from pncli.emulator import PtyTransport, TcpTransport
from pncli.experiments.registry import get_experiment
from pncli.experiments.runner import RunOptions, run_experiment

#: a short open-loop run (1 s) that still moves the rods
SHORT = {"duration_s": 1.0, "times_s": [0.0, 0.3], "duties": [0.0, 0.45]}


@contextlib.contextmanager
def serving(emulator_cls, device, mode="lockstep", plan=None, tcp=False, **kw):
    """``emulator_cls(device, transport, ...)`` (the Python emulator or the firmware's) serving on
    a pty (or TCP) in a thread of this process; stopped, its transport closed and its error
    raised when the block ends."""
    tr = TcpTransport() if tcp else PtyTransport()
    emu = emulator_cls(device, tr, mode=mode, faults=plan, **kw).start()
    try:
        yield emu
    finally:
        emu.stop()
        emu.join(2)
        tr.close()
        assert emu.error is None, emu.error


def long_open_loop(folder) -> str:
    """An open-loop experiment file of 600 s of device time (the bound) (a few s of wall time): a run that is
    surely still ticking when a test signals it (a step response now ends in a third of a second)."""
    from pncli.experiments.base import experiments_dir
    text = (experiments_dir() / "open-loop.toml").read_text().replace("duration_s = 4.5", "duration_s = 600.0")
    assert "duration_s = 600.0" in text
    path = folder / "long-open-loop.toml"
    path.write_text(text)
    return str(path)


def run_open_loop(emu, tmp_path, name="run", **over):
    """:data:`SHORT` (with ``over``) over the serial backend against ``emu`` (a URL, an
    :class:`EmulatorProcess` or an emulator of :func:`serving`)."""
    url = emu if isinstance(emu, str) else emu.url if isinstance(emu, EmulatorProcess) else emu.transport.url
    return run_experiment(get_experiment("open-loop"),
                          RunOptions("open-loop", overrides=dict(SHORT, **over), backend="serial",
                                     port=url, out=tmp_path / name, progress=False))


class EmulatorProcess:
    """Start the emulator (``firmware=True``: the C firmware in the loop) on a pty or TCP;
    :meth:`stop` ends it and returns its ``--stats``."""

    def __init__(self, tmp_path, mode="realtime", plan: dict | None = None, tcp=False, firmware=False):
        import tomli_w
        self.stats_path = tmp_path / ("fw-stats.json" if firmware else "emulator-stats.json")
        cmd = [sys.executable, "-m", "pncli.emulator"] + (["--firmware"] if firmware else []) + [
            "--mode", mode, "--seed", "7", "--stats", str(self.stats_path)] + (
            ["--tcp", "127.0.0.1:0"] if tcp else ["--pty"])
        if plan:
            f = tmp_path / "plan.toml"
            f.write_text(tomli_w.dumps(plan))
            cmd += ["--faults", str(f)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.url = self.proc.stdout.readline().strip()
        assert self.url, self.proc.stderr.read()

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        self.proc.wait(20)
        return json.loads(self.stats_path.read_text())
