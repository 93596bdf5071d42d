"""The emulated device (state machine, watchdog, ADC), fault injection and transports."""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from pncli.backends.sim import SimBackend
from pncli.emulator import (
    DeviceCalibration, DeviceModel, Emulator, FaultEvent, FaultInjector, FaultPlan, PtyTransport, TcpTransport,
    load_fault_plan,
)
from pncli.emulator.faults import DESTRUCTIVE
from pncli.errors import ConfigError, PncliError
from pncli.plant.params import load_rig
from pncli.protocol.codec import DecodeError, StreamDecoder, encode
from pncli.protocol.messages import (
    NO_SEQ, SCHEMA_HASH, Arm, Command, DeviceState, Disarm, Fault, FaultFlag, Hello, HelloAck, HelloAckFlag,
    Sample, Status, StatusCode,
)

RIG = load_rig()


def _device(**kw) -> DeviceModel:
    return DeviceModel(RIG, seed=kw.pop("seed", 3), **kw)


def _armed(**kw) -> DeviceModel:
    d = _device(**kw)
    d.receive(Hello(1, 1, SCHEMA_HASH))
    (st,) = d.receive(Arm(2))
    assert st.code == StatusCode.OK and d.state == DeviceState.ARMED
    return d


def _samples(msgs):
    return [m for m in msgs if isinstance(m, Sample)]


# -- state machine ---------------------------------------------------------------------------------
def test_boots_disarmed_and_arm_needs_matching_handshake():
    d = _device()
    assert d.state == DeviceState.DISARMED
    (st,) = d.receive(Arm(1))
    assert st.code == StatusCode.NO_HANDSHAKE and d.state == DeviceState.DISARMED
    ack, = d.receive(Hello(2, 1, SCHEMA_HASH ^ 1))
    assert isinstance(ack, HelloAck) and ack.schema_hash == SCHEMA_HASH and ack.seq == 2
    assert d.receive(Arm(3))[0].code == StatusCode.NO_HANDSHAKE
    d.receive(Hello(4, 1, SCHEMA_HASH))
    assert d.receive(Arm(5))[0].code == StatusCode.OK and d.state == DeviceState.ARMED


def test_hello_ack_describes_the_device():
    d = _device(lockstep=True)
    (s0,) = d.tick()
    ack, again = d.receive(Hello(9, 1, SCHEMA_HASH))
    assert again == s0  # lock-step resends the current sample
    assert ack.period_us == 10000 and ack.watchdog_ticks == 3 and ack.flags & HelloAckFlag.LOCKSTEP
    assert (ack.n_pot, ack.n_pressure, ack.n_force) == (6, 6, 1)
    assert ack.pot_lsb_m == RIG.sensors.pot_resolution_m and ack.pot_zero == 256


def test_commands_apply_from_the_next_tick():
    d = _armed()
    (s0,) = d.tick()
    assert s0.applied_seq == NO_SEQ
    d.receive(Command(0, (1000, 2000, 3000, 4000, 5000, 6000)))
    assert np.all(d.active == 0.0)
    d.advance()
    (s1,) = d.tick()
    assert s1.applied_seq == 0 and s1.state == DeviceState.ARMED
    assert np.allclose(d.active, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])


@pytest.mark.parametrize("stop_after", [0, 1, 7])
def test_watchdog_trips_three_ticks_after_last_command_and_needs_rearming(stop_after):
    d = _armed()
    d.tick()
    for _ in range(stop_after):
        d.receive(Command(d.k, (5000,) * 6))
        d.advance()
        d.tick()
    d.receive(Command(d.k, (5000,) * 6))
    d.advance()
    (s,) = d.tick()
    last_latch = d.k
    assert s.applied_seq == last_latch - 1
    trip = None
    for _ in range(6):
        d.advance()
        out = d.tick()
        if any(isinstance(m, Fault) for m in out):
            trip = d.k
            break
        assert np.all(d.active == 0.5)  # holds the last command until the trip
    assert trip is not None and 2 <= trip - last_latch <= 4
    assert trip - last_latch == 3
    (s,) = _samples(out)
    assert s.state == DeviceState.SAFE and s.faults & FaultFlag.WATCHDOG
    assert np.all(d.active == 0.0)
    # SAFE ignores commands and refuses a bare ARM
    d.receive(Command(d.k, (9000,) * 6))
    d.advance()
    (s,) = d.tick()
    assert s.state == DeviceState.SAFE and np.all(d.active == 0.0) and s.faults & FaultFlag.WATCHDOG
    assert d.receive(Arm(10))[0].code == StatusCode.BAD_STATE
    # DISARM + ARM clears the latch
    st, = d.receive(Disarm(11))
    assert st.code == StatusCode.OK and st.faults == 0 and d.state == DeviceState.DISARMED
    assert d.receive(Arm(12))[0].code == StatusCode.OK
    d.receive(Command(d.k, (2500,) * 6))
    d.advance()
    (s,) = d.tick()
    assert s.state == DeviceState.ARMED and s.faults == 0 and np.allclose(d.active, 0.25)


