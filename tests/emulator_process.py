"""``python -m pncli.emulator`` in its own process, for the serial tests (a real-time device must
not share the GIL with the host under test)."""

import json
import signal
import subprocess
import sys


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
