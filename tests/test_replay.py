"""Behaviour of replay (rerun), the 3-D scene, and the recorder's CLI commands."""

from __future__ import annotations

import json
import os
import signal
import shutil
import subprocess
import sys
from pathlib import Path

import click
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pncli.app.cli_recorder import COMMANDS
from pncli.errors import PncliError
from pncli.recorder import Recorder, open_record
from pncli.recorder.replay import TIMELINE, send
from pncli.recorder.scene import (geometry_from_metadata, hemisphere_wire, leg_segments,
                                  pose_track)
from pncli.recorder.synthetic import demo_geometry, write_demo_record
from pncli.recorder.topics import SPEC


def _rerun_cli() -> str | None:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


RERUN = _rerun_cli()
ENV = dict(os.environ, RERUN_ANALYTICS="0")
needs_rerun = pytest.mark.skipif(RERUN is None, reason="rerun CLI not installed")


def _rerun(*args, timeout=20):
    return subprocess.run([RERUN, *args], capture_output=True, text=True, timeout=timeout, env=ENV)


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("demo") / "record.mcap"
    write_demo_record(path, seconds=2.0)
    return path


@click.group()
def _main():
    """Stand-in for the main group: registers the recorder's commands."""


for _cmd in COMMANDS:
    _main.add_command(_cmd)


def _invoke(*args):
    """Run a command as the main CLI does: PncliError -> 'error: ...', exit 2."""
    res = CliRunner().invoke(_main, [str(a) for a in args])
    if isinstance(res.exception, PncliError):
        return 2, f"error: {res.exception}"
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    return res.exit_code, res.output


# -- scene -------------------------------------------------------------------------

def test_legs_join_base_and_moved_platform_joints(demo):
    rd = open_record(demo)
    geom = geometry_from_metadata(rd.metadata)
    track = pose_track(rd, geom.centre_height_m)
    assert track.source == "/tf"
    segs = leg_segments(geom, track)
    assert segs.shape == (len(track.t_s), 6, 2, 3)
    np.testing.assert_allclose(segs[:, :, 0], np.broadcast_to(geom.base_joints_m, segs[:, :, 0].shape))
    # a rigid platform: distances between platform joints never change
    d = np.linalg.norm(segs[:, :, 1, None] - segs[:, None, :, 1], axis=-1)
    np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape), atol=1e-12)
    # each top end is the pose applied to its platform joint (checked against /controller h
    # through an independent rotation matrix)
    h = rd.array("/controller", "h")[7] / 1.02  # the demo logs /tf with h, /controller with 1.02 h
    r, p, y = h[3:]
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    top = geom.platform_joints_m @ (Rz @ Ry @ Rx).T + h[:3] + [0, 0, geom.centre_height_m]
    np.testing.assert_allclose(segs[7, :, 1], top, atol=1e-12)


def test_hemisphere_wire_lies_on_the_shell():
    strips = hemisphere_wire(0.07, centre=(0.0, 0.0, 0.01))
    pts = np.vstack(strips)
    np.testing.assert_allclose(np.linalg.norm(pts - [0, 0, 0.01], axis=1), 0.07, rtol=1e-12)
    assert pts[:, 2].min() >= 0.01 - 1e-12


