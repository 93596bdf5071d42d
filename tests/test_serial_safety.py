"""The serial link's safety (issue 13), each point through the emulator's fault injection.

1 ARM confirmed or the run stops; 2 a watchdog trip is an event and a re-arm or an abort;
3 commands not applied are counted and fail the checks; 4 DISARM retried; 5 SIGTERM and
link loss still vent; 6 bounded reconnection; 7 lock-step retransmission; 8 the emulator
disarms when its host leaves; 9 the time base is the device's tick counter; 10 the
protocol's corner cases as docs/protocol.md now states them.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from emulator_process import SHORT, EmulatorProcess, long_open_loop, run_open_loop, serving
from pncli.backends.base import LinkLost
from pncli.backends.serial import SerialBackend
from pncli.emulator import DeviceModel, Emulator, FaultEvent, FaultPlan
from pncli.errors import ConfigError, DeviceFault
from pncli.experiments.registry import get_experiment
from pncli.experiments.runner import RunOptions, run_experiment
from pncli.plant.params import load_rig
from pncli.protocol.codec import StreamDecoder
from pncli.protocol.messages import (PROTOCOL_VERSION, SCHEMA_HASH, Arm, Command, DeviceState, Disarm,
                                            Hello, HelloAck, Sample, Status, StatusCode)
from pncli.recorder import open_record

RIG = load_rig()
T = 0.01


@contextlib.contextmanager
def emulator(mode="lockstep", plan=None, seed=7, tcp=False, initial="vented"):
    with serving(Emulator, DeviceModel(RIG, seed=seed, lockstep=(mode == "lockstep"), initial=initial),
                 mode, plan, tcp) as emu:
        yield emu


def set_backend_defaults(monkeypatch, **kw):
    """Change the serial backend's defaults for the runs of one test (the runner builds it)."""
    import pncli.backends.serial.host as host
    monkeypatch.setattr(host.SerialBackend.__init__, "__kwdefaults__",
                        dict(host.SerialBackend.__init__.__kwdefaults__, **kw))


def events(summary) -> list[str]:
    t = open_record(summary["record"]).table("/events")
    return list(t["text"])


def armed_and_applied(summary) -> bool:
    """Every recorded command was armed and the device applied each on its tick."""
    rd = open_record(summary["record"])
    armed = rd.array("/command", "armed")[:, 0].astype(bool)
    seq = rd.array("/sensors", "seq")[:, 0]
    applied = rd.array("/sensors", "applied_seq")[:, 0]
    return bool(armed.all() and (applied[1:] == seq[1:] - 1).all())


# -- 1. ARM is confirmed (STATUS and samples), retried, or the run stops ------------------------------
@pytest.mark.parametrize("drop", [{"ARM": 1}, {"ARM": 3}, {"STATUS": 1}])
def test_lost_arm_or_status_is_retried_and_the_run_is_armed(tmp_path, drop):
    with emulator(plan=FaultPlan(drop_first=drop)) as emu:
        s = run_open_loop(emu, tmp_path)
        assert emu.injector.counts() == {f"drop_{k.lower()}": v for k, v in drop.items()}
    assert s["status"] == "completed" and s["exit_code"] == 0
    assert s["link"]["armed"] and s["link"]["not_applied"] == 0
    assert all(c["passed"] for c in s["checks"] if c["name"].startswith("link."))
    assert armed_and_applied(s)
    ev = events(s)
    assert any(e.startswith("armed at tick") for e in ev)
    assert ("ARM" not in drop) or any("ARM sent again" in e for e in ev)
    assert emu.device.state == DeviceState.DISARMED


@pytest.mark.parametrize("code", ["NO_HANDSHAKE", "BAD_STATE"])
def test_refused_arm_stops_the_run_for_safety(tmp_path, code):
    with emulator(plan=FaultPlan(refuse_arm=code)) as emu:
        s = run_open_loop(emu, tmp_path)
    assert s["status"] == "aborted" and s["exit_code"] == 3
    assert "ARM" in s["reason"] and s["checks"] == [] and not s["link"]["armed"]
    rd = open_record(s["record"])
    assert not rd.truncated and rd.status == "aborted"
    assert rd.message_count("/command") == 0          # nothing was recorded as commanded
    assert any("refused ARM" in e for e in events(s))
    assert emu.device.state == DeviceState.DISARMED


