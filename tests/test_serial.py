"""The serial host backend against the emulator on a pty / TCP, and its error paths."""

from __future__ import annotations

import contextlib
import json
import os
import random
import socket
import threading
import time
import tty

import numpy as np
import pytest
import serial
from click.testing import CliRunner

from emulator_process import serving

from pncli.app.cli_serial import calibrate_sensors
from pncli.backends.base import LinkLost
from pncli.backends.serial import SerialBackend, load_calibration, open_serial_backend
from pncli.backends.sim import SimBackend
from pncli.emulator import DeviceModel, Emulator, FaultEvent, FaultPlan
from pncli.emulator.faults import DESTRUCTIVE
from pncli.errors import PncliError
from pncli.plant.params import load_rig
from pncli.protocol.messages import DeviceState, FaultFlag

RIG = load_rig()
T = 0.01


@contextlib.contextmanager
def emulator(mode="lockstep", plan=None, seed=7, tcp=False, record=False):
    dev = DeviceModel(RIG, seed=seed, lockstep=(mode == "lockstep"),
                      protocol_version=plan.protocol_version if plan else None,
                      schema_hash=plan.schema_hash if plan else None)
    with serving(Emulator, dev, mode, plan, tcp, record=record) as emu:
        yield emu


def _run(b, n, duties=0.3):
    seqs = []
    for _ in range(n):
        o = b.get_observation()
        seqs.append(o.seq)
        b.send_action(np.full(6, duties))
    return seqs


# -- lock-step equivalence with the simulator ----------------------------------------------------------
def test_lockstep_over_pty_reproduces_sim_backend():
    duties = np.random.default_rng(123).integers(0, 10001, (200, 6)) / 10000
    with emulator("lockstep", seed=21) as emu:
        b = SerialBackend(emu.transport.url, calibration=emu.device.adc.host_calibration())
        sim = SimBackend(RIG, seed=21)
        with b, sim:
            assert b.lockstep and b.period_s == sim.period_s
            for k in range(200):
                o, s = b.get_observation(), sim.get_observation()
                assert o.seq == s.seq == k and o.t_s == s.t_s and o.applied_seq == s.applied_seq
                assert np.all(np.abs(o.rod_m - s.rod_m) <= RIG.sensors.pot_resolution_m)
                assert np.all(np.abs(o.pressure_Pa - s.pressure_Pa) <= RIG.sensors.pressure_resolution_Pa)
                assert abs(o.force_N - s.force_N) <= RIG.sensors.force_resolution_N
                np.testing.assert_array_equal(o.rod_m, s.rod_m)          # in fact bit-identical
                np.testing.assert_array_equal(o.pressure_Pa, s.pressure_Pa)
                a = b.send_action(duties[k])
                sim.send_action(duties[k])
                # the first command goes with ARM: confirmed by STATUS and by the sample that follows
                assert a.armed == (k > 0) and a.seq == k
                assert k == 0 or np.array_equal(a.duties, duties[k])
            t = b.timing()
        assert t["frames_lost"] == 0 and t["frames_corrupt"] == 0 and t["deadline_misses"] == 0
        assert emu.device.state == DeviceState.DISARMED        # disconnect vented the rig
        assert np.all(emu.device.active == 0.0)


def test_lockstep_over_tcp_with_nominal_calibration():
    with emulator("lockstep", tcp=True, seed=2) as emu:
        with open_serial_backend(emu.transport.url) as b:
            assert b.calibration.source.startswith("device nominal")
            assert b.describe()["lockstep"] is True
            _run(b, 20)
            o = b.get_observation()
            assert o.seq == 20 and np.all(np.abs(o.rod_m) < 0.02)
            assert json.dumps(b.timing())


def test_nominal_calibration_is_within_one_count_of_exact():
    with emulator("lockstep", seed=3) as emu:
        with SerialBackend(emu.transport.url) as b:
            o = b.get_observation()
        exact = emu.device.adc.host_calibration().to_si(b.last_raw)
        assert np.all(np.abs(o.rod_m - exact[0]) < RIG.sensors.pot_resolution_m)
        assert np.all(np.abs(o.pressure_Pa - exact[1]) < RIG.sensors.pressure_resolution_Pa)