# invalid commands (from the future, duty above 1, older than the newest, while disarmed): one
# test for both implementations, tests/test_firmware.py::test_invalid_commands_are_rejected_and_flagged


def test_corrupt_frames_are_flagged_in_next_sample():
    d = _device()
    d.tick()
    d.receive_error(DecodeError("x"))
    (s,) = d.tick()
    assert s.faults & FaultFlag.RX_CORRUPT and d.counters["rx_corrupt"] == 1
    (s,) = d.tick()
    assert s.faults == 0


def test_reboot_resets_firmware_but_not_the_plant():
    d = _armed()
    for _ in range(5):
        d.tick()
        d.advance()
    t_plant = d.plant.t_s
    boot = d.boot_id
    d.reboot()
    (s,) = d.tick()
    assert s.seq == 0 and s.state == DeviceState.DISARMED and s.applied_seq == NO_SEQ
    assert d.boot_id != boot and not d.handshake_ok and d.plant.t_s == t_plant
    assert d.receive(Arm(1))[0].code == StatusCode.NO_HANDSHAKE


# -- sensors -----------------------------------------------------------------------------------------
def test_device_counts_reproduce_sim_backend_exactly():
    d = _armed(seed=11)
    cal = d.adc.host_calibration()
    sim = SimBackend(RIG, seed=11)
    sim.connect()
    duties = np.random.default_rng(4).integers(0, 10001, (200, 6))
    for k in range(200):
        if k:
            d.advance()
        (s,) = d.tick()
        o = sim.get_observation()
        rod, pr, f = cal.to_si(s)
        assert s.seq == o.seq
        np.testing.assert_array_equal(rod, o.rod_m)
        np.testing.assert_array_equal(pr, o.pressure_Pa)
        assert f == o.force_N
        assert (-1 if s.applied_seq == NO_SEQ else s.applied_seq) == o.applied_seq
        d.receive(Command(k, tuple(int(x) for x in duties[k])))
        sim.send_action(duties[k] / 10000)


def test_adc_clamps_and_flags_saturation():
    adc = DeviceCalibration(pot_lsb_m=1e-5, pressure_lsb_Pa=100.0, force_lsb_N=0.01)
    pot, pr, f, sat = adc.to_counts(np.zeros(6), np.zeros(6), 0.0)
    assert pot == (256,) * 6 and pr == (1024,) * 6 and f == 0 and not sat
    pot, pr, f, sat = adc.to_counts(np.full(6, -1.0), np.full(6, 1e9), 1e9)
    assert pot == (0,) * 6 and pr == (65535,) * 6 and f == 2 ** 31 - 1 and sat
    rod, p, force = adc.host_calibration().to_si(Sample(0, 0, (356,) * 6, (1124,) * 6, 5, 0, 0, 0))
    assert np.allclose(rod, 1e-3) and np.allclose(p, 1e4) and force == pytest.approx(0.05)


# -- fault plans -------------------------------------------------------------------------------------
def test_fault_plan_from_toml(tmp_path):
    p = tmp_path / "plan.toml"
    p.write_text('seed = 4\nstart_tick = 10\n[rates]\nflip = 0.1\ndrop_frame = 0.05\n'
                 '[rx_rates]\ndrop_command = 0.02\n[device]\nschema_hash = 0xDEADBEEF\n'
                 '[[events]]\ntick = 30\nkind = "stall"\nticks = 4\n[[events]]\ntick = 20\nkind = "reboot"\n')
    plan = load_fault_plan(p)
    assert plan.seed == 4 and plan.start_tick == 10 and plan.rates == {"flip": 0.1, "drop_frame": 0.05}
    assert plan.schema_hash == 0xDEADBEEF and plan.drop_command == 0.02
    assert plan.events == (FaultEvent(20, "reboot"), FaultEvent(30, "stall", 4))