def test_arm_never_confirmed_times_out_as_a_device_fault():
    with emulator(plan=FaultPlan(drop_first={"ARM": 10_000})) as emu:
        b = SerialBackend(emu.transport.url, timeout_s=0.3)
        with b:
            with pytest.raises(DeviceFault, match="did not confirm ARM"):
                b.arm()
            assert b.timing()["arm_requests"] >= 3
        assert emu.device.state == DeviceState.DISARMED


# -- 2. a watchdog trip mid-run: an event, then a re-arm or a safety stop ------------------------------
#: every COMMAND lost for 5 ticks at 1.5 s after the emulator started (the host runs by then)
TRIP = {"events": [{"tick": 150, "kind": "drop_commands", "ticks": 5}]}


def test_watchdog_trip_mid_run_is_an_event_and_is_rearmed(tmp_path, monkeypatch):
    # a loaded machine may add trips and link losses of its own
    set_backend_defaults(monkeypatch, max_rearms=20, max_reconnects=20)
    emu = EmulatorProcess(tmp_path, plan=TRIP)
    try:
        s = run_open_loop(emu, tmp_path, duration_s=4.0)
    finally:
        st = emu.stop()
    assert st["faults_injected"] == {"drop_commands": 1} and st["commands_muted"] >= 3
    trips = st["device_watchdog_trips"]
    assert trips >= 1 and st["device_state"] == "DISARMED"
    assert s["status"] == "completed", (s["reason"], s["device_events"])
    link = s["link"]
    # every trip the host saw (a trip during a reconnection is cleared by its DISARM) was re-armed
    seen = link["watchdog_trips"]
    assert 1 <= seen <= trips and link["rearms"] == seen and link["not_applied"] >= 3
    checks = {c["name"]: c for c in s["checks"]}
    assert not checks["link.rearms"]["passed"]          # the rig was vented meanwhile: the run fails
    ev = events(s)
    assert sum("device left ARMED" in e and "SAFE" in e for e in ev) == seen
    assert sum(e.startswith("re-arming after SAFE") for e in ev) == seen
    assert sum(e.startswith("armed at tick") for e in ev) >= seen + 1
    assert any("re-arming" in e for e in s["device_events"])
    rd = open_record(s["record"])
    armed = rd.array("/command", "armed")[:, 0].astype(bool)
    assert not armed.all() and armed[-1]           # the commands while SAFE are recorded as not armed


def test_watchdog_trip_beyond_the_rearm_budget_stops_the_run(tmp_path, monkeypatch):
    set_backend_defaults(monkeypatch, max_rearms=0)
    emu = EmulatorProcess(tmp_path, plan=TRIP)
    try:
        s = run_open_loop(emu, tmp_path, duration_s=4.0)
    finally:
        st = emu.stop()
    assert st["device_watchdog_trips"] >= 1
    assert s["status"] == "aborted" and s["exit_code"] == 3
    assert "SAFE" in s["reason"] and "stopped for safety" in s["reason"]
    rd = open_record(s["record"])
    assert not rd.truncated and rd.status == "aborted"
    assert any("device left ARMED" in e for e in events(s))
    assert s["timing"]["disarmed_on_exit"] is True
    assert st["device_state"] == "DISARMED" and st["device_latched"] == 0


# -- 3. commands not applied are counted and fail the checks --------------------------------------------
def test_commands_not_applied_are_counted_from_applied_seq():
    plan = FaultPlan(seed=4, drop_command=0.05, start_tick=10)
    with emulator("realtime", plan=plan) as emu:
        with SerialBackend(emu.transport.url, auto_rearm=True) as b:
            b.arm()
            for _ in range(150):
                b.send_action(np.full(6, 0.3))
                b.get_observation()
            link = b.link_metrics()
    dropped = emu.injector.counts().get("drop_command", 0)
    assert dropped >= 3
    # each lost command is one the device did not apply (unless its tick's sample was lost too)
    assert dropped - link["unverified"] <= link["not_applied"] <= dropped + link["late"]
    assert link["not_applied_pct"] == pytest.approx(100 * link["not_applied"] / link["commands"])


