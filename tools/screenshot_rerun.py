"""Screenshot rerun's web viewer showing an .rrd (or a record), headless: to look at a replay.

The native viewer draws black frames on llvmpipe; rerun's web viewer in Debian's
Chromium under Xvfb renders (WebGL on SwiftShader).  Steps: ``pncli replay LOG --save``
when given a record, ``rerun --web-viewer --web-viewer-port P FILE.rrd`` (serves the
viewer and the file), Chromium under ``xvfb-run`` with a remote-debugging port on the
viewer's URL, a wait, then ``Page.captureScreenshot`` over the DevTools protocol (with
tornado's WebSocket client, a dependency of dask's distributed).  Not a test.

Needs ``apt-get install -y chromium xvfb``.

Usage::

    python tools/screenshot_rerun.py LOG_OR_RRD OUT.png [--wait 25] [--size 1600x1000]
    python tools/screenshot_rerun.py --url http://127.0.0.1:9090/?url=... OUT.png   # any viewer URL
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ENV = dict(os.environ, RERUN_ANALYTICS="0")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, timeout_s: float = 30.0):
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                return r.read()
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)


def _kill(proc) -> None:
    if proc is None or proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def capture(url: str, out: Path, wait_s: float = 25.0, size: str = "1600x1000") -> Path:
    """Open ``url`` in Chromium under Xvfb, wait ``wait_s``, write a PNG screenshot to ``out``."""
    from tornado.ioloop import IOLoop
    from tornado.websocket import websocket_connect
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None or shutil.which("xvfb-run") is None:
        raise SystemExit("needs chromium and xvfb-run: apt-get install -y chromium xvfb")
    w, h = size.split("x")
    port = _free_port()
    profile = tempfile.mkdtemp(prefix="pncli-chromium-")
    cmd = ["xvfb-run", "-a", "-s", f"-screen 0 {w}x{h}x24", chromium, "--no-sandbox", "--no-first-run",
           "--disable-dev-shm-usage", f"--user-data-dir={profile}", f"--remote-debugging-port={port}",
           f"--window-size={w},{h}", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           "--ignore-gpu-blocklist", "--enable-webgl", url]
    browser = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        targets = json.loads(_wait_http(f"http://127.0.0.1:{port}/json"))
        page = next(t for t in targets if t.get("type") == "page")
        time.sleep(wait_s)

        async def shoot():
            ws = await websocket_connect(page["webSocketDebuggerUrl"], max_message_size=1 << 28)
            ws.write_message(json.dumps({"id": 1, "method": "Page.captureScreenshot", "params": {"format": "png"}}))
            while True:
                msg = json.loads(await ws.read_message())
                if msg.get("id") == 1:
                    return base64.b64decode(msg["result"]["data"])
        out.write_bytes(IOLoop.current().run_sync(shoot, timeout=60))
    finally:
        _kill(browser)
        shutil.rmtree(profile, ignore_errors=True)
    return out


def viewer_url(web_port: int, grpc_port: int) -> str:
    """The web viewer's URL showing what the gRPC server on ``grpc_port`` holds."""
    from urllib.parse import quote
    return f"http://127.0.0.1:{web_port}/?url={quote(f'rerun+http://127.0.0.1:{grpc_port}/proxy', safe='')}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", nargs="?", help="a record (record.mcap or its run folder) or an .rrd")
    ap.add_argument("out", help="the PNG to write")
    ap.add_argument("--url", default=None, help="screenshot this viewer URL instead of serving SOURCE")
    ap.add_argument("--wait", type=float, default=25.0, help="seconds to let the viewer load and draw")
    ap.add_argument("--size", default="1600x1000")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if a.url:
        capture(a.url, out, a.wait, a.size)
        print(out)
        return 0
    src = Path(a.source)
    tmp = tempfile.mkdtemp(prefix="pncli-shot-")
    viewer = None
    try:
        if src.suffix != ".rrd":
            rrd = Path(tmp) / "replay.rrd"
            subprocess.run([sys.executable, "-c", "from pncli.app.cli import main; main()", "replay", str(src),
                            "--save", str(rrd)], check=True, env=ENV)
            src = rrd
        rerun = Path(sys.executable).with_name("rerun")
        rerun = str(rerun) if rerun.exists() else shutil.which("rerun")
        web, grpc = _free_port(), _free_port()
        viewer = subprocess.Popen([rerun, "--web-viewer", "--web-viewer-port", str(web), "--port", str(grpc),
                                   str(src)], env=dict(ENV, BROWSER="true"), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, start_new_session=True)
        base = f"http://127.0.0.1:{web}"
        _wait_http(base)
        capture(viewer_url(web, grpc), out, a.wait, a.size)
    finally:
        _kill(viewer)
        shutil.rmtree(tmp, ignore_errors=True)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
