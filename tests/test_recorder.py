"""Behaviour of the recorder: round trips, crash safety, recovery, bad input."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from pncli.errors import PncliError
from pncli.kinematics.rotations import quat_to_matrix
from pncli.recorder import TOPICS, Recorder, open_record, recover
from pncli.recorder import metadata as md
from pncli.recorder.recover import RECOVERED_REASON
from pncli.recorder.topics import SPEC, array_length
from pncli.recorder.writer import DEFAULT_CHUNK_SIZE

ROOT = Path(__file__).resolve().parents[1]
CENTRE = 0.0046


def _value(ftype: str, comment: str, rng):
    if ftype == "double":
        return float(rng.normal())
    if ftype == "repeated double":
        return rng.normal(size=array_length(comment))
    if ftype == "int64":
        return int(rng.integers(-2**40, 2**40))
    if ftype == "uint32":
        return int(rng.integers(0, 2**32))
    if ftype == "bool":
        return bool(rng.integers(0, 2))
    return "text é " + str(rng.integers(0, 100))


def _rot(h):
    r, p, y = h[3:]
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def test_round_trip_every_topic(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "r.mcap"
    sent = {t: [] for t in SPEC}
    poses, contacts = [], []
    with Recorder(path, {"run": {"experiment": "rt"}}, centre_height_m=CENTRE) as rec:
        for k in range(20):
            t = 0.01 * k
            for topic, (_, fields) in SPEC.items():
                vals = {n: _value(ty, c, rng) for n, ty, c in fields if n != "t_s"}
                rec.log(topic, t, **vals)
                sent[topic].append((t, vals))
            h = rng.normal(scale=0.3, size=6)
            rec.log_pose(t, h)
            poses.append(h)
            p, f = rng.normal(size=3), rng.normal(size=3)
            rec.log_contact(t, p, f)
            contacts.append((p, f))
            rec.event(t, f"event {k}")
    rd = open_record(path)
    assert not rd.truncated and rd.status == "completed"
    assert set(rd.topics()) == set(TOPICS) - {"/scene", "/legs"}  # no geometry record
    ev = rd.table("/events")
    assert ev["text"].tolist() == [f"event {k}" for k in range(20)]
    np.testing.assert_allclose(ev["t_s"].to_numpy(), [0.01 * k for k in range(20)], atol=1e-9)
    for topic, rows in sent.items():
        df = rd.table(topic)
        assert len(df) == len(rows)
        np.testing.assert_array_equal(df["t_s"].to_numpy(), [t for t, _ in rows])
        for name, ftype, _ in SPEC[topic][1]:
            if name == "t_s":
                continue
            got = rd.array(topic, name) if ftype.startswith("repeated") else df[name].to_numpy()
            want = np.array([v[name] for _, v in rows])
            if ftype == "string":
                assert list(got) == list(want)
            else:
                np.testing.assert_array_equal(got, want)  # exact: doubles survive unchanged
    tf = rd.table("/tf")
    assert set(tf["parent_frame_id"]) == {"base"} and set(tf["child_frame_id"]) == {"platform"}
    for i, h in enumerate(poses):
        row = tf.iloc[i]
        np.testing.assert_allclose([row.translation_x, row.translation_y, row.translation_z],
                                   [h[0], h[1], h[2] + CENTRE], rtol=0, atol=1e-15)
        q = [row.rotation_x, row.rotation_y, row.rotation_z, row.rotation_w]
        np.testing.assert_allclose(quat_to_matrix(q), _rot(h), atol=1e-12)
    ct = rd.table("/contact")
    np.testing.assert_array_equal(ct[[f"point_m_{j}" for j in range(3)]].to_numpy(), [c[0] for c in contacts])
    np.testing.assert_array_equal(ct[[f"force_N_{j}" for j in range(3)]].to_numpy(), [c[1] for c in contacts])


def test_contact_arrow_tip_at_point_along_force(tmp_path):
    path = tmp_path / "c.mcap"
    with Recorder(path, {}, arrow_m_per_N=0.01) as rec:
        rec.log_contact(0.0, [0.01, 0.02, 0.07], [0.0, 3.0, -4.0])
    (t, msg), = open_record(path).messages("/contact")
    ent = msg.entities[0]
    assert ent.frame_id == "base"
    arrow = ent.arrows[0]
    tail = np.array([arrow.pose.position.x, arrow.pose.position.y, arrow.pose.position.z])
    R = quat_to_matrix([arrow.pose.orientation.x, arrow.pose.orientation.y,
                        arrow.pose.orientation.z, arrow.pose.orientation.w])
    length = arrow.shaft_length + arrow.head_length
    assert length == pytest.approx(0.05)
    np.testing.assert_allclose(tail + R @ [length, 0, 0], [0.01, 0.02, 0.07], atol=1e-12)


def test_metadata_attachments_summary(tmp_path):
    path = tmp_path / "m.mcap"
    meta = {"run": {"experiment": "fig5", "backend": "sim", "version_str": "3"},
            "rig": {"geometry": {"base_radius_m": 0.05}, "name": "default"},
            "geometry": {"base_joints_m": np.zeros((6, 3)), "centre_height_m": CENTRE}}
    att = {"experiment.toml": b"a = 1\n", "rig.toml": "b = 'é'\n"}
    rec = Recorder(path, meta, att)
    rec.event(0.5, "phase hold")
    rec.finish({"checks": [{"name": "x", "passed": True}], "rms_m": np.float64(1e-4)},
               status="aborted", reason="stroke limit on link c")
    rec.finish({"ignored": 1}, status="completed")  # idempotent
    rd = open_record(path)
    assert rd.metadata["run"]["experiment"] == "fig5"
    assert rd.metadata["run"]["version_str"] == "3"          # a str stays a str
    assert rd.metadata["run"]["format"].startswith("pncli.record")
    assert rd.metadata["rig"] == {"geometry": {"base_radius_m": 0.05}, "name": "default"}
    assert rd.metadata["geometry"]["base_joints_m"] == [[0.0] * 3] * 6
    assert rd.attachments == {"experiment.toml": b"a = 1\n", "rig.toml": "b = 'é'\n".encode()}
    assert rd.status == "aborted"
    assert rd.summary["reason"] == "stroke limit on link c"
    assert rd.summary["checks"] == [{"name": "x", "passed": True}]
    assert rd.summary["rms_m"] == 1e-4 and "ignored" not in rd.summary
    assert rd.summary["message_counts"] == {"/events": 1}
    assert rd.table("/events")["text"].tolist() == ["phase hold"]


@settings(max_examples=40, deadline=None)
@given(st.dictionaries(st.text(min_size=1, max_size=8).filter(lambda k: k != md.JSON_KEYS),
                       st.one_of(st.text(max_size=10), st.integers(), st.booleans(), st.none(),
                                 st.floats(allow_nan=False),
                                 st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=4),
                                 st.dictionaries(st.text(max_size=4), st.integers(), max_size=3)),
                       max_size=6))
def test_metadata_encoding_round_trips(record):
    enc = md.encode(record)
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in enc.items())
    assert md.decode(enc) == record


def test_context_manager_statuses(tmp_path):
    with pytest.raises(RuntimeError, match="boom"):
        with Recorder(tmp_path / "a.mcap", {}) as rec:
            rec.event(0.0, "start")
            raise RuntimeError("boom")
    rd = open_record(tmp_path / "a.mcap")
    assert (rd.status, rd.summary["reason"]) == ("aborted", "boom")
    with pytest.raises(KeyboardInterrupt):
        with Recorder(tmp_path / "b.mcap", {}):
            raise KeyboardInterrupt
    assert open_record(tmp_path / "b.mcap").status == "interrupted"
    rec = Recorder(tmp_path / "c.mcap", {})
    rec.summary["n"] = 3
    rec.close()
    rec.close()
    rd = open_record(tmp_path / "c.mcap")
    assert rd.status == "completed" and rd.summary["n"] == 3
    with pytest.raises(RuntimeError):
        rec.event(1.0, "after the end")


def test_bad_calls_raise(tmp_path):
    with Recorder(tmp_path / "x.mcap", {}) as rec:
        with pytest.raises(ValueError, match="unknown topic"):
            rec.log("/nope", 0.0)
        with pytest.raises(ValueError, match="/sensors"):
            rec.log("/sensors", 0.0, no_such_field=1)
        with pytest.raises(ValueError):
            rec.log("/tf", 0.0)
        with pytest.raises(ValueError):
            rec.log("/events", -1.0, text="before the clock")
        with pytest.raises(ValueError):
            rec.finish({}, status="fine")


def test_bad_input_is_a_one_line_pncli_error(tmp_path):
    (tmp_path / "text.mcap").write_text("hello, not an mcap file\n")
    (tmp_path / "empty.mcap").write_bytes(b"")
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start(library="other-tool")
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/x", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.add_metadata("info", {"a": "b"})
        w.finish()
    for name, pattern in [("missing.mcap", "no such file"), ("text.mcap", "not an MCAP"),
                          ("empty.mcap", "not an MCAP"), ("foreign.mcap", "not a pncli record")]:
        with pytest.raises(PncliError, match=pattern) as e:
            open_record(tmp_path / name)
        assert "\n" not in str(e.value)
    with pytest.raises(PncliError):
        open_record(tmp_path)
    with pytest.raises(PncliError, match="not a pncli record"):
        recover(foreign)
    rd_path = tmp_path / "ok.mcap"
    Recorder(rd_path, {}).close()
    with pytest.raises(PncliError, match="no topic"):
        open_record(rd_path).table("/unknown")
    assert open_record(rd_path).table("/sensors").columns[:3].tolist() == ["t_s", "seq", "rod_m_0"]
    assert open_record(rd_path).array("/sensors", "rod_m").shape == (0, 6)


def _write_ticks(path, n, chunk_size=8 * 1024, finish=True):
    rec = Recorder(path, {"run": {"experiment": "cut"}}, chunk_size=chunk_size)
    for k in range(n):
        rec.log("/sensors", k * 0.01, seq=k, rod_m=np.full(6, k * 1e-6), pressure_Pa=np.zeros(6))
        rec.log_pose(k * 0.01, np.zeros(6))
    if finish:
        rec.finish({})
    return rec


def test_any_cut_reads_a_prefix_of_complete_chunks(tmp_path):
    full = tmp_path / "full.mcap"
    _write_ticks(full, 600)
    data = full.read_bytes()
    n_full = open_record(full).message_count("/sensors")
    cut = tmp_path / "cut.mcap"
    seen_partial = False
    for size in np.linspace(0, len(data) - 1, 60).astype(int):
        cut.write_bytes(data[:size])
        try:
            rd = open_record(cut)
        except PncliError:
            continue  # cut before the run record: refused with a message, never a crash
        assert rd.truncated and rd.warning
        seq = rd.table("/sensors")["seq"].to_numpy() if rd.message_count("/sensors") else np.zeros(0)
        np.testing.assert_array_equal(seq, np.arange(len(seq)))  # a gap-free prefix
        if rd.summary is None:
            assert rd.status == "truncated"
        else:  # cut inside the summary section: every message is there
            assert rd.status == "completed" and len(seq) == n_full
        seen_partial |= 0 < len(seq) < n_full
    assert seen_partial


def _top_level_records(data: bytes):
    """``(opcode, start, end)`` of every record after the magic (end excludes the footer magic)."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        out.append((data[pos], pos, pos + 9 + length))
        pos += 9 + length
    return out