def test_command_ledger_settles_each_command_from_applied_seq():
    from pncli.backends.serial.ledger import CommandLedger
    led = CommandLedger()
    for c in range(6):
        led.sent(c)
    led.sample(1, 0)        # command 0 applied at tick 1
    led.sample(2, 0)        # command 1 due at tick 2, the device still shows 0: not applied
    led.sample(4, 3)        # sample 3 lost; 4 shows 3: command 2 may have run at tick 3 -> unverified
    led.sample(6, -1)       # sample 5 lost; 6 shows none (vented): 4 and 5 were not applied
    assert (led.not_applied, led.unverified, led.pending) == (3, 1, set())
    led.sent(6)
    led.abandon()
    assert led.unverified == 2 and not led.pending


def test_a_run_whose_commands_were_not_applied_fails_its_link_check(tmp_path, monkeypatch):
    from pncli.app.cli_common import report_run
    set_backend_defaults(monkeypatch, max_rearms=20)
    emu = EmulatorProcess(tmp_path, plan={"seed": 5, "rx_rates": {"drop_command": 0.05}})
    try:
        s = run_open_loop(emu, tmp_path, duration_s=2.0)
    finally:
        emu.stop()
    checks = {c["name"]: c for c in s["checks"]}
    assert s["status"] == "completed" and s["link"]["not_applied_pct"] > 1.0
    assert not checks["link.not_applied_pct"]["passed"]
    with pytest.raises(SystemExit) as e:
        report_run(s, as_json=True)
    assert e.value.code == 1


def test_link_check_limits_come_from_the_experiment_file(tmp_path):
    cfg = tmp_path / "open-loop.toml"
    from pncli.experiments.base import experiments_dir
    text = (experiments_dir() / "open-loop.toml").read_text()
    cfg.write_text(text.replace("link_late_pct = 5.0", "link_late_pct = 7.5"))
    with emulator() as emu:
        s = run_experiment(get_experiment("open-loop"),
                           RunOptions("open-loop", config=cfg, overrides=SHORT, backend="serial",
                                      port=emu.transport.url, out=tmp_path / "run", progress=False))
    c = {c["name"]: c for c in s["checks"]}["link.late_pct"]
    assert c["limit"] == 7.5 and c["passed"] == (c["value"] <= 7.5)
    # the limits are typed like every [checks] entry: a negative percentage is refused up front
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("link_late_pct = 5.0", "link_late_pct = -1.0"))
    from pncli.errors import ConfigError
    with pytest.raises(ConfigError, match="link_late_pct"):
        run_experiment(get_experiment("open-loop"),
                       RunOptions("open-loop", config=bad, overrides=SHORT, backend="sim",
                                  out=tmp_path / "bad", progress=False))
    assert not (tmp_path / "bad").exists()


# -- 4. DISARM is retried like HELLO ------------------------------------------------------------------
@pytest.mark.parametrize("drop", [{"DISARM": 1}, {"STATUS": 2}])
def test_lost_disarm_or_status_while_connecting_is_retried(drop):
    with emulator(plan=FaultPlan(drop_first=drop)) as emu:
        b = SerialBackend(emu.transport.url)
        t0 = time.perf_counter()
        b.connect()
        took = time.perf_counter() - t0
        assert b.timing()["disarm_requests"] >= 2
        assert took < b.timeout_s                       # not the 2 s timeout
        b.disconnect()
        assert b.disarmed_on_exit


# -- 5. every exit path vents: SIGTERM, link loss ----------------------------------------------------------
CHILD = """
import sys
from pncli.app.cli import main
main(["run", sys.argv[2], "--out", sys.argv[1], "--json", *sys.argv[3:]])
"""


def _start(out, experiment, *args):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-c", CHILD, str(out), experiment, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env)


def _wait_for_ticks(out, proc, min_bytes=200_000, timeout=90):
    t0 = time.time()
    while time.time() - t0 < timeout:
        rec = out / "record.mcap"
        if rec.exists() and rec.stat().st_size > min_bytes:
            return
        if proc.poll() is not None:
            raise AssertionError(f"run ended early: {proc.stderr.read().decode()[-500:]}")
        time.sleep(0.05)
    raise AssertionError("record did not grow")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_are_handled_like_ctrl_c(tmp_path, sig):
    out = tmp_path / "run"
    p = _start(out, "open-loop", "--config", long_open_loop(tmp_path))   # still ticking when signalled
    _wait_for_ticks(out, p)
    p.send_signal(sig)
    assert p.wait(timeout=60) == 130
    rd = open_record(out / "record.mcap")
    assert not rd.truncated and rd.status == "interrupted" and rd.message_count("/sensors") > 100
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and signal.Signals(sig).name in s["reason"] and s["exit_code"] == 130


