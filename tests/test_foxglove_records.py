"""Records Foxglove opens as they are: wall-clock log times, foxglove.Log events, the rig
as foxglove.SceneUpdate; and the reader still speaking device time."""

from __future__ import annotations

import time

import numpy as np
import pytest
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader

from pncli.recorder import Recorder, open_record
from pncli.recorder.fox_scene import LEG_COLOURS, LegsEncoder, legs_message
from pncli.recorder.scene import geometry_from_metadata, leg_segments, pose_track
from pncli.recorder.synthetic import demo_metadata, write_demo_record


def _raw(path):
    with open(path, "rb") as f:
        r = make_reader(f)
        chans = {c.id: (c.topic, r.get_summary().schemas[c.schema_id].name)
                 for c in r.get_summary().channels.values()}
        return chans, [(chans[m.channel_id][0], m.log_time) for _, _, m in r.iter_messages()]


def test_log_times_are_wall_clock_and_the_reader_gives_device_time(tmp_path):
    path = tmp_path / "r.mcap"
    t0 = time.time_ns()
    write_demo_record(path, seconds=1.0)
    chans, msgs = _raw(path)
    first = min(t for _, t in msgs)
    assert abs(first - t0) < 60e9  # within a minute of the run's wall-clock start
    rd = open_record(path)
    assert rd.metadata["run"]["format"] == "pncli.record/2"
    origin = rd.metadata["run"]["log_time_origin_ns"]
    assert rd.time_origin_ns == origin and t0 <= origin <= time.time_ns()
    np.testing.assert_allclose(rd.table("/sensors")["t_s"], np.arange(100) * 0.01, atol=1e-12)
    np.testing.assert_allclose(rd.table("/tf")["t_s"], np.arange(100) * 0.01, atol=1e-9)
    assert rd.summary["end_t_s"] == pytest.approx(0.99)
    tf = rd.table("/tf")
    np.testing.assert_allclose(tf["timestamp_s"] - origin * 1e-9, tf["t_s"], atol=1e-6)


def test_events_are_foxglove_log(tmp_path):
    path = tmp_path / "e.mcap"
    with Recorder(path, {}) as rec:
        rec.event(1.25, "tare of the static load")
        rec.event(2.5, "aborted: stroke limit")
        rec.log("/events", 3.0, text="hello", level="error")
    chans, _ = _raw(path)
    assert ("/events", "foxglove.Log") in chans.values()
    rd = open_record(path)
    msgs = list(rd.messages("/events"))
    assert [m.message for _, m in msgs] == ["tare of the static load", "aborted: stroke limit", "hello"]
    assert [m.level for _, m in msgs] == [2, 3, 4]  # INFO, WARNING, ERROR
    assert [m.line for _, m in msgs] == [1250, 2500, 3000] and msgs[0][1].file == "device_time_ms"
    assert msgs[0][1].timestamp.ToNanoseconds() == rd.time_origin_ns + 1_250_000_000
    ev = rd.table("/events")
    assert ev["text"].tolist()[0] == "tare of the static load" and ev["t_s"].tolist() == [1.25, 2.5, 3.0]
    assert ev["level"].tolist() == ["info", "warning", "error"]
    with Recorder(tmp_path / "x.mcap", {}) as rec, pytest.raises(ValueError):
        rec.event(0.0, "x", level="loud")


def test_rig_scene_and_legs_on_scene_update_channels(tmp_path):
    path = tmp_path / "s.mcap"
    write_demo_record(path, seconds=1.0)
    chans, msgs = _raw(path)
    assert chans and {t: s for t, s in chans.values()}["/legs"] == "foxglove.SceneUpdate"
    assert {t: s for t, s in chans.values()}["/scene"] == "foxglove.SceneUpdate"
    rd = open_record(path)
    assert rd.message_count("/scene") == 1
    assert 1 <= rd.message_count("/legs") <= 25  # 1 s at 25 Hz at most, fewer while still
    (_, scene), = rd.messages("/scene")
    ents = {e.id: e for e in scene.entities}
    assert ents["base"].frame_id == "base" and ents["platform"].frame_id == "platform"
    assert ents["platform"].frame_locked
    assert [t.text for t in ents["platform"].texts] == list("abcdef")
    assert [t.text for t in ents["base"].texts] == list("abcdef")
    shell = ents["platform"].lines[-1]
    geom = geometry_from_metadata(rd.metadata)
    r = np.array([[p.x, p.y, p.z] for p in shell.points]) - geom.shell_centre_m
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), geom.shell_radius_m, rtol=1e-12)
    # the legs drawn are the legs of the pose: base joint -> platform joint
    track = pose_track(rd, geom.centre_height_m)
    segs = leg_segments(geom, track)
    legs = list(rd.messages("/legs"))
    for t, msg in legs:
        ent, = msg.entities
        assert ent.frame_id == "base" and ent.id == "legs"
        line, = ent.lines
        assert line.type == 2  # LINE_LIST
        pts = np.array([[p.x, p.y, p.z] for p in line.points]).reshape(6, 2, 3)
        k = int(np.argmin(abs(track.t_s - t)))
        np.testing.assert_allclose(pts, segs[k], atol=1e-12)
        cols = np.array([[c.r, c.g, c.b] for c in line.colors]).reshape(6, 2, 3)[:, 0]
        np.testing.assert_allclose(cols * 255, LEG_COLOURS, atol=1e-9)