# -- real time: losses, corruption, deadlines, stalls --------------------------------------------------
def test_realtime_counts_match_injected_faults():
    rates = {"drop_frame": 0.02, "drop_byte": 0.01, "flip": 0.02, "insert": 0.01, "truncate": 0.01}
    plan = FaultPlan(seed=12, rates=rates, start_tick=20)
    with emulator("realtime", plan=plan, record=True) as emu:
        b = SerialBackend(emu.transport.url, link_timeout_periods=20)
        b.connect()
        first = None
        while True:
            o = b.get_observation()
            first = o.seq if first is None else first
            b.send_action(np.full(6, 0.2))
            if o.seq >= 220:
                break
        emu.stop()
        emu.join(2)
        with pytest.raises(LinkLost):          # drain everything the emulator wrote
            while True:
                b.get_observation()
        t = b.timing()
        b.disconnect()
    assert first < 20
    inj = emu.injector
    last = max(s.seq for s in emu.sent)
    counts = inj.counts()
    destroyed = [s for s in inj.lost_seqs() if s < last]
    assert len(destroyed) >= 5
    assert t["frames_lost"] == len(destroyed)
    assert t["frames_corrupt"] == sum(counts.get(k, 0) for k in DESTRUCTIVE if k != "drop_frame")


def test_realtime_deadline_misses_follow_dropped_commands():
    plan = FaultPlan(seed=4, drop_command=0.1, start_tick=10)
    with emulator("realtime", plan=plan) as emu:
        with SerialBackend(emu.transport.url) as b:
            _run(b, 120)
            t = b.timing()
    dropped = emu.injector.counts().get("drop_command", 0)
    assert dropped >= 4
    # every dropped command is a miss the device reports; misses beyond that are late commands
    assert dropped - 1 <= t["deadline_misses"] <= dropped + t["late_commands"] + t["samples_stale"]
    assert t["latency_n"] == 120 and t["latency_p99_ms"] < 10.0


def test_stall_raises_link_lost_within_three_periods_and_device_goes_safe():
    plan = FaultPlan(events=(FaultEvent(40, "stall", 30),))
    with emulator("realtime", plan=plan) as emu:
        b = SerialBackend(emu.transport.url, max_reconnects=0)    # the raw loss, no reconnection
        b.connect()
        t_last = None
        with pytest.raises(LinkLost, match="no valid sample") as e:
            while True:
                b.get_observation()
                t_last = time.perf_counter()
                b.send_action(np.full(6, 0.4))
        waited = time.perf_counter() - t_last
        assert "\n" not in str(e.value) and emu.transport.url in str(e.value)
        assert 3 * T - 0.002 <= waited <= 3 * T + 0.025
        with pytest.raises(LinkLost):
            b.get_observation()               # stays lost until reconnect
        time.sleep(0.05)
        dev = emu.device
        assert dev.state == DeviceState.SAFE and dev.counters["watchdog_trips"] == 1
        # reconnect through the handshake: the latched fault needs re-arming
        time.sleep(0.25)                      # wait for the stall to end
        b.reconnect()                         # connect DISARMs: the latch is cleared
        assert dev.state == DeviceState.DISARMED and dev.latched == 0
        seqs = _run(b, 5, 0.1)
        assert b.device_state == DeviceState.ARMED and dev.state == DeviceState.ARMED
        assert seqs == sorted(seqs)
        assert b.timing()["reconnects"] == 1 and b.timing()["link_lost"] == 1
        b.disconnect()


def test_watchdog_trip_is_reported_and_rearm_recovers():
    with emulator("realtime") as emu:
        with SerialBackend(emu.transport.url, auto_rearm=False) as b:
            _run(b, 5)
            time.sleep(6 * T)                 # the host stops answering: watchdog trips
            o = b.get_observation()
            assert o.faults & FaultFlag.WATCHDOG and b.device_state == DeviceState.SAFE
            a = b.send_action(np.full(6, 0.5))
            assert not a.armed and np.all(a.duties == 0) and "SAFE" in a.note
            assert b.timing()["samples_stale"] >= 3
            b.rearm()
            _run(b, 4)
            o = b.get_observation()
            assert o.faults == 0 and b.device_state == DeviceState.ARMED
            assert b.last_fault is not None and b.last_fault.faults & FaultFlag.WATCHDOG


def test_reboot_is_link_lost_and_reconnect_restarts_the_sequence():
    plan = FaultPlan(events=(FaultEvent(15, "reboot"),))
    with emulator("lockstep", plan=plan) as emu:
        b = SerialBackend(emu.transport.url)
        b.connect()
        with pytest.raises(LinkLost, match="rebooted"):
            _run(b, 30)
        b.reconnect()
        seqs = _run(b, 5)
        assert seqs == [0, 1, 2, 3, 4] and b.timing()["reboots_detected"] == 1
        b.disconnect()


def test_closed_port_is_link_lost():
    plan = FaultPlan(events=(FaultEvent(10, "close"),))
    with emulator("lockstep", plan=plan) as emu:
        b = SerialBackend(emu.transport.url)
        b.connect()
        # (reconnecting may find another emulator on the freed pty path: a new boot id, refused)
        with pytest.raises(LinkLost, match=r"closed|no valid sample|rebooted during the outage"):
            _run(b, 30)
        b.disconnect()