def test_sigterm_on_a_serial_run_disarms_the_device(tmp_path):
    emu = EmulatorProcess(tmp_path)
    try:
        out = tmp_path / "run"
        p = _start(out, "step-response", "--backend", "serial", "--port", emu.url, "--axis", "z")
        # the record exists once the run has its signal handlers; the run then lasts 8 s
        _wait_for_ticks(out, p, min_bytes=0)
        time.sleep(1.0)
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=60) == 130
    finally:
        st = emu.stop()
    assert st["device_state"] == "DISARMED" and st["host_disconnects"] >= 1   # more if it reconnected
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and "SIGTERM" in s["reason"]
    assert s["timing"]["disarmed_on_exit"] is True
    assert not open_record(out / "record.mcap").truncated


def test_disarm_is_sent_after_a_lost_link():
    plan = FaultPlan(events=(FaultEvent(30, "stall", 25),))
    with emulator("realtime", plan=plan) as emu:
        b = SerialBackend(emu.transport.url, max_reconnects=0)
        b.connect()
        b.arm()
        with pytest.raises(LinkLost):
            while True:
                b.send_action(np.full(6, 0.3))
                b.get_observation()
        time.sleep(0.05)
        assert emu.device.state == DeviceState.SAFE           # the watchdog vented it ...
        b.disconnect()                                        # ... and DISARM still reaches it
        assert b.disarmed_on_exit
        assert emu.device.state == DeviceState.DISARMED and emu.device.latched == 0


def test_reboot_mid_run_aborts_with_exit_3_and_a_final_disarm(tmp_path):
    plan = FaultPlan(events=(FaultEvent(40, "reboot"),))
    with emulator(plan=plan) as emu:
        s = run_open_loop(emu, tmp_path)
        assert emu.device.counters["reboots"] == 1
    assert s["status"] == "aborted" and s["exit_code"] == 3 and "rebooted" in s["reason"]
    assert s["timing"]["disarmed_on_exit"] is True and emu.device.state == DeviceState.DISARMED
    assert not open_record(s["record"]).truncated


# -- 6. reconnection, bounded and recorded -------------------------------------------------------------
def test_a_100_ms_outage_is_reconnected_and_the_run_goes_on(tmp_path, monkeypatch):
    set_backend_defaults(monkeypatch, max_rearms=20, max_reconnects=20)
    emu = EmulatorProcess(tmp_path, plan={"events": [{"tick": 150, "kind": "stall", "ticks": 10}]})
    try:
        s = run_open_loop(emu, tmp_path, duration_s=3.0)
    finally:
        emu.stop()
    assert s["status"] == "completed", s["reason"]
    link = s["link"]
    assert link["reconnects"] >= 1 and link["frames_lost"] >= 10
    checks = {c["name"]: c for c in s["checks"]}
    assert not checks["link.reconnects"]["passed"] and not checks["link.frames_lost_pct"]["passed"]
    ev = events(s)
    assert any(e.startswith("link lost after tick") for e in ev)
    assert any(e.startswith("reconnected after") and "same boot" in e for e in ev)
    assert s["simulated_s"] == pytest.approx(3.0 - T, abs=1.5 * T)     # the run kept its length


def test_a_port_that_stays_gone_ends_the_run_after_the_reconnection_bound(tmp_path):
    plan = FaultPlan(events=(FaultEvent(50, "close"),))
    with emulator(plan=plan) as emu:
        s = run_open_loop(emu, tmp_path)
    assert s["status"] == "aborted" and s["exit_code"] == 3
    # (or, on a shared machine, another emulator took the freed pty path: a new boot id, refused)
    assert "reconnection failed" in s["reason"] or "rebooted during the outage" in s["reason"]
    assert not open_record(s["record"]).truncated