@pytest.mark.parametrize("text, match", [
    ("[rates]\nsmash = 0.1\n", "unknown rate 'smash'"),
    ("[rates]\nflip = 0.7\ndrop_frame = 0.6\n", "add up"),
    ("[[events]]\ntick = 3\nkind = \"explode\"\n", "unknown event kind"),
    ("colour = 1\n", "unknown key 'colour'"),
    ("[[events]]\nkind = \"stall\"\n", "malformed"),
    ("seed = [", "not valid TOML"),
])
def test_bad_fault_plans_are_one_line_config_errors(tmp_path, text, match):
    p = tmp_path / "plan.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match) as e:
        load_fault_plan(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value)
    assert issubclass(ConfigError, PncliError)


def _stream(plan, n=3000):
    d = _device(seed=1)
    inj = FaultInjector(plan)
    sent, wire = [], bytearray()
    for g in range(n):
        (s,) = d.tick()
        sent.append(s)
        wire += inj.mangle(encode(s), g, s.seq)
    return sent, bytes(wire), inj


def test_injected_faults_are_logged_counted_and_never_accepted():
    rates = {"drop_frame": 0.02, "drop_byte": 0.02, "flip": 0.03, "insert": 0.02, "truncate": 0.02}
    sent, wire, inj = _stream(FaultPlan(seed=9, rates=rates))
    dec = StreamDecoder()
    got = [m for m in dec.feed(wire) if isinstance(m, Sample)]
    by_seq = {s.seq: s for s in sent}
    assert all(by_seq[m.seq] == m for m in got)                      # no corrupted frame accepted
    lost = set(by_seq) - {m.seq for m in got}
    assert lost == set(inj.lost_seqs())                                # lost frames == injected
    counts = inj.counts()
    assert dec.frames_corrupt == sum(counts.get(k, 0) for k in DESTRUCTIVE if k != "drop_frame")
    assert set(counts) == set(rates) and all(v > 20 for v in counts.values())
    assert len(inj.log) == sum(counts.values())


def test_garbage_bursts_cost_no_sample():
    sent, wire, inj = _stream(FaultPlan(seed=2, rates={"garbage": 0.2}), n=1000)
    dec = StreamDecoder()
    got = [m for m in dec.feed(wire) if isinstance(m, Sample)]
    assert got == sent and inj.counts()["garbage"] > 150 and dec.frames_corrupt > 0


def test_fault_injection_is_deterministic():
    plan = FaultPlan(seed=5, rates={"flip": 0.1, "drop_frame": 0.1, "garbage": 0.1})
    a = _stream(plan, 300)
    b = _stream(plan, 300)
    c = _stream(FaultPlan(seed=6, rates=plan.rates), 300)
    assert a[1] == b[1] and a[2].log == b[2].log
    assert a[1] != c[1]