# -- bad input -------------------------------------------------------------------------------------
@pytest.mark.parametrize("device, match", [({"schema_hash": 0xDEADBEEF}, "schema hash 0xdeadbeef"),
                                           ({"protocol_version": 9}, "protocol version 9")])
def test_other_schema_or_version_is_refused_quickly(device, match):
    with emulator("lockstep", plan=FaultPlan(**device)) as emu:
        t0 = time.perf_counter()
        with pytest.raises(PncliError, match=match) as e:
            SerialBackend(emu.transport.url).connect()
        assert time.perf_counter() - t0 < 0.5
        assert str(e.value).startswith(emu.transport.url + ": ") and "\n" not in str(e.value)


def test_silent_device_times_out_with_pncli_error():
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        path = os.ttyname(slave)
        t0 = time.perf_counter()
        with pytest.raises(PncliError, match="no answer to HELLO within 0.4 s; nothing received") as e:
            SerialBackend(path, timeout_s=0.4).connect()
        assert 0.35 < time.perf_counter() - t0 < 1.0 and path in str(e.value)
        stop = threading.Event()

        def babble():  # a device at another baud rate: bytes, never a valid frame
            while not stop.wait(0.02):
                os.write(master, bytes(random.Random(1).getrandbits(8) | 1 for _ in range(40)) + b"\x00")

        th = threading.Thread(target=babble, daemon=True)
        th.start()
        try:
            with pytest.raises(PncliError, match="corrupt frames.*wrong baud rate"):
                SerialBackend(path, timeout_s=0.3).connect()
        finally:
            stop.set()
            th.join()
    finally:
        os.close(master)
        os.close(slave)
    assert SerialBackend("/dev/null").timeout_s == 2.0


def test_port_problems_are_one_line_pncli_errors():
    with pytest.raises(PncliError, match="/dev/pncli-no-such-port: no such port"):
        SerialBackend("/dev/pncli-no-such-port").connect()
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    t0 = time.perf_counter()
    with pytest.raises(PncliError, match="connection refused"):
        SerialBackend(f"socket://127.0.0.1:{port}").connect()
    assert time.perf_counter() - t0 < 2.0
    with pytest.raises(PncliError, match="not a serial port"):
        SerialBackend("/dev/null").connect()


def test_busy_port_is_refused():
    with emulator("lockstep") as emu:
        other = serial.serial_for_url(emu.transport.url, exclusive=True)
        try:
            with pytest.raises(PncliError, match="port busy"):
                SerialBackend(emu.transport.url).connect()
        finally:
            other.close()


# -- calibration -------------------------------------------------------------------------------------
def test_calibrate_sensors_writes_offsets_of_the_vented_rig(tmp_path):
    out = tmp_path / "cal.toml"
    with emulator("lockstep", seed=5) as emu:
        r = CliRunner().invoke(calibrate_sensors, ["--port", emu.transport.url, "--out", str(out),
                                                   "--samples", "100"])
        assert r.exit_code == 0, r.output + repr(r.exception)
        assert emu.device.state == DeviceState.DISARMED and emu.device.counters["commands_ok"] == 0
        cal = load_calibration(out)
        sens = emu.device.plant.sensors
        truth = emu.device.plant.truth()  # at rest the rods sit slightly into their end stops
        np.testing.assert_allclose(cal.pot_offset, 256 + (truth["rod_m"] + sens.rod_offset_m)
                                   / RIG.sensors.pot_resolution_m, atol=1.0)
        np.testing.assert_allclose(cal.pressure_offset, 1024 + (truth["pressure_Pa"] + sens.pressure_offset_Pa)
                                   / RIG.sensors.pressure_resolution_Pa, atol=1.0)
        assert np.allclose(cal.pot_gain, RIG.sensors.pot_resolution_m, rtol=1e-6)
        with SerialBackend(emu.transport.url, calibration=out) as b:
            p = []
            for _ in range(50):
                p.append(b.get_observation().pressure_Pa)
                b.send_action(np.zeros(6))
        assert np.all(np.abs(np.mean(p, axis=0)) < 200.0)   # offsets of ~1 kPa removed, noise 250 Pa


def test_calibrate_sensors_on_a_missing_port_is_a_pncli_error(tmp_path):
    r = CliRunner().invoke(calibrate_sensors, ["--port", "/dev/pncli-none", "--out", str(tmp_path / "c.toml")])
    assert isinstance(r.exception, PncliError) and "/dev/pncli-none" in str(r.exception)


def test_malformed_calibration_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[pot]\noffset_counts = [1, 2]\ngain_m_per_count = [1, 1, 1, 1, 1, 1]\n")
    with pytest.raises(PncliError, match="expected a list of 6 numbers"):
        open_serial_backend("/dev/null", p)
