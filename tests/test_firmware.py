"""The C reference firmware (firmware/): generated header, framing, state machine, and the
firmware in the loop against the serial host, with the fault injection in between.

The state-machine scenarios run against the Python device model and the C firmware alike
(``model`` fixture): the two implementations of docs/protocol.md must answer the same.
Every test that needs the C compiler skips with a clear message without one.
"""

from __future__ import annotations

import contextlib
import ctypes
import random

import numpy as np
import pytest

from emulator_process import EmulatorProcess, run_open_loop, serving
from pncli.backends.serial import SerialBackend
from pncli.backends.sim import SimBackend
from pncli.emulator import DeviceModel, Emulator, FaultEvent, FaultPlan
from pncli.emulator import firmware_build as fb
from pncli.experiments.registry import get_experiment
from pncli.experiments.runner import RunOptions, run_experiment
from pncli.plant.params import load_rig
from pncli.protocol.cobs import cobs_decode, cobs_encode, CobsError
from pncli.protocol.codec import StreamDecoder, encode
from pncli.protocol.crc import crc16_ccitt_false
from pncli.protocol.gen_c import HEADER_PATH, generate_header
from pncli.protocol.messages import (
    NO_SEQ, PROTOCOL_VERSION, SCHEMA_HASH, Arm, Command, DeviceState, Disarm, Fault, FaultFlag, Hello, HelloAck,
    HelloAckFlag, Sample, Status, StatusCode,
)
from pncli.recorder import open_record

RIG = load_rig()
T = 0.01

needs_cc = pytest.mark.skipif(fb.find_cc() is None,
                              reason="no C compiler (looked for $CC, cc, gcc): the firmware-in-the-loop tests "
                                     "build firmware/ with one; install gcc to run them")


@pytest.fixture(scope="session")
def fwlib(tmp_path_factory):
    """The firmware built for the host, once per session, in a temporary cache."""
    if fb.find_cc() is None:
        pytest.skip("no C compiler (looked for $CC, cc, gcc): cannot build firmware/ for the host")
    return fb.build_host_library(tmp_path_factory.mktemp("fwbuild"))


# -- one source of truth for the wire ----------------------------------------------------------------
def test_committed_firmware_header_is_generated_from_messages_py():
    committed = (fb.FIRMWARE_DIR.parent / HEADER_PATH).read_text()
    assert committed == generate_header(), \
        f"{HEADER_PATH} is stale: run `python -m pncli.protocol.gen_c`"
    assert f"#define PN_SCHEMA_HASH 0x{SCHEMA_HASH:08X}u" in committed


def test_header_generator_check_mode_detects_a_stale_header(tmp_path, monkeypatch):
    from pncli.protocol import gen_c
    (tmp_path / HEADER_PATH).parent.mkdir(parents=True)
    (tmp_path / HEADER_PATH).write_text(generate_header().replace("PN_SIZE_SAMPLE 44u", "PN_SIZE_SAMPLE 45u"))
    monkeypatch.setattr(gen_c, "_repo_root", lambda: tmp_path)
    assert gen_c.main(["--check"]) == 1
    assert gen_c.main([]) == 0 and gen_c.main(["--check"]) == 0


# -- framing: the C and Python implementations agree byte for byte -----------------------------------
@needs_cc
def test_c_crc_and_cobs_match_the_python_codec(fwlib):
    lib = ctypes.CDLL(str(fwlib))
    lib.pn_crc16.restype = ctypes.c_uint16
    lib.pn_crc16.argtypes = [ctypes.c_char_p, ctypes.c_size_t]
    lib.pn_cobs_encode.restype = ctypes.c_size_t
    lib.pn_cobs_decode.restype = ctypes.c_long
    assert lib.pn_crc16(b"123456789", 9) == 0x29B1
    rng = random.Random(5)
    out = ctypes.create_string_buffer(1024)
    for n in list(range(0, 20)) + [253, 254, 255, 256, 508, 600]:
        for _ in range(5):
            data = bytes(rng.choice([0, 0, 1, 0xFF, rng.randrange(256)]) for _ in range(n))
            assert lib.pn_crc16(data, n) == crc16_ccitt_false(data)
            m = lib.pn_cobs_encode(data, ctypes.c_size_t(n), out)
            assert out.raw[:m] == cobs_encode(data)
            enc = cobs_encode(data)
            k = lib.pn_cobs_decode(enc, ctypes.c_size_t(len(enc)), out)
            assert out.raw[:k] == data
    for bad in (b"\x05\x01", b"\x02\x00", b"\x00"):
        with pytest.raises(CobsError):
            cobs_decode(bad)
        assert lib.pn_cobs_decode(bad, ctypes.c_size_t(len(bad)), out) == -1