# -- 7. lock-step recovers a lost frame by retransmission ---------------------------------------------------
@pytest.mark.parametrize("plan", [FaultPlan(seed=3, rates={"drop_frame": 0.02}),
                                  FaultPlan(seed=3, rates={"flip": 0.02}),
                                  FaultPlan(seed=3, drop_command=0.02)])
def test_lockstep_recovers_lost_frames_by_retransmission(tmp_path, plan):
    with emulator(plan=plan) as emu:
        t0 = time.perf_counter()
        s = run_open_loop(emu, tmp_path, duration_s=2.0)
        wall = time.perf_counter() - t0
        log = list(emu.injector.log)
    assert s["status"] == "completed", s["reason"]
    link = s["link"]
    # the faults that hit the run's exchanges (one may land on the closing DISARM, after the last tick)
    lost = sum(1 for r in log if r.tick < link["ticks"])
    assert lost >= 2
    assert link["retransmissions"] >= lost and link["frames_lost"] == 0 and link["not_applied"] == 0
    assert wall < lost * 2.0            # each loss cost a retransmission, not the 2 s link timeout
    assert armed_and_applied(s)


# -- 8. the emulator ends disarmed when its host disconnects ---------------------------------------------
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("tcp", [False, True])
def test_emulator_disarms_when_the_host_leaves_without_disarm(mode, tcp):
    with emulator(mode, tcp=tcp) as emu:
        b = SerialBackend(emu.transport.url)
        b.connect()
        b.arm()
        assert emu.device.state == DeviceState.ARMED
        b._close_port()                     # the host dies: no DISARM (in real time the watchdog may
                                            # trip first: SAFE, then DISARMED when the port closes)
        t0 = time.time()
        while emu.device.state != DeviceState.DISARMED and time.time() - t0 < 2:
            time.sleep(0.01)
        assert emu.device.state == DeviceState.DISARMED and np.all(emu.device.active == 0)
        assert emu.counters["host_disconnects"] == 1
        # the next host connects and arms as usual
        with SerialBackend(emu.transport.url) as b2:
            b2.arm()
            assert b2.armed


# -- 9. the time base is the device's tick counter ----------------------------------------------------------
def test_lost_frames_do_not_stretch_a_realtime_run(tmp_path, monkeypatch):
    set_backend_defaults(monkeypatch, max_rearms=20, max_reconnects=20)
    emu = EmulatorProcess(tmp_path, plan={"seed": 9, "rates": {"drop_frame": 0.05}})
    try:
        s = run_open_loop(emu, tmp_path, duration_s=2.0)
    finally:
        emu.stop()
    assert s["status"] == "completed", s["reason"]
    rd = open_record(s["record"])
    t = rd.array("/sensors", "seq")[:, 0]
    n = rd.message_count("/sensors")
    assert s["link"]["frames_lost"] >= 3 and n < 200
    assert t[-1] - t[0] == pytest.approx(199, abs=1)                  # 2 s of device ticks
    ts = rd.table("/sensors")["t_s"].to_numpy()
    np.testing.assert_allclose(ts, (t - t[0]) * T, atol=1e-9)          # t = (k - k0) * period


# -- 10. corner cases of docs/protocol.md ---------------------------------------------------------------------
def _dev(lockstep=False):
    d = DeviceModel(RIG, seed=0, lockstep=lockstep)
    d.receive(Hello(1, PROTOCOL_VERSION, SCHEMA_HASH))
    return d


def test_arm_while_armed_does_not_reset_the_watchdog():
    d = _dev()
    d.tick()
    d.receive(Arm(2))
    d.receive(Command(0, (0,) * 6))
    d.tick()                                  # latched: miss counter 0
    for _ in range(2):
        st = d.receive(Arm(3))[0]
        assert st.code == StatusCode.OK and d.state == DeviceState.ARMED
        d.tick()                              # misses 1, 2 (ARM did not reset them)
    out = d.tick()                            # miss 3: SAFE
    assert d.state == DeviceState.SAFE and isinstance(out[-1], Sample) and out[-1].state == DeviceState.SAFE


def test_hello_leaves_an_armed_device_armed():
    d = _dev()
    d.tick()
    d.receive(Arm(2))
    d.receive(Command(0, (5000,) * 6))
    d.tick()
    out = d.receive(Hello(9, PROTOCOL_VERSION, SCHEMA_HASH))
    assert isinstance(out[0], HelloAck) and out[0].state == DeviceState.ARMED
    assert d.state == DeviceState.ARMED and d.applied_seq == 0