# -- transports ------------------------------------------------------------------------------------
def test_pty_transport_round_trip_and_never_blocks():
    with PtyTransport() as tr:
        fd = os.open(tr.url, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tr.write(b"\x00abc\x00")
            select.select([fd], [], [], 1.0)
            assert os.read(fd, 100) == b"\x00abc\x00"
            os.write(fd, b"xyz")
            assert tr.wait_readable(1.0) and tr.read() == b"xyz"
            t0 = time.perf_counter()
            for _ in range(200):
                tr.write(b"\x01" * 4096)       # nobody reads: dropped, not blocked
            assert time.perf_counter() - t0 < 1.0 and tr.tx_dropped > 0
        finally:
            os.close(fd)


def test_tcp_transport_serves_one_client_at_a_time():
    with TcpTransport("127.0.0.1", 0) as tr:
        assert tr.url.startswith("socket://127.0.0.1:")
        a = socket.create_connection(("127.0.0.1", tr.port), timeout=1)
        tr.wait_readable(0.2)
        assert tr.connected
        b = socket.create_connection(("127.0.0.1", tr.port), timeout=1)
        tr.wait_readable(0.2)
        b.settimeout(1)
        assert b.recv(10) == b""                                   # refused: closed at once
        a.sendall(b"hi")
        assert tr.wait_readable(1.0) and tr.read() == b"hi"
        tr.write(b"yo")
        a.settimeout(1)
        assert a.recv(10) == b"yo"
        a.close()
        b.close()
        tr.wait_readable(0.2)
        tr.read()
        assert not tr.connected and tr.clients_refused == 1


def test_lockstep_emulator_speaks_the_protocol_over_a_pty():
    dev = _device(lockstep=True)
    tr = PtyTransport()
    emu = Emulator(dev, tr, mode="lockstep", record=True).start()
    fd = os.open(tr.url, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    dec = StreamDecoder(synced=True)

    def exchange(data, want):
        os.write(fd, data)
        got, end = [], time.perf_counter() + 2.0
        while len(got) < want and time.perf_counter() < end:
            if select.select([fd], [], [], 0.1)[0]:
                got += dec.feed(os.read(fd, 4096))
        return got

    try:
        os.read(fd, 4096) if select.select([fd], [], [], 0.2)[0] else None  # SAMPLE 0 sent at boot
        ack, s0 = exchange(encode(Hello(1, 1, SCHEMA_HASH)), 2)
        assert isinstance(ack, HelloAck) and s0.seq == 0
        st, s1 = exchange(encode(Arm(2)) + encode(Command(0, (5000,) * 6)), 2)
        assert isinstance(st, Status) and st.code == StatusCode.OK and s1.seq == 1 and s1.applied_seq == 0
        (s2,) = exchange(encode(Command(1, (0,) * 6)), 1)
        assert s2.seq == 2 and emu.sent[-1] == s2
    finally:
        os.close(fd)
        emu.stop()
        emu.join(2)
        tr.close()
    assert emu.error is None


def test_emulator_module_prints_port_and_stops_on_signal(tmp_path):
    stats = tmp_path / "stats.json"
    faults = tmp_path / "faults.jsonl"
    plan = tmp_path / "plan.toml"
    plan.write_text('[[events]]\ntick = 0\nkind = "garbage"\n')
    p = subprocess.Popen([sys.executable, "-m", "pncli.emulator", "--tcp", "127.0.0.1:0", "--mode", "realtime",
                          "--faults", str(plan), "--fault-log", str(faults), "--stats", str(stats)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = p.stdout.readline().strip()
        assert url.startswith("socket://127.0.0.1:")
        time.sleep(0.2)
        p.send_signal(signal.SIGINT)
        assert p.wait(10) == 0
    finally:
        if p.poll() is None:
            p.kill()
    s = json.loads(stats.read_text())
    assert s["mode"] == "realtime" and s["ticks"] >= 1 and s["stopped"] == "interrupted"
    assert json.loads(faults.read_text().splitlines()[0])["kind"] == "garbage"


def test_emulator_module_reports_bad_input_in_one_line(tmp_path, capsys):
    from pncli.emulator.__main__ import main
    assert main(["--faults", str(tmp_path / "missing.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "fault plan not found" in err and "\n" not in err
    assert main(["--tcp", "nonsense"]) == 2


def test_emulate_command_with_click_runner(tmp_path):
    from click.testing import CliRunner

    from pncli.app.cli_serial import emulate
    plan = tmp_path / "plan.toml"
    plan.write_text('[[events]]\ntick = 3\nkind = "close"\n')
    stats = tmp_path / "s.json"
    r = CliRunner().invoke(emulate, ["--mode", "realtime", "--faults", str(plan), "--stats", str(stats)])
    assert r.exit_code == 0, r.output
    assert r.output.splitlines()[0].startswith("/dev/pts/")
    s = json.loads(stats.read_text())
    assert s["stopped"] == "closed by fault plan" and s["faults_injected"] == {"close": 1}
    r = CliRunner().invoke(emulate, ["--pty", "--tcp", "127.0.0.1:0"])
    assert r.exit_code == 2 and "exclusive" in r.output