# -- the state machine: the Python model and the C firmware side by side ------------------------------
class FwModel:
    """The C firmware behind :class:`DeviceModel`'s calls (``receive``, ``tick``, ``advance``),
    every message going through the firmware's own framing as bytes."""

    def __init__(self, lib, **kw):
        from pncli.emulator.firmware import FirmwareDevice
        self.fw = FirmwareDevice(RIG, library=lib, **kw)
        self._dec = StreamDecoder(synced=True)

    def _out(self):
        return list(self._dec.feed(self.fw.take_tx()))

    def receive(self, msg):
        return self.receive_raw(encode(msg))

    def receive_raw(self, data: bytes):
        self.fw.rx(data)
        self.fw.process_rx()
        return self._out()

    def tick(self):
        self.fw.run_tick()
        return self._out()

    def advance(self):
        self.fw.advance()

    def __getattr__(self, name):
        return getattr(self.fw, name)


class PyModel(DeviceModel):
    """The Python model with the same ``receive_raw`` (bytes in, decoded replies out)."""

    def receive_raw(self, data: bytes):
        out = []
        for item in StreamDecoder(synced=True).feed(data):
            out += self.receive_error(item) if not hasattr(item, "TYPE") else self.receive(item)
        return out


@pytest.fixture(params=["python", "firmware"])
def model(request):
    """``model(**kw)`` -> a device: the Python model, or the C firmware (needs a C compiler)."""
    if request.param == "python":
        return lambda **kw: PyModel(RIG, seed=kw.pop("seed", 3), **kw)
    lib = request.getfixturevalue("fwlib")
    return lambda **kw: FwModel(lib, seed=kw.pop("seed", 3), **kw)


def _armed(model, **kw):
    d = model(**kw)
    d.receive(Hello(1, PROTOCOL_VERSION, SCHEMA_HASH))
    (st,) = d.receive(Arm(2))
    assert st.code == StatusCode.OK and d.state == DeviceState.ARMED
    return d


def _samples(msgs):
    return [m for m in msgs if isinstance(m, Sample)]


def test_boot_handshake_and_hello_ack(model):
    d = model(lockstep=True)
    assert d.state == DeviceState.DISARMED
    (s0,) = d.tick()                                    # lock-step: SAMPLE 0 at boot
    (st,) = d.receive(Arm(1))
    assert st == Status(1, 0x02, StatusCode.NO_HANDSHAKE, DeviceState.DISARMED, 0, 0)
    ack, again = d.receive(Hello(2, 1, SCHEMA_HASH ^ 1))
    assert again == s0 and isinstance(ack, HelloAck) and ack.schema_hash == SCHEMA_HASH and ack.seq == 2
    assert d.receive(Arm(3))[0].code == StatusCode.NO_HANDSHAKE
    ack, again = d.receive(Hello(4, 1, SCHEMA_HASH))
    assert again == s0                                  # lock-step: the current SAMPLE again
    assert ack.period_us == 10000 and ack.watchdog_ticks == 3 and ack.flags & HelloAckFlag.LOCKSTEP
    assert (ack.n_pot, ack.n_pressure, ack.n_force) == (6, 6, 1) and ack.boot_id == d.boot_id
    assert ack.pot_lsb_m == pytest.approx(RIG.sensors.pot_resolution_m, rel=1e-7) and ack.pot_zero == 256
    assert d.receive(Arm(5))[0].code == StatusCode.OK and d.state == DeviceState.ARMED