def test_pose_falls_back_to_controller_h(tmp_path):
    path = tmp_path / "r.mcap"
    h = [0.001, 0.0, 0.002, 0.0, 0.0, np.pi / 2]
    with Recorder(path, {"geometry": demo_geometry()}) as rec:
        rec.log("/controller", 0.0, h=h)
    track = pose_track(open_record(path), centre_height_m=0.0046)
    assert track.source == "/controller"
    np.testing.assert_allclose(track.translation_m[0], [0.001, 0.0, 0.0066])
    np.testing.assert_allclose(track.quat_xyzw[0], [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)


# -- sending to rerun --------------------------------------------------------------

class _FakeStream:
    def __init__(self):
        self.static, self.rows = [], {}

    def log(self, entity, arch, static=False):
        self.static.append(entity)

    def send_columns(self, entity, indexes, columns):
        (tc,) = indexes
        assert tc.timeline_name() == TIMELINE
        self.rows[entity] = self.rows.get(entity, 0) + len(tc.as_arrow_array())


def test_speed_paces_in_wall_time_and_sends_every_row(demo):
    rd = open_record(demo)
    sleeps, now = [], [0.0]

    def sleep(dt):
        sleeps.append(dt)
        now[0] += dt

    fake = _FakeStream()
    notes = send(rd, fake, speed=4.0, slice_s=0.1, sleep=sleep, clock=lambda: now[0])
    assert notes == []
    n = rd.message_count("/sensors")
    for entity in ("world/platform", "world/legs", "plots/links", "plots/hand/x", "plots/force/sensed"):
        assert fake.rows[entity] == n
    assert fake.rows["events"] == rd.message_count("/events")
    # 2 s of device time at 4x: the sender waits ~0.5 s in total, slice by slice
    assert len(sleeps) >= 15
    assert sum(sleeps) == pytest.approx(2.0 / 4.0, abs=0.03)
    fast = _FakeStream()
    slept = []
    send(rd, fast, speed=0.0, sleep=slept.append)
    assert slept == [] and fast.rows == fake.rows


@needs_rerun
def test_replay_save_writes_a_verified_rrd_with_transforms_and_series(demo, tmp_path):
    out = tmp_path / "demo.rrd"
    code, text = _invoke("replay", demo, "--save", out)
    assert code == 0, text
    assert out.stat().st_size > 0
    res = _rerun("rrd", "verify", str(out))
    assert res.returncode == 0, res.stderr
    printed = _rerun("rrd", "print", str(out)).stdout
    lines: dict[str, str] = {}  # entity -> its chunks' column lists
    for ln in printed.splitlines():
        if " - data columns" in ln:
            entity = ln.split(" - ")[1].split(" ")[0]
            lines[entity] = lines.get(entity, "") + ln
    assert "Transform3D:translation" in lines["/world/platform"]
    assert "LineStrips3D:strips" in lines["/world/legs"]
    assert "Arrows3D:vectors" in lines["/world/contact/force"]
    for entity in ("/plots/hand/x", "/plots/links", "/plots/pressure", "/plots/duties",
                   "/plots/force/estimated", "/plots/force/sensed"):
        assert "Scalars:scalars" in lines[entity]


@needs_rerun
def test_rerun_mcap_convert_decodes_every_field(demo, tmp_path):
    out = tmp_path / "conv.rrd"
    res = _rerun("mcap", "convert", str(demo), "-o", str(out))
    assert res.returncode == 0, res.stderr
    printed = _rerun("rrd", "print", "-vv", str(out)).stdout.splitlines()
    types = {}  # schema name -> Arrow type of its message column
    for i, ln in enumerate(printed):
        if "RowId" in ln and ":message" in ln:
            cells = ln.split("┆")
            for j, c in enumerate(cells):
                if ":message" in c:
                    type_row = next(r for r in printed[i + 1:i + 4] if "type:" in r)
                    types[c.strip(" │").split(":")[0]] = type_row.split("┆")[j]
    for topic, (name, fields) in SPEC.items():
        assert name in types, topic
        for f, ftype, _ in fields:
            assert f'"{f}"' in types[name], (topic, f)
        if any(t == "repeated double" for _, t, _ in fields):
            assert "List(non-null Float64)" in types[name]
    printed = "\n".join(printed)
    assert "Transform3D:translation" in printed  # /tf is understood as a transform


# -- CLI ---------------------------------------------------------------------------

def test_cli_bad_input_exit_2_one_line(tmp_path, demo):
    (tmp_path / "x.txt").write_text("not mcap")
    for args in (("replay", tmp_path / "missing.mcap", "--save", tmp_path / "o.rrd"),
                 ("replay", tmp_path / "x.txt"),
                 ("replay", demo, "--save", tmp_path / "o.rrd", "--connect", "rerun+http://x/proxy"),
                 ("export", tmp_path / "x.txt"),
                 ("logs", "recover", tmp_path / "missing"),
                 ("logs", "--dir", tmp_path / "nope")):
        code, text = _invoke(*args)
        assert code == 2 and text.startswith("error: ") and "\n" not in text.strip(), (args, text)


def test_logs_lists_runs_and_recovers(tmp_path):
    logs = tmp_path / "logs"
    done = logs / "2026-01-01_fig5"
    done.mkdir(parents=True)
    write_demo_record(done / "record.mcap", seconds=0.3)
    (done / "summary.json").write_text(json.dumps({
        "experiment": "fig5", "backend": "sim", "status": "completed",
        "checks": [{"name": "a", "passed": True}, {"name": "b", "passed": False}]}))
    dead = logs / "2026-01-02_fig7"
    dead.mkdir()
    rec = write_demo_record(dead / "record.mcap", seconds=3.0, finish=False, chunk_size=16 * 1024)
    rec._file.close()  # the writer "dies": no summary, no footer
    rec.finished = True
    code, text = _invoke("logs", "--dir", logs, "--json")
    assert code == 0
    runs = {Path(r["path"]).name: r for r in json.loads(text)}
    assert runs["2026-01-01_fig5"]["checks_passed"] == 1 and runs["2026-01-01_fig5"]["checks_total"] == 2
    assert runs["2026-01-01_fig5"]["status"] == "completed"
    assert runs["2026-01-02_fig7"]["status"] == "truncated"
    assert runs["2026-01-02_fig7"]["experiment"] == "demo"
    code, text = _invoke("logs", "--dir", logs)
    assert code == 0 and "fig5" in text and "1/2" in text and "truncated" in text
    code, text = _invoke("logs", "recover", dead)
    assert code == 0 and "status interrupted" in text
    rd = open_record(dead / "record.mcap")
    assert not rd.truncated and rd.status == "interrupted"
    code, text = _invoke("logs", "--dir", logs, "--json")
    assert {r["status"] for r in json.loads(text)} == {"completed", "interrupted"}


@pytest.mark.parametrize("fmt,names", [("csv", "units"), ("parquet", "units"), ("csv", "record")])
def test_export_tables_equal_the_reader(demo, tmp_path, fmt, names):
    from pncli.recorder.units import named
    code, text = _invoke("export", demo, "--format", fmt, "--out", tmp_path / "x", "--names", names)
    assert code == 0, text
    rd = open_record(demo)
    units = json.loads((tmp_path / "x" / "units.json").read_text())
    for topic in rd.topics():
        f = tmp_path / "x" / f"{topic.strip('/').replace('/', '_')}.{fmt}"
        back = pd.read_csv(f) if fmt == "csv" else pd.read_parquet(f)
        want = rd.table(topic)
        if names == "units":
            want = named(topic, want)[0]
        assert list(back.columns) == list(want.columns)
        assert set(units[f.name]) == set(want.columns)
        num = want.select_dtypes("number").columns
        np.testing.assert_array_equal(back[num].to_numpy(float), want[num].to_numpy(float))
    meta = json.loads((tmp_path / "x" / "metadata.json").read_text())
    assert meta["run"]["experiment"] == "demo"
    assert (tmp_path / "x" / "attachments" / "experiment.toml").read_bytes() == rd.attachments["experiment.toml"]


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@needs_rerun
def test_replay_connect_streams_to_a_running_viewer(demo, tmp_path):
    import socket
    import time
    port = _free_port()
    # its own process group: the `rerun` script starts the viewer binary as a child, which a
    # kill of the script alone would leave running
    server = subprocess.Popen([RERUN, "--serve-grpc", "--port", str(port)], env=ENV,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    try:
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        t0 = time.monotonic()
        code, text = _invoke("replay", demo, "--connect", f"rerun+http://127.0.0.1:{port}/proxy",
                             "--speed", "8")
        elapsed = time.monotonic() - t0
        assert code == 0, text
        assert elapsed >= 2.0 / 8 - 0.05  # paced: 2 s of record at 8x takes >= 0.25 s
    finally:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait()


def test_export_names_and_units(demo, tmp_path):
    import pyarrow.parquet as pq
    code, text = _invoke("export", demo, "--format", "parquet", "--out", tmp_path / "x")
    assert code == 0, text
    rd = open_record(demo)
    t = pq.read_table(tmp_path / "x" / "controller.parquet")
    assert t.schema.field("h_x_m").metadata == {b"unit": b"m"}
    assert t.schema.field("h_ref_yaw_rad").metadata == {b"unit": b"rad"}
    np.testing.assert_array_equal(t.column("h_roll_rad").to_numpy(), rd.array("/controller", "h")[:, 3])
    s = pq.read_table(tmp_path / "x" / "sensors.parquet")
    np.testing.assert_array_equal(s.column("pressure_c_Pa").to_numpy(), rd.array("/sensors", "pressure_Pa")[:, 2])
    assert s.schema.field("pressure_c_Pa").metadata == {b"unit": b"Pa"}
    assert s.schema.metadata[b"pncli.topic"] == b"/sensors"


def test_export_window_and_topics(demo, tmp_path):
    code, text = _invoke("export", demo, "--out", tmp_path / "x", "--start", "0.5", "--end", "1.0",
                         "--topics", "/sensors,/tf", "--json")
    assert code == 0, text
    doc = json.loads(text)
    assert set(doc["rows"]) == {"/sensors", "/tf"}
    back = pd.read_csv(tmp_path / "x" / "sensors.csv")
    t = open_record(demo).table("/sensors")["t_s"].to_numpy()
    assert len(back) == ((t >= 0.5 - 1e-9) & (t <= 1.0 + 1e-9)).sum() == doc["rows"]["/sensors"]
    assert back["t_s"].min() >= 0.5 - 1e-9 and back["t_s"].max() <= 1.0 + 1e-9
    assert not (tmp_path / "x" / "command.csv").exists()
    code, text = _invoke("export", demo, "--out", tmp_path / "y", "--topics", "/nope")
    assert code == 2 and text.startswith("error: no topic /nope")
    code, text = _invoke("export", demo, "--out", tmp_path / "y", "--start", "2", "--end", "1")
    assert code == 2 and text.startswith("error: ")


def test_info_json_lists_topics_metadata_and_checks(tmp_path):
    from pncli.recorder.metadata import provenance
    path = tmp_path / "r.mcap"
    rec = write_demo_record(path, seconds=1.0, finish=False)
    rec.finish({"checks": [{"name": "rms_pct", "value": 1.0, "limit": 5.0, "op": "<", "passed": True},
                           {"name": "lag_ms", "value": 9.0, "limit": 5.0, "op": "<", "passed": False}]})
    code, text = _invoke("info", path, "--json")
    assert code == 0, text
    info = json.loads(text)
    rd = open_record(path)
    by = {t["topic"]: t for t in info["topics"]}
    assert set(by) == set(rd.topics())
    for topic, t in by.items():
        assert t["count"] == rd.message_count(topic)
    assert by["/sensors"]["schema"] == "pncli.SensorSample"
    assert by["/sensors"]["rate_hz"] == pytest.approx(100.0, rel=1e-6)
    assert info["duration_s"] == pytest.approx(info["end_t_s"] - info["start_t_s"])
    assert info["checks_total"] == 2 and info["checks_passed"] == 1
    assert info["run"]["experiment"] == "demo"
    code, text = _invoke("info", path)
    assert code == 0 and "/sensors" in text and "[FAIL] lag_ms" in text
    stamp = provenance(["pncli", "run", "x"])
    assert stamp["command_line"] == ["pncli", "run", "x"]
    assert stamp["git_dirty"] in (True, False, None) and "numpy" in stamp["dependencies"]


def test_replay_tares_the_estimate_and_colours_each_series(tmp_path):
    from pncli.recorder.replay import build_streams, tare_time
    path = tmp_path / "t.mcap"
    rec = write_demo_record(path, seconds=1.0, finish=False)
    rec.event(0.6, "tared: the estimate is the external force from here")
    rec.finish()
    rd = open_record(path)
    assert tare_time(rd) == pytest.approx(0.6)
    static, streams, _ = build_streams(rd)
    est = next(s for s in streams if s.entity == "plots/force/estimated")
    assert est.t_s.min() >= 0.6 - 1e-9
    lines = dict(static)
    for entity in ("plots/hand/x", "plots/links", "plots/pressure"):
        colours = lines[entity].colors.as_arrow_array().to_pylist()
        assert len(set(colours)) == len(colours) > 1, entity
    hand = lines["plots/hand/x"].colors.as_arrow_array().to_pylist()
    truth = lines["plots/hand/x/truth"].colors.as_arrow_array().to_pylist()
    assert truth[0] not in hand
    # the hand vector in mm: the series is the record's metres times 1000
    x = next(s for s in streams if s.entity == "plots/hand/x")
    col = x.make(slice(10, 11))[0]
    h_x, h_ref_x, _ = np.asarray(col.as_arrow_array().flatten())
    assert h_x == pytest.approx(rd.array("/controller", "h")[10, 0] * 1e3, rel=1e-12) and h_x != 0
    assert h_ref_x == pytest.approx(rd.array("/controller", "h_ref")[10, 0] * 1e3, rel=1e-12)