def test_legs_skipped_while_still_and_never_off_by_more_than_the_tolerance(tmp_path):
    path = tmp_path / "still.mcap"
    geom_meta = demo_metadata()
    with Recorder(path, geom_meta, centre_height_m=0.0046) as rec:
        w = rec.tick_writer([("/tf", ("h",))])
        for k in range(200):  # 1 s still, 1 s moving 5 mm/s along x, still again
            x = 0.0 if k < 100 else 0.005 * (k - 100) * 0.01
            w(k * 0.01, (np.array([min(x, 0.004), 0, 0, 0, 0, 0.0]),))
    rd = open_record(path)
    legs = [(t, np.array([[p.x, p.y, p.z] for p in m.entities[0].lines[0].points]).reshape(6, 2, 3))
            for t, m in rd.messages("/legs")]
    assert 5 < len(legs) < 50  # not every tick, not every 40 ms either
    geom = geometry_from_metadata(rd.metadata)
    track = pose_track(rd, geom.centre_height_m)
    segs = leg_segments(geom, track)
    times = np.array([t for t, _ in legs])
    for k in range(0, len(track.t_s), 4):  # every 40 ms slot: the legs shown are right within 0.1 mm
        j = np.searchsorted(times, track.t_s[k] + 1e-9) - 1
        assert np.max(np.abs(legs[j][1] - segs[k])) <= 1e-4 + 1e-12
    with Recorder(tmp_path / "all.mcap", geom_meta, legs_tolerance=(0, 0)) as rec:
        w = rec.tick_writer([("/tf", ("h",))])
        for k in range(100):
            w(k * 0.01, (np.zeros(6),))
    assert open_record(tmp_path / "all.mcap").message_count("/legs") == 25


def test_fast_legs_encoding_is_the_runtime_message():
    geom = geometry_from_metadata(demo_metadata())
    enc = LegsEncoder(geom, 0.0046)
    rng = np.random.default_rng(0)
    for ns in (0, 1, 999_999_999, 1_797_000_000_123_456_789):
        h = rng.normal(scale=0.01, size=6)
        got = SceneUpdate()
        got.ParseFromString(enc.encode(ns, h))
        assert got == legs_message(geom, ns, enc.top(h))


def test_no_geometry_no_scene(tmp_path):
    path = tmp_path / "n.mcap"
    with Recorder(path, {"run": {"experiment": "x"}}) as rec:
        rec.log_pose(0.0, np.zeros(6))
    rd = open_record(path)
    assert rd.topics() == ["/tf"]


def test_old_records_with_device_log_times_still_read(tmp_path):
    """A pncli.record/1 record (log time = device time, /events a pncli.Event) reads as before."""
    from mcap.writer import Writer
    from google.protobuf import descriptor_pb2
    from pncli.recorder.schemas import _file_proto
    from google.protobuf import descriptor_pool, message_factory
    fp = _file_proto("pncli.Event", [("t_s", "double", ""), ("text", "string", "")])
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fp)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("pncli.Event"))
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("run", {"format": "pncli.record/1", "experiment": "old"})
        sid = w.register_schema("pncli.Event", "protobuf",
                                descriptor_pb2.FileDescriptorSet(file=[fp]).SerializeToString())
        cid = w.register_channel("/events", "protobuf", sid)
        for t in (0.5, 1.5):
            data = cls(t_s=t, text=f"at {t}").SerializeToString()
            w.add_message(cid, round(t * 1e9), data, round(t * 1e9))
        w.finish()
    rd = open_record(path)
    assert rd.time_origin_ns == 0
    ev = rd.table("/events")
    assert ev["t_s"].tolist() == [0.5, 1.5] and ev["text"].tolist() == ["at 0.5", "at 1.5"]


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_foxglove_live_server_advertises_the_records_channels(tmp_path):
    """`pncli run --foxglove PORT`: a Foxglove WebSocket client sees the record's channels."""
    import json
    from tornado.ioloop import IOLoop
    from tornado.websocket import websocket_connect
    port = _free_port()
    rec = write_demo_record(tmp_path / "r.mcap", seconds=0.2, finish=False)
    rec.serve("127.0.0.1", port)

    async def advertised():
        ws = await websocket_connect(f"ws://127.0.0.1:{port}/", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
        channels = {}
        for _ in range(10):
            msg = await ws.read_message()
            if isinstance(msg, str):
                doc = json.loads(msg)
                if doc.get("op") == "advertise":
                    channels.update({c["topic"]: c["schemaName"] for c in doc["channels"]})
                    if "/legs" in channels:
                        break
        ws.close()
        return channels
    try:
        channels = IOLoop.current().run_sync(advertised, timeout=20)
    finally:
        rec.finish()
    assert channels["/scene"] == "foxglove.SceneUpdate" and channels["/legs"] == "foxglove.SceneUpdate"
    assert channels["/events"] == "foxglove.Log" and channels["/tf"] == "foxglove.FrameTransform"
    assert channels["/sensors"] == "pncli.SensorSample"
    assert open_record(tmp_path / "r.mcap").status == "completed"