def test_commands_apply_from_the_next_tick_and_applied_seq(model):
    d = _armed(model)
    (s0,) = d.tick()
    assert s0.seq == 0 and s0.applied_seq == NO_SEQ and s0.t_us == 0
    d.receive(Command(0, (1000, 2000, 3000, 4000, 5000, 6000)))
    assert np.all(d.active == 0.0)
    d.advance()
    (s1,) = d.tick()
    assert s1.applied_seq == 0 and s1.state == DeviceState.ARMED and s1.t_us == 10000
    assert np.allclose(d.active, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert d.tick()[-1].applied_seq == 0                 # hold tick
    d.receive(Disarm(3))
    s = d.tick()[-1]
    assert s.state == DeviceState.DISARMED and s.applied_seq == NO_SEQ and np.all(d.active == 0)
    d.receive(Arm(4))
    s = d.tick()[-1]
    assert s.state == DeviceState.ARMED and s.applied_seq == NO_SEQ


@pytest.mark.parametrize("stop_after", [0, 1, 7])
def test_watchdog_trip_fault_then_safe_then_rearm(model, stop_after):
    d = _armed(model)
    d.tick()
    for _ in range(stop_after + 1):
        d.receive(Command(d.k, (5000,) * 6))
        d.advance()
        (s,) = d.tick()
    last_latch = d.k
    assert s.applied_seq == last_latch - 1
    for _ in range(2):
        d.advance()
        (s,) = d.tick()
        assert s.state == DeviceState.ARMED and np.all(d.active == 0.5)   # holds the last duties
    out = d.tick()                                      # the third consecutive miss
    assert d.k - last_latch == 3
    assert [type(m) for m in out] == [Fault, Sample]    # FAULT before the SAMPLE of that tick
    f, s = out
    assert f == Fault(seq=d.k, faults=FaultFlag.WATCHDOG, state=DeviceState.SAFE, cause=0)
    assert s.state == DeviceState.SAFE and s.faults & FaultFlag.WATCHDOG and s.applied_seq == NO_SEQ
    assert np.all(d.active == 0.0)
    d.receive(Command(d.k, (9000,) * 6))                # SAFE ignores commands
    (s,) = d.tick()
    assert s.state == DeviceState.SAFE and np.all(d.active == 0.0) and s.faults & FaultFlag.WATCHDOG
    (st,) = d.receive(Arm(10))
    assert st.code == StatusCode.BAD_STATE and st.faults & FaultFlag.WATCHDOG
    (st,) = d.receive(Disarm(11))
    assert st.code == StatusCode.OK and st.faults == 0 and d.state == DeviceState.DISARMED
    assert d.receive(Arm(12))[0].code == StatusCode.OK
    d.receive(Command(d.k, (2500,) * 6))
    (s,) = d.tick()
    assert s.state == DeviceState.ARMED and s.faults == 0 and np.allclose(d.active, 0.25)
    assert d.counters["watchdog_trips"] == 1


def test_arm_while_armed_does_not_reset_the_watchdog_and_hello_keeps_armed(model):
    d = _armed(model)
    d.tick()
    d.receive(Command(0, (0,) * 6))
    d.tick()
    ack = d.receive(Hello(9, PROTOCOL_VERSION, SCHEMA_HASH))[0]
    assert isinstance(ack, HelloAck) and ack.state == DeviceState.ARMED
    for _ in range(2):
        assert d.receive(Arm(3))[0].code == StatusCode.OK
        d.tick()
    out = d.tick()
    assert d.state == DeviceState.SAFE and out[-1].state == DeviceState.SAFE


def test_invalid_commands_are_rejected_and_flagged(model):
    d = model()
    d.tick()
    d.tick()
    d.receive(Hello(1, 1, SCHEMA_HASH))
    d.receive(Arm(2))
    d.receive(Command(5, (100,) * 6))          # from the future
    d.receive(Command(1, (10001,) * 6))        # duty above 1
    (s,) = d.tick()
    assert s.faults & FaultFlag.BAD_COMMAND and s.applied_seq == NO_SEQ
    assert d.counters["commands_rejected"] == 2
    d.receive(Command(2, (100,) * 6))
    d.receive(Command(1, (200,) * 6))          # older than the newest accepted
    (s,) = d.tick()
    assert s.applied_seq == 2 and s.faults & FaultFlag.BAD_COMMAND
    (s,) = d.tick()
    assert s.faults == 0
    dd = model()
    dd.tick()
    dd.receive(Command(0, (100,) * 6))          # disarmed: ignored silently
    (s,) = dd.tick()
    assert s.faults == 0 and dd.counters["commands_ignored"] == 1


def _raw_frame(payload: bytes) -> bytes:
    import struct
    return b"\x00" + cobs_encode(payload + struct.pack("<H", crc16_ccitt_false(payload))) + b"\x00"


def test_corrupt_frames_other_hellos_unknown_and_unexpected_types(model):
    d = model()
    d.tick()
    good = encode(Hello(1, PROTOCOL_VERSION, SCHEMA_HASH))
    bad = bytearray(good)
    bad[4] ^= 0x10
    assert d.receive_raw(bytes(bad)) == [] and d.counters["rx_corrupt"] == 1     # bad CRC: dropped, counted
    assert d.receive_raw(b"\x00" + b"\x07" * 300 + b"\x00") == []                # too long: one frame
    assert d.counters["rx_corrupt"] == 2
    (s,) = d.tick()
    assert s.faults & FaultFlag.RX_CORRUPT
    assert d.tick()[-1].faults == 0                                              # reported once
    longer = bytes([0x01]) + (5).to_bytes(4, "little") + (2).to_bytes(2, "little") \
        + (0x12345678).to_bytes(4, "little") + b"\x07"
    (ack,) = d.receive_raw(_raw_frame(longer))       # another version's HELLO: answered, no ARM
    assert isinstance(ack, HelloAck) and ack.seq == 5 and d.counters["rx_corrupt"] == 2
    assert d.receive(Arm(6))[0].code == StatusCode.NO_HANDSHAKE
    assert d.receive_raw(_raw_frame(bytes([0x42]) + (6).to_bytes(4, "little"))) == []
    assert d.counters["rx_corrupt"] == 3                                         # unknown type: dropped
    (st,) = d.receive(Status(7, 0, 0, 0, 0, 0))
    assert st.code == StatusCode.UNEXPECTED and st.request_type == 0x83 and st.rx_corrupt == 3


def test_reboot_resets_the_firmware_not_the_plant(model):
    d = _armed(model)
    for _ in range(5):
        d.tick()
        d.advance()
    t_plant, boot = d.plant.t_s, d.boot_id
    d.reboot()
    (s,) = d.tick()
    assert s.seq == 0 and s.state == DeviceState.DISARMED and s.applied_seq == NO_SEQ
    assert d.boot_id != boot and d.plant.t_s == t_plant
    assert d.receive(Arm(1))[0].code == StatusCode.NO_HANDSHAKE
    assert d.counters["reboots"] == 1


def test_host_gone_disarms_and_forgets_the_handshake(model):
    d = _armed(model)
    d.tick()
    d.receive(Command(0, (5000,) * 6))
    d.tick()
    assert np.all(d.active == 0.5)
    d.host_disconnected()
    assert d.state == DeviceState.DISARMED and np.all(d.active == 0)
    assert d.receive(Arm(3))[0].code == StatusCode.NO_HANDSHAKE


@needs_cc
def test_firmware_discards_bytes_before_the_first_delimiter(fwlib):
    d = FwModel(fwlib)
    d.tick()
    (ack,) = d.receive_raw(b"\x05\x06\x07" + encode(Hello(3, PROTOCOL_VERSION, SCHEMA_HASH)))
    assert isinstance(ack, HelloAck) and ack.seq == 3 and d.counters["rx_corrupt"] == 0
    d.host_disconnected()                               # a new host: wait for a delimiter again
    (ack,) = d.receive_raw(b"\x02\x01" + encode(Hello(4, PROTOCOL_VERSION, SCHEMA_HASH)))
    assert ack.seq == 4 and d.counters["rx_corrupt"] == 0


class _FakeTransport:
    url, closed, hangup_pending = "fake", False, False

    def __init__(self):
        self.inbox, self.out = b"", bytearray()

    def read(self):
        b, self.inbox = self.inbox, b""
        return b

    def take_hangup(self):
        return False

    def write(self, data):
        self.out += data
        return len(data)


def test_firmware_in_the_loop_passes_a_long_run_without_delimiter_on_as_one_bad_frame(fwlib):
    from pncli.emulator.firmware import FirmwareDevice
    from pncli.emulator.firmware_loop import FirmwareEmulator
    tr = _FakeTransport()
    emu = FirmwareEmulator(FirmwareDevice(RIG, lockstep=True, library=fwlib), tr, mode="lockstep")
    emu._tick_if_due(0.0)
    for chunk in (encode(Hello(2, 1, SCHEMA_HASH)) + b"\x07" * 300, b"\x07" * 300,
                  b"\x07" * 100 + encode(Hello(3, 1, SCHEMA_HASH))):
        tr.inbox = chunk
        emu._pump(0.0)
    msgs = list(StreamDecoder().feed(bytes(tr.out)))
    assert [type(m) for m in msgs] == [Sample, HelloAck, Sample, HelloAck, Sample]
    assert [m.seq for m in msgs] == [0, 2, 0, 3, 0]
    assert emu.device.counters["rx_corrupt"] == 1          # the 700-byte run: one rejected frame


@needs_cc
def test_firmware_realtime_clock_runs_every_late_tick_and_flags_overrun(fwlib):
    d = FwModel(fwlib)
    fw = d.fw
    t0 = fw.info().next_due_us
    lib = fw.lib
    lib.host_set_time_us(t0)
    assert fw.tick_due()
    d.tick()
    lib.host_set_time_us(t0 + 9999)
    assert not fw.tick_due()
    lib.host_set_time_us(t0 + 10000 + 25000)          # 2.5 periods late: ticks 1, 2, 3 are due
    ks = []
    while fw.tick_due():
        ks += [s.seq for s in _samples(d.tick())]
    assert ks == [1, 2, 3]                            # none skipped
    lib.host_set_time_us(t0 + 40000)
    (s,) = d.tick()
    info = fw.info()
    assert info.overruns == 2 and s.faults == 0 and s.t_us == 4 * 10000


# -- firmware in the loop: the serial host against the C firmware ------------------------------------
@contextlib.contextmanager
def fw_emulator(lib, mode="lockstep", plan=None, seed=7, tcp=False):
    from pncli.emulator.firmware import FirmwareDevice
    from pncli.emulator.firmware_loop import FirmwareEmulator
    dev = FirmwareDevice(RIG, seed=seed, lockstep=(mode == "lockstep"), library=lib,
                         protocol_version=plan.protocol_version if plan else None,
                         schema_hash=plan.schema_hash if plan else None)
    with serving(FirmwareEmulator, dev, mode, plan, tcp) as emu:
        yield emu


def _events(summary):
    return list(open_record(summary["record"]).table("/events")["text"])


def _armed_and_applied(summary) -> bool:
    rd = open_record(summary["record"])
    armed = rd.array("/command", "armed")[:, 0].astype(bool)
    seq = rd.array("/sensors", "seq")[:, 0]
    applied = rd.array("/sensors", "applied_seq")[:, 0]
    return bool(armed.all() and (applied[1:] == seq[1:] - 1).all())


def test_firmware_in_the_loop_reproduces_sim_backend_bit_for_bit(fwlib):
    duties = np.random.default_rng(123).integers(0, 10001, (150, 6)) / 10000
    with fw_emulator(fwlib, seed=21, tcp=True) as emu:
        b = SerialBackend(emu.transport.url, calibration=emu.device.adc.host_calibration())
        sim = SimBackend(RIG, seed=21)
        with b, sim:
            assert b.lockstep
            for k in range(150):
                o, s = b.get_observation(), sim.get_observation()
                assert o.seq == s.seq == k and o.t_s == s.t_s and o.applied_seq == s.applied_seq
                np.testing.assert_array_equal(o.rod_m, s.rod_m)
                np.testing.assert_array_equal(o.pressure_Pa, s.pressure_Pa)
                assert o.force_N == s.force_N
                a = b.send_action(duties[k])
                sim.send_action(duties[k])
                assert a.armed == (k > 0)
            t = b.timing()
        assert t["frames_lost"] == 0 and t["frames_corrupt"] == 0 and t["deadline_misses"] == 0
        assert emu.device.state == DeviceState.DISARMED and np.all(emu.device.active == 0.0)
        assert emu.device.counters["commands_ok"] == 150


def test_step_response_over_serial_against_the_firmware_equals_the_python_emulator(tmp_path, fwlib):
    """The Must-show run, shortened to two axes: the same checks pass, with the same numbers."""
    out = {}
    for kind in ("python", "firmware"):
        if kind == "python":
            cls, dev = Emulator, DeviceModel(RIG, seed=0, lockstep=True)
        else:
            from pncli.emulator.firmware import FirmwareDevice
            from pncli.emulator.firmware_loop import FirmwareEmulator
            cls, dev = FirmwareEmulator, FirmwareDevice(RIG, seed=0, lockstep=True, library=fwlib)
        with serving(cls, dev) as emu:
            out[kind] = run_experiment(get_experiment("step-response"),
                                       RunOptions("step-response", overrides={"axes": ["z", "roll"]},
                                                  backend="serial", port=emu.transport.url,
                                                  out=tmp_path / kind, progress=False))
    py, fw = out["python"], out["firmware"]
    assert fw["status"] == "completed" and fw["exit_code"] == 0, fw["reason"]
    assert [(c["name"], c["passed"]) for c in fw["checks"]] == [(c["name"], c["passed"]) for c in py["checks"]]
    assert all(c["passed"] for c in fw["checks"])
    assert fw["metrics"]["z"] == py["metrics"]["z"] and fw["metrics"]["roll"] == py["metrics"]["roll"]
    a, b = open_record(tmp_path / "firmware" / "record.mcap"), open_record(tmp_path / "python" / "record.mcap")
    for f in ("rod_m", "pressure_Pa", "force_N", "applied_seq"):     # the same sensor stream
        np.testing.assert_array_equal(a.array("/sensors", f), b.array("/sensors", f))


@pytest.mark.parametrize("drop", [{"ARM": 1}, {"ARM": 3}, {"STATUS": 1}])
def test_lost_arm_or_status_with_the_firmware_is_retried_and_armed(tmp_path, fwlib, drop):
    with fw_emulator(fwlib, plan=FaultPlan(drop_first=drop)) as emu:
        s = run_open_loop(emu, tmp_path)
        assert emu.injector.counts() == {f"drop_{k.lower()}": v for k, v in drop.items()}
        assert emu.device.state == DeviceState.DISARMED
    assert s["status"] == "completed" and s["exit_code"] == 0
    assert s["link"]["armed"] and s["link"]["not_applied"] == 0
    assert _armed_and_applied(s)
    ev = _events(s)
    assert ("ARM" not in drop) or any("ARM sent again" in e for e in ev)


def test_reboot_of_the_firmware_mid_run_aborts_with_exit_3(tmp_path, fwlib):
    with fw_emulator(fwlib, plan=FaultPlan(events=(FaultEvent(40, "reboot"),))) as emu:
        s = run_open_loop(emu, tmp_path)
        assert emu.device.counters["reboots"] == 1
        assert emu.device.state == DeviceState.DISARMED
    assert s["status"] == "aborted" and s["exit_code"] == 3 and "rebooted" in s["reason"]
    assert s["timing"]["disarmed_on_exit"] is True
    assert not open_record(s["record"]).truncated


@pytest.mark.parametrize("plan", [{"seed": 3, "rates": {"drop_frame": 0.02}}, {"seed": 3, "rates": {"flip": 0.02}},
                                  {"seed": 3, "rx_rates": {"drop_command": 0.02}}])
def test_lockstep_retransmission_recovers_lost_frames_with_the_firmware(tmp_path, fwlib, plan):
    with fw_emulator(fwlib, plan=FaultPlan.from_dict(plan)) as emu:
        s = run_open_loop(emu, tmp_path, duration_s=2.0)
        log = list(emu.injector.log)
        resent = emu.device.counters["samples_resent"]
    assert s["status"] == "completed", s["reason"]
    link = s["link"]
    # the faults that hit the run's exchanges (one may land on the closing DISARM, after the last tick)
    lost = sum(1 for r in log if r.tick < link["ticks"])
    assert lost >= 2
    assert link["retransmissions"] >= lost and link["frames_lost"] == 0 and link["not_applied"] == 0
    assert "drop_command" not in plan or resent >= 1     # the firmware sent SAMPLE k again (section 7.4)
    assert _armed_and_applied(s)


@pytest.mark.parametrize("tcp", [False, True])
def test_firmware_disarms_when_the_host_leaves_without_disarm(fwlib, tcp):
    with fw_emulator(fwlib, tcp=tcp) as emu:
        b = SerialBackend(emu.transport.url)
        b.connect()
        b.arm()
        assert emu.device.state == DeviceState.ARMED
        b._close_port()
        import time
        t0 = time.time()
        while emu.device.state != DeviceState.DISARMED and time.time() - t0 < 2:
            time.sleep(0.01)
        assert emu.device.state == DeviceState.DISARMED and np.all(emu.device.active == 0)
        assert emu.device.counters["host_disconnects"] == 1
        with SerialBackend(emu.transport.url) as b2:
            b2.arm()
            assert b2.armed


@pytest.mark.parametrize("device, match", [({"schema_hash": 0xDEADBEEF}, "schema hash 0xdeadbeef"),
                                           ({"protocol_version": 9}, "protocol version 9")])
def test_firmware_of_another_schema_or_version_is_refused(fwlib, device, match):
    from pncli.errors import PncliError
    with fw_emulator(fwlib, plan=FaultPlan(**device)) as emu:
        with pytest.raises(PncliError, match=match) as e:
            SerialBackend(emu.transport.url).connect()
        assert "\n" not in str(e.value)
        assert emu.device.state == DeviceState.DISARMED


def test_closed_port_of_the_firmware_is_link_lost(fwlib):
    from pncli.backends.base import LinkLost
    with fw_emulator(fwlib, plan=FaultPlan(events=(FaultEvent(10, "close"),))) as emu:
        b = SerialBackend(emu.transport.url)
        b.connect()
        with pytest.raises(LinkLost, match=r"closed|no valid sample"):
            for _ in range(30):
                b.get_observation()
                b.send_action(np.full(6, 0.3))
        b.disconnect()


def test_calibrate_sensors_against_the_firmware(tmp_path, fwlib):
    """Step 1 of verifying a port (docs/firmware.md): zero the sensors without arming."""
    from click.testing import CliRunner
    from pncli.backends.serial import load_calibration
    from pncli.app.cli_serial import calibrate_sensors
    out = tmp_path / "cal.toml"
    with fw_emulator(fwlib, seed=5) as emu:
        r = CliRunner().invoke(calibrate_sensors, ["--port", emu.transport.url, "--out", str(out),
                                                   "--samples", "100"])
        assert r.exit_code == 0, r.output + repr(r.exception)
        assert emu.device.state == DeviceState.DISARMED and emu.device.counters["commands_ok"] == 0
        assert emu.device.counters["commands_ignored"] >= 100     # zeros answered, never armed
        cal = load_calibration(out)
        sens, truth = emu.device.plant.sensors, emu.device.plant.truth()
        np.testing.assert_allclose(cal.pot_offset, 256 + (truth["rod_m"] + sens.rod_offset_m)
                                   / RIG.sensors.pot_resolution_m, atol=1.0)
        # the gains announced in HELLO_ACK are f32 on the wire
        assert np.allclose(cal.pot_gain, RIG.sensors.pot_resolution_m, rtol=1e-6)


@needs_cc
def test_watchdog_trip_in_real_time_with_the_firmware_is_an_event_and_rearmed(tmp_path, monkeypatch, fwlib):
    import pncli.backends.serial.host as host
    monkeypatch.setattr(host.SerialBackend.__init__, "__kwdefaults__",
                        dict(host.SerialBackend.__init__.__kwdefaults__, max_rearms=20))
    monkeypatch.setenv("PNCLI_FIRMWARE_CACHE", str(fwlib.parent.parent))
    emu = EmulatorProcess(tmp_path, firmware=True,
                          plan={"events": [{"tick": 150, "kind": "drop_commands", "ticks": 5}]})
    try:
        s = run_open_loop(emu, tmp_path, duration_s=3.0)
    finally:
        st = emu.stop()
    assert st["firmware"].endswith("libpnfw.so")
    assert st["faults_injected"] == {"drop_commands": 1} and st["commands_muted"] >= 3
    assert st["device_watchdog_trips"] >= 1 and st["device_state"] == "DISARMED"
    assert s["status"] == "completed", s["reason"]
    seen = s["link"]["watchdog_trips"]
    assert 1 <= seen <= st["device_watchdog_trips"] and s["link"]["rearms"] == seen
    checks = {c["name"]: c for c in s["checks"]}
    assert not checks["link.rearms"]["passed"]           # the rig was vented meanwhile: the run fails
    ev = _events(s)
    assert sum("device left ARMED" in e and "SAFE" in e for e in ev) == seen
    assert sum(e.startswith("re-arming after SAFE") for e in ev) == seen


# -- no compiler, cross compiler ------------------------------------------------------------------------
def test_no_c_compiler_is_one_line_error(monkeypatch, tmp_path, capsys):
    from pncli.emulator.__main__ import main
    monkeypatch.setattr(fb, "find_cc", lambda: None)
    monkeypatch.setenv("PNCLI_FIRMWARE_CACHE", str(tmp_path / "empty"))
    assert main(["--firmware", "--mode", "lockstep"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: no C compiler found")


@pytest.mark.skipif(fb.shutil.which("arm-none-eabi-gcc") is None,
                    reason="arm-none-eabi-gcc not installed (Debian: apt-get install gcc-arm-none-eabi): "
                           "the Cortex-M4 cross-compile check is skipped")
def test_core_cross_compiles_for_cortex_m4_without_warnings(tmp_path):
    r = fb.cross_compile(tmp_path)
    print(r["size_output"])
    assert r["warnings"] == ""
    assert "-Werror" in fb.CROSS_FLAGS and "-mcpu=cortex-m4" in fb.CROSS_FLAGS and "-Os" in fb.CROSS_FLAGS
    # a small core: far inside the smallest Cortex-M4 parts (64 KiB flash, 16 KiB RAM)
    assert 0 < r["flash_bytes"] < 8 * 1024 and 0 < r["ram_bytes"] < 4 * 1024
    im = r["image"]                  # the template port links into a whole image as well
    print(im["size_output"])
    assert r["flash_bytes"] < im["flash_bytes"] < 16 * 1024 and r["ram_bytes"] <= im["ram_bytes"] < 8 * 1024


@needs_cc
def test_tick_bench_builds_and_drives_the_firmware():
    r = fb.measure_tick_time(2000)
    assert r["ticks"] == 2000 and 0 < r["mean_us"] <= r["max_us"] and 0 < r["heavy_median_us"] <= r["max_us"]