def _raw_frame(payload: bytes) -> bytes:
    """A CRC-valid frame around any payload (another version's message, an unknown type)."""
    import struct
    from pncli.protocol.cobs import cobs_encode
    from pncli.protocol.crc import crc16_ccitt_false
    return b"\x00" + cobs_encode(payload + struct.pack("<H", crc16_ccitt_false(payload))) + b"\x00"


def test_hello_of_another_length_is_answered_and_unknown_types_are_not():
    d = _dev()
    dec = StreamDecoder()
    # a version-2 HELLO one byte longer: same header, version and schema hash first
    longer = bytes([0x01]) + (5).to_bytes(4, "little") + (2).to_bytes(2, "little") \
        + (0x12345678).to_bytes(4, "little") + b"\x07"
    (err,) = list(dec.feed(_raw_frame(longer)))
    out = d.receive_error(err)
    assert len(out) == 1 and isinstance(out[0], HelloAck) and out[0].seq == 5
    assert not d.handshake_ok and d.counters["rx_corrupt"] == 0
    assert d.receive(Arm(6))[0].code == StatusCode.NO_HANDSHAKE
    (err,) = list(dec.feed(_raw_frame(bytes([0x42]) + (6).to_bytes(4, "little"))))
    assert d.receive_error(err) == [] and d.counters["rx_corrupt"] == 1      # unknown type: dropped, counted
    # a device -> host type sent to the device is answered UNEXPECTED
    st = d.receive(Status(7, 0, 0, 0, 0, 0))[0]
    assert isinstance(st, Status) and st.code == StatusCode.UNEXPECTED and st.request_type == 0x83


def test_applied_seq_during_hold_ticks_and_after_arm_and_disarm():
    d = _dev()
    s0 = d.tick()[-1]
    assert s0.seq == 0 and s0.applied_seq == 0xFFFFFFFF              # nothing applied since boot
    d.receive(Arm(2))
    d.receive(Command(0, (1000,) * 6))
    assert d.tick()[-1].applied_seq == 0
    assert d.tick()[-1].applied_seq == 0                             # hold tick: the last applied command
    d.receive(Disarm(3))
    s = d.tick()[-1]
    assert s.state == DeviceState.DISARMED and s.applied_seq == 0xFFFFFFFF and np.all(d.active == 0)
    d.receive(Arm(4))
    s = d.tick()[-1]                                                 # armed, no command yet
    assert s.state == DeviceState.ARMED and s.applied_seq == 0xFFFFFFFF


def test_fault_plan_new_keys_are_validated(tmp_path):
    with pytest.raises(ConfigError, match="drop_first: unknown message 'ARMS'"):
        FaultPlan(drop_first={"ARMS": 1})
    with pytest.raises(ConfigError, match="refuse_arm"):
        FaultPlan(refuse_arm="OK")
    p = tmp_path / "plan.toml"
    p.write_text('[drop_first]\nARM = 2\n[device]\nrefuse_arm = "NO_HANDSHAKE"\n'
                 '[[events]]\ntick = 5\nkind = "drop_commands"\nticks = 4\n')
    from pncli.emulator import load_fault_plan
    plan = load_fault_plan(p)
    assert plan.drop_first == {"ARM": 2} and plan.refuse_arm == "NO_HANDSHAKE"
    assert plan.events[0].kind == "drop_commands" and plan.events[0].ticks == 4


def test_calibrate_sensors_works_right_after_a_lockstep_run(tmp_path):
    """Point 8's symptom: the SAMPLE a lock-step device resends after HELLO predates the DISARM."""
    from click.testing import CliRunner
    from pncli.app.cli_serial import calibrate_sensors
    with emulator(initial="vented") as emu:
        s = run_open_loop(emu, tmp_path, duties=[0.0, 0.0])      # the rods stay at rest
        assert s["status"] == "completed"
        r = CliRunner().invoke(calibrate_sensors, ["--port", emu.transport.url, "--out",
                                                   str(tmp_path / "sensors.toml"), "--samples", "20"])
        assert r.exit_code == 0, r.output
        assert emu.device.state == DeviceState.DISARMED