def test_corrupt_chunk_is_dropped_not_fatal(tmp_path):
    path = tmp_path / "c.mcap"
    _write_ticks(path, 600)
    data = bytearray(path.read_bytes())
    # damage the middle of the chunk at (or first after) the middle of the file: the
    # bytes there may belong to a message index, which readers of the data do not need
    mid = len(data) // 2
    start, end = next((s, e) for op, s, e in _top_level_records(data) if op == 0x06 and e > mid)
    mid = max(mid, (start + end) // 2)
    data[mid:mid + 16] = bytes(16)
    path.write_bytes(bytes(data))
    rd = open_record(path)
    assert rd.truncated
    seq = rd.table("/sensors")["seq"].to_numpy()
    assert 0 < len(seq) < 600
    # the damaged chunk is dropped whole; the intact chunks after it are read (issue 14)
    assert seq[-1] == 599 and len(np.unique(seq)) == len(seq)
    gaps = np.flatnonzero(np.diff(seq) != 1)
    assert len(gaps) == 1
    np.testing.assert_array_equal(seq[:gaps[0] + 1], np.arange(gaps[0] + 1))


_CHILD_LOOP = """
import sys, time
import numpy as np
from pncli.recorder import Recorder
rec = Recorder(sys.argv[1], {{"run": {{"experiment": "child"}}}}, chunk_size=16 * 1024)
k = 0
{body}
"""
_KILL_BODY = """
while True:
    rec.log("/sensors", k * 0.01, seq=k, rod_m=np.full(6, 1e-3), pressure_Pa=np.zeros(6), force_N=1.0)
    rec.log_pose(k * 0.01, np.zeros(6))
    k += 1
    if k == 1500:
        print("ready", flush=True)
"""
_INT_BODY = """
try:
    with rec:
        while True:
            rec.log("/sensors", k * 0.01, seq=k, rod_m=np.full(6, 1e-3), pressure_Pa=np.zeros(6))
            k += 1
            if k == 500:
                print("ready", flush=True)
            if k > 500:
                time.sleep(0.001)
except KeyboardInterrupt:
    sys.exit(130)
"""


def _run_child(tmp_path, body, sig):
    path = tmp_path / "child.mcap"
    script = tmp_path / "child.py"
    script.write_text(textwrap.dedent(_CHILD_LOOP.format(body=body)))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, text=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "ready", proc.stderr.read()
        time.sleep(0.05)
        proc.send_signal(sig)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return path, proc.returncode


def test_sigkill_mid_run_then_recover(tmp_path):
    path, rc = _run_child(tmp_path, _KILL_BODY, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    rd = open_record(path)
    assert rd.truncated and "truncated" in rd.warning and rd.summary is None
    seq = rd.table("/sensors")["seq"].to_numpy()
    assert len(seq) >= 1000  # at most the chunk being filled (~16 KiB, < 300 ticks) is lost
    np.testing.assert_array_equal(seq, np.arange(len(seq)))
    n_tf = rd.message_count("/tf")
    out = recover(path)
    assert out == path and path.with_name(path.name + ".truncated").exists()
    # the recovered file is a valid, finalised MCAP: the official seeking reader and the
    # protobuf decoder (schemas from the file) read every message
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        stats = reader.get_summary().statistics
        decoded = sum(1 for _ in reader.iter_decoded_messages())
    assert decoded == stats.message_count == len(seq) + n_tf
    rd2 = open_record(out)
    assert not rd2.truncated and rd2.status == "interrupted"
    assert rd2.summary["reason"] == RECOVERED_REASON
    np.testing.assert_array_equal(rd2.table("/sensors")["seq"].to_numpy(), seq)
    assert rd2.metadata["run"]["experiment"] == "child"
    assert recover(out) == out  # already complete: untouched


def test_sigint_finalises_with_status_interrupted(tmp_path):
    path, rc = _run_child(tmp_path, _INT_BODY, signal.SIGINT)
    assert rc == 130
    rd = open_record(path)
    assert not rd.truncated and rd.status == "interrupted"
    assert rd.summary["reason"] == "KeyboardInterrupt"
    seq = rd.table("/sensors")["seq"].to_numpy()
    assert len(seq) >= 500
    np.testing.assert_array_equal(seq, np.arange(len(seq)))  # nothing lost, even the last chunk


def _record_contents(path):
    """(statistics, {topic: decoded messages}) of a finalised record, read by the ``mcap`` package."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        stats = reader.get_summary().statistics
        got = {"/events": [], "/tf": []}
        for m in reader.iter_decoded_messages():
            got[m.channel.topic].append(m.decoded_message)
    return stats, got


def test_sigint_never_tears_a_message_write(tmp_path):
    """A SIGINT arriving anywhere in a logging loop (also while the MCAP writer closes
    and writes one of many small chunks) never leaves a half-written message: the
    finalised record decodes completely and holds every message whose ``log`` returned,
    plus at most the one being logged, in order; the summary counts agree."""
    armed = [False]

    def alarm(*_a):
        if armed[0]:
            os.kill(os.getpid(), signal.SIGINT)
    old = signal.signal(signal.SIGALRM, alarm)
    try:
        for trial, delay in enumerate(np.linspace(0.003, 0.04, 10)):
            path = tmp_path / f"int{trial}.mcap"
            done = {"/events": 0, "/tf": 0}
            with pytest.raises(KeyboardInterrupt):
                try:
                    with Recorder(path, {}, chunk_size=2048) as rec:
                        armed[0] = True
                        # again every 50 ms: a KeyboardInterrupt that Python drops (raised inside a
                        # finaliser the garbage collector runs) would leave the loop running
                        signal.setitimer(signal.ITIMER_REAL, delay, 0.05)
                        for k in range(10 ** 7):
                            rec.log("/events", k * 0.01, text=str(k))
                            done["/events"] += 1
                            rec.log_pose(k * 0.01, np.full(6, k * 1e-3))
                            done["/tf"] += 1
                finally:
                    armed[0] = False
                    signal.setitimer(signal.ITIMER_REAL, 0)
            stats, got = _record_contents(path)
            assert stats.message_count == len(got["/events"]) + len(got["/tf"])
            assert [m.message for m in got["/events"]] == [str(k) for k in range(len(got["/events"]))]
            assert [m.translation.x for m in got["/tf"]] == [k * 1e-3 for k in range(len(got["/tf"]))]
            for topic, n in done.items():
                assert n <= len(got[topic]) <= n + 1
            rd = open_record(path)
            assert not rd.truncated and rd.status == "interrupted"
            assert rd.summary["message_counts"] == {t: len(v) for t, v in got.items() if v}
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)



def _log_interrupted(path, stop_at: int, drained: bool):
    """Log 5 ticks (an event and a pose each; then, if ``drained``, write the ticks buffered, so that
    the next event is a single message rather than one among buffered ticks), then a sixth with a
    ``KeyboardInterrupt`` raised before the ``stop_at``-th bytecode run in the code that logs with
    signals not held back (the logging methods, the MCAP file's single-message path, the generated
    tick writers; 0: never).  Returns (bytecodes counted, interrupted, calls that returned)."""
    from pncli.recorder import mcapfile, writer, writer_log

    codes = {f.__code__ for f in (writer_log.MessageLog.log, writer_log.MessageLog.event,
                                  writer_log.MessageLog.log_pose, writer.Recorder._put, writer.Recorder._log_one,
                                  mcapfile.McapFile.add_one, mcapfile.frame_message)}
    seen, done = [0], {"/events": 0, "/tf": 0}

    def local(frame, event, arg):
        if event == "opcode":
            seen[0] += 1
            if seen[0] == stop_at:
                raise KeyboardInterrupt
        return local

    def trace(frame, event, arg):
        if frame.f_code in codes or frame.f_code.co_filename == "<string>":   # "<string>": generated
            frame.f_trace_opcodes = True
            return local
        return None

    try:
        with Recorder(path, {}, chunk_size=300) as rec:   # small chunks: the sixth tick writes one
            for k in range(6):
                if k == 5:
                    if drained:
                        rec.flush()
                    sys.settrace(trace)
                try:
                    rec.log("/events", k * 0.01, text=str(k))
                    done["/events"] += 1
                    rec.log_pose(k * 0.01, np.full(6, k * 1e-3))
                    done["/tf"] += 1
                finally:
                    sys.settrace(None)
    except KeyboardInterrupt:
        return seen[0], True, done
    return seen[0], False, done


@pytest.mark.parametrize("drained", [False, True], ids=["among-ticks", "single"])
def test_an_interrupt_at_any_step_of_a_log_call_leaves_the_record_whole(tmp_path, drained):
    """A ``KeyboardInterrupt`` before any bytecode of a ``log`` / ``log_pose`` call run with signals
    not held back: the finalised record decodes completely, holds the messages logged before and
    at most the one being logged, and its statistics and summary count exactly what it holds.
    Stricter than a real signal, which CPython delivers at a few kinds of instruction only."""
    total, interrupted, _ = _log_interrupted(tmp_path / "whole.mcap", 0, drained)
    assert not interrupted and total > 100
    for stop_at in range(1, total + 1):
        path = tmp_path / f"at{stop_at}.mcap"
        _, interrupted, done = _log_interrupted(path, stop_at, drained)
        assert interrupted, stop_at
        stats, got = _record_contents(path)
        assert stats.message_count == len(got["/events"]) + len(got["/tf"]), stop_at
        assert [m.message for m in got["/events"]] == [str(k) for k in range(len(got["/events"]))], stop_at
        assert [m.translation.x for m in got["/tf"]] == [k * 1e-3 for k in range(len(got["/tf"]))], stop_at
        for topic, n in done.items():
            assert n <= len(got[topic]) <= n + 1, (stop_at, topic)
        rd = open_record(path)
        assert not rd.truncated and rd.status == "interrupted", stop_at
        assert rd.summary["message_counts"] == {t: len(v) for t, v in got.items() if v}, stop_at
        path.unlink()

# -- the fast encoding (pncli.recorder.wire) against the protobuf runtime ---------------

def _array_values(draw, length):
    values = draw(st.lists(st.floats(width=64), min_size=length or 0, max_size=(length or 4) + 2))
    kind = draw(st.sampled_from(["array", "list", "strided", "float32", "int", "none"]))
    if kind == "list":
        return values, values
    if kind == "strided":  # a non-contiguous view
        a = np.repeat(np.array(values, dtype=float), 2)[::2]
        return a, values
    if kind == "float32":
        with np.errstate(over="ignore"):
            a = np.array(values, dtype=np.float32)
        return a, a.astype(float).tolist()
    if kind == "int":
        ints = draw(st.lists(st.integers(-2 ** 40, 2 ** 40), max_size=8))
        return np.array(ints, dtype=np.int64), [float(v) for v in ints]
    if kind == "none":
        return None, []
    return np.array(values, dtype=float), values


@st.composite
def _message(draw, topic):
    """(t_s, fields for Recorder.log, the same values for the protobuf runtime)."""
    t = draw(st.floats(0.0, 1e6))
    fields, plain = {}, {}
    for name, ftype, comment in SPEC[topic][1]:
        if name == "t_s" or not draw(st.booleans()) and draw(st.booleans()):
            continue  # about a quarter of the fields left out
        if ftype == "double":
            v = draw(st.floats(width=64))
            fields[name], plain[name] = (np.float64(v) if draw(st.booleans()) else v), v
        elif ftype == "int64":
            v = draw(st.integers(-2 ** 63, 2 ** 63 - 1))
            fields[name], plain[name] = (np.int64(v) if draw(st.booleans()) else v), v
        elif ftype == "uint32":
            v = draw(st.integers(0, 2 ** 32 - 1))
            fields[name], plain[name] = v, v
        elif ftype == "bool":
            v = draw(st.booleans())
            fields[name], plain[name] = v, v
        elif ftype == "string":
            v = draw(st.text(max_size=20))
            fields[name], plain[name] = v, v
        else:
            fields[name], plain[name] = _array_values(draw, array_length(comment))
    return t, fields, plain


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_fast_encoding_equals_the_protobuf_runtime(data):
    """Every pncli topic: what the recorder writes parses into the message the protobuf
    runtime builds from the same values (same bytes once re-serialised; NaN included)."""
    from pncli.recorder.schemas import TYPES
    from pncli.recorder.writer import CODECS
    for topic in SPEC:
        t, fields, plain = data.draw(_message(topic))
        cls = TYPES[topic].cls
        ours = cls.FromString(CODECS[topic].encode(t, **fields))
        want = cls(t_s=t, **plain)
        assert ours.SerializeToString() == want.SerializeToString(), topic


def test_fast_encoding_refuses_what_the_runtime_refuses(tmp_path):
    with Recorder(tmp_path / "b.mcap", {}) as rec:
        for fields in (dict(seq=1.5), dict(seq="3"), dict(seq=True), dict(force_N="1"),
                       dict(faults=-1), dict(faults=2 ** 32), dict(seq=2 ** 63),
                       dict(rod_m=np.zeros((2, 3))), dict(rod_m=["a"]), dict(rod_m=3.0),
                       dict(rod_m=[[1.0]])):
            with pytest.raises(ValueError, match="/sensors"):
                rec.log("/sensors", 0.0, **fields)
        with pytest.raises(ValueError, match="/events"):
            rec.log("/events", 0.0, text=3)
        for t in (float("nan"), float("inf"), -1e-9, "0.5", None):
            with pytest.raises(ValueError):
                rec.log("/sensors", t, seq=1)
            with pytest.raises(ValueError):
                rec.log_pose(t, np.zeros(6))
        with pytest.raises(ValueError):
            rec.log_pose(0.0, np.zeros(5))
        # accepted as the runtime accepts them: None (not set), numpy scalars, lists
        rec.log("/sensors", 0.0, seq=np.int64(3), force_N=None, rod_m=None, pressure_Pa=[1, 2])
    (_, msg), = open_record(tmp_path / "b.mcap").messages("/sensors")
    assert (msg.seq, msg.force_N, list(msg.rod_m), list(msg.pressure_Pa)) == (3, 0.0, [], [1.0, 2.0])


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_tick_writer_equals_the_protobuf_runtime(data):
    """One call of a tick writer over every pncli topic: each message parses into what the
    protobuf runtime builds from the same values (usual values encoded in place, the
    others by the topic's general encoder)."""
    from pncli.recorder import wire_tick
    from pncli.recorder.schemas import TYPES
    from pncli.recorder.writer import CODECS
    t = data.draw(st.floats(0.0, 1e6))
    drawn = {topic: data.draw(_message(topic))[1:] for topic in SPEC}
    got = {topic: [] for topic in SPEC}
    parts = [(topic, CODECS[topic], tuple(fields), [0, lambda d, ns, out=got[topic]: out.append((d, ns))],
              None) for topic, (fields, _) in drawn.items()]
    last = [0]
    wire_tick.tick_writer(parts, last)(t, *(tuple(fields.values()) for fields, _ in drawn.values()))
    for topic, (_, plain) in drawn.items():
        cls = TYPES[topic].cls
        (d, ns), = got[topic]
        assert ns == round(t * 1e9) == last[0]
        assert cls.FromString(d).SerializeToString() == cls(t_s=t, **plain).SerializeToString(), topic


def test_tick_writer_logs_one_call_whole_or_not_at_all(tmp_path):
    path = tmp_path / "t.mcap"
    with Recorder(path, {}, centre_height_m=CENTRE) as rec:
        write = rec.tick_writer([("/sensors", ("seq", "rod_m")), ("/tf", ("h",)), ("/command", ("duties",))])
        write(0.0, (1, np.arange(6.0)), (np.zeros(6),), None)  # None: nothing on /command
        write(0.01, (2, [1.0] * 6), (np.ones(6),), (np.full(6, 0.5),))
        with pytest.raises(ValueError, match="/command"):  # a bad value: nothing of the call
            write(0.02, (3, np.zeros(6)), (np.zeros(6),), ("x",))
        with pytest.raises(ValueError, match="/tf"):
            write(0.02, None, (np.zeros(5),), None)
        with pytest.raises(ValueError, match="no field nope"):
            rec.tick_writer([("/sensors", ("nope",))])
        for topic in ("/contact", "/nope"):
            with pytest.raises(ValueError):
                rec.tick_writer([(topic, ())])
    with pytest.raises(RuntimeError, match="finished"):
        write(0.03, (4, np.zeros(6)), None, None)
    rd = open_record(path)
    assert rd.summary["message_counts"] == {"/sensors": 2, "/tf": 2, "/command": 1}
    assert rd.summary["end_t_s"] == 0.01
    np.testing.assert_array_equal(rd.array("/sensors", "rod_m"), [np.arange(6.0), np.ones(6)])
    assert rd.table("/sensors")["seq"].tolist() == [1, 2]
    assert rd.table("/tf")["translation_z"].tolist() == [CENTRE, 1.0 + CENTRE]


def test_pose_encoding_matches_the_rotation_formula(tmp_path):
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from pncli.kinematics.rotations import rpy_to_quat
    rng = np.random.default_rng(3)
    poses = [np.zeros(6), -np.ones(6), np.array([1e-3, 0, 0, np.pi, -np.pi / 2, 3 * np.pi])]
    poses += list(rng.normal(scale=2.0, size=(40, 6)))
    times = [0.0, 1e-9, 0.5] + sorted(rng.uniform(1, 1e5, size=40))
    path = tmp_path / "p.mcap"
    with Recorder(path, {}, centre_height_m=CENTRE) as rec:
        for t, h in zip(times, poses):
            rec.log_pose(t, h)
        rec.log_pose(1e5 + 1, [0.0, 0.0, 0.0, np.inf, 0.0, 0.0])  # as numpy: a NaN rotation
    rd = open_record(path)
    msgs = list(rd.messages("/tf"))
    for (t, msg), t_want, h in zip(msgs, times, poses):
        want = FrameTransform()  # time stamp: wall clock, the record's origin + device time
        want.timestamp.FromNanoseconds(rd.time_origin_ns + round(t_want * 1e9))
        assert (msg.timestamp.seconds, msg.timestamp.nanos) == (want.timestamp.seconds, want.timestamp.nanos)
        assert t == round(t_want * 1e9) * 1e-9
        assert (msg.parent_frame_id, msg.child_frame_id) == ("base", "platform")
        assert [msg.translation.x, msg.translation.y, msg.translation.z] == [h[0], h[1], h[2] + CENTRE]
        q = [msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w]
        np.testing.assert_allclose(q, rpy_to_quat(*h[3:]), rtol=0, atol=1e-15)
    assert all(np.isnan([msgs[-1][1].rotation.x, msgs[-1][1].rotation.w]))


def test_contacts_do_not_share_values(tmp_path):
    path = tmp_path / "c.mcap"
    with Recorder(path, {}) as rec:
        rec.log_contact(0.0, [0.0, 0.0, 0.07], [0.0, 0.0, -2.0])
        rec.log_contact(0.01, [0.01, 0.0, 0.07], [1.0, 0.0, 0.0])
    ct = open_record(path).table("/contact")
    np.testing.assert_array_equal(ct[["point_m_0", "force_N_0", "force_N_2"]].to_numpy(),
                                  [[0.0, 0.0, -2.0], [0.01, 1.0, 0.0]])


def test_flush_makes_everything_logged_readable(tmp_path):
    path = tmp_path / "f.mcap"
    rec = _write_ticks(path, 37, chunk_size=DEFAULT_CHUNK_SIZE, finish=False)
    rec.flush()
    rd = open_record(path)
    assert rd.truncated and rd.message_count("/sensors") == 37 and rd.message_count("/tf") == 37
    rec.log("/sensors", 1.0, seq=37)
    rec.finish()
    rd = open_record(path)
    assert rd.status == "completed" and rd.message_count("/sensors") == 38
    assert rd.summary["end_t_s"] == 1.0 and rd.summary["message_counts"] == {"/sensors": 38, "/tf": 37}


def test_empty_metadata_record_is_kept(tmp_path):
    Recorder(tmp_path / "e.mcap", {"empty": {}, "run": {"experiment": "e"}}).close()
    rd = open_record(tmp_path / "e.mcap")
    assert rd.metadata["empty"] == {} and rd.metadata["run"]["experiment"] == "e"


def test_rerun_converts_every_topic(tmp_path):
    """``rerun mcap convert`` (the CLI of rerun-sdk) reads every channel of a record."""
    rerun = Path(sys.executable).with_name("rerun")
    if not rerun.exists():
        pytest.skip("no rerun CLI next to the interpreter")
    path = tmp_path / "r.mcap"
    from pncli.recorder.synthetic import write_demo_record
    write_demo_record(path, seconds=0.2)
    out = tmp_path / "r.rrd"
    res = subprocess.run([str(rerun), "mcap", "convert", "--timeline-type", "duration", str(path),
                          "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and out.stat().st_size > 0, res.stderr
    printed = subprocess.run([str(rerun), "rrd", "print", str(out)], capture_output=True, text=True,
                             timeout=120).stdout
    rows = {}
    for line in printed.splitlines():
        if line.startswith("Chunk(") and " rows " in line:
            n, entity = line.split(" with ")[1].split(" rows ")[0], line.rsplit(" - ", 2)[1].strip()
            rows[entity] = rows.get(entity, 0) + int(n)
    rd = open_record(path)
    for topic in rd.topics():  # one row per message, plus one for the channel
        assert rows.get(topic) == rd.message_count(topic) + 1, (topic, rows)


# -- the batched tick writer (pncli.recorder.batch) and the streaming reader ------------

def _tick_values(rng, i):
    """One tick of the session's messages (``pncli.experiments.session.TICK_MESSAGES``), with the
    varints crossing their one-byte limits, an applied_seq of -1 and an infinite angle."""
    ctrl = tuple(rng.normal(size=6) for _ in range(7)) + (int(rng.integers(0, 40)), float(rng.normal()))
    h = np.array([0, 0, 0, np.inf, 0, 0.0]) if i == 5 else rng.normal(size=6)
    sens = (i * 3 + (200 if i > 60 else 0), rng.normal(size=6), rng.normal(size=6), float(rng.normal()),
            int(rng.integers(0, 2 ** 32)), -1 if i == 0 else int(rng.integers(0, 10 ** 6)))
    return (ctrl, (h,), sens, (i, rng.random(6), bool(i % 2)), (rng.normal(size=6), rng.normal(size=6)),
            tuple(rng.normal(size=6) for _ in range(8)), (float(rng.normal()), rng.normal(size=3), rng.normal(size=6)))


def test_batched_ticks_are_the_bytes_of_the_per_message_encoder(tmp_path):
    """A batch of ticks (numba kernel) gives exactly the bytes, log times and order the
    per-message encoder of pncli.recorder.wire gives; messages logged between ticks follow
    the tick they came after; a tick of unusual values (a list, None) takes the checked path."""
    from pncli.experiments.session import TICK_MESSAGES as _TICK
    from pncli.recorder import wire
    from pncli.recorder.scan import scan
    from pncli.recorder.writer import CODECS
    rng = np.random.default_rng(3)
    origin = 1_797_000_000_123_456_789
    ticks = [(i * 0.01 + (1e-10 if i % 7 == 0 else 0.0), _tick_values(rng, i)) for i in range(300)]
    ticks[150] = (ticks[150][0], (ticks[150][1][0], ([0.0, 0.0, 0.001, 0.0, 0.0, 0.0],), *ticks[150][1][2:]))
    path = tmp_path / "b.mcap"
    with Recorder(path, {}, centre_height_m=CENTRE, time_origin_ns=origin) as rec:
        write = rec.tick_writer(_TICK)
        for k, (t, values) in enumerate(ticks):
            write(t, *values)
            if k % 50 == 3:
                rec.event(t, f"event {k}")
    s = scan(path)
    got = [(s.channels[m.channel_id].topic, m.log_time, m.data) for m in s.iter_messages()]
    expected = []
    for k, (t, values) in enumerate(ticks):
        ns = origin + round(t * 1e9)
        for (topic, names), v in zip(_TICK, values):
            codec = wire.PoseCodec(CENTRE) if topic == "/tf" else CODECS[topic]
            data = codec.encode(ns, v[0]) if topic == "/tf" else codec.encode(t, **dict(zip(names, v)))
            expected.append((topic, ns, data))
        if k % 50 == 3:
            expected.append(("/events", ns, None))
    assert [(tp, ns) for tp, ns, _ in got] == [(tp, ns) for tp, ns, _ in expected]
    assert all(d == e for (_, _, d), (_, _, e) in zip(got, expected) if e is not None)
    rd = open_record(path)
    assert rd.summary["message_counts"]["/sensors"] == 300 and rd.message_count("/events") == 6


def test_blocks_stream_the_table_chunk_by_chunk(tmp_path):
    """RecordReader.blocks and iter_arrays give the table a chunk at a time: together, the table."""
    path = tmp_path / "s.mcap"
    with Recorder(path, {}, chunk_size=4096) as rec:
        for k in range(2000):
            rec.log("/sensors", k * 0.01, seq=k, rod_m=np.full(6, k * 1e-6), pressure_Pa=np.arange(6.0) + k)
    rd = open_record(path)
    blocks = list(rd.blocks("/sensors"))
    assert len(blocks) > 10
    import pandas as pd
    pd.testing.assert_frame_equal(pd.concat(blocks, ignore_index=True), rd.table("/sensors"))
    parts = list(open_record(path).iter_arrays("/sensors", ("t_s", "rod_m")))
    np.testing.assert_array_equal(np.concatenate([p["rod_m"] for p in parts]), rd.array("/sensors", "rod_m"))
    assert np.concatenate([p["t_s"] for p in parts]).tolist() == rd.table("/sensors")["t_s"].tolist()
    view = rd.view(start_s=5.0, end_s=6.0)
    assert view.message_count("/sensors") == 101 and view.table("/sensors")["seq"].tolist() == list(range(500, 601))


def test_minmax_decimator_keeps_each_buckets_extremes():
    from pncli.plotting.decimate import MinMaxDecimator, bucket_size
    assert bucket_size(4000) == 1 and bucket_size(360_000) == 180
    t = np.arange(10_000) * 0.01
    y = np.sin(t)[:, None] * [1.0, -2.0]
    y[1234, 0] = 5.0
    dec = MinMaxDecimator(bucket_size(len(t), max_points=1000))
    for a in range(0, len(t), 777):   # blocks that do not line up with the buckets
        dec.add(t[a:a + 777], y[a:a + 777])
    tt, yy = dec.result()
    assert len(tt) <= 1002 and yy.max(axis=0).tolist() == y.max(axis=0).tolist()
    assert yy.min(axis=0).tolist() == y.min(axis=0).tolist() and tt[0] == 0.0 and tt[-1] == t[-1]
    keep = MinMaxDecimator(1)
    keep.add(t[:10], y[:10])
    np.testing.assert_array_equal(keep.result()[1], y[:10])
