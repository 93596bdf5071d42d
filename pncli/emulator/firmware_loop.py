"""The firmware in the loop served on a pty or TCP: :class:`FirmwareEmulator`.

:class:`~pncli.emulator.firmware.FirmwareDevice` (the C firmware core through
:mod:`ctypes`, driven by the simulated plant) behind the same transports, clocks and fault
plans as :class:`~pncli.emulator.runner.Emulator`: the fault injector sits between the
host and the firmware, on whole frames, both ways.
"""

from __future__ import annotations

import time

from pncli.emulator.faults import FaultInjector, FaultPlan
from pncli.emulator.firmware import FirmwareDevice
from pncli.emulator.runner import Emulator
from pncli.emulator.transport import Transport, TransportClosed
from pncli.protocol.codec import MAX_FRAME_BYTES, DecodeError, decode_frame, encode
from pncli.protocol.messages import Arm, Command, DeviceState, Sample, Status, StatusCode

__all__ = ["FirmwareEmulator"]


class FirmwareEmulator(Emulator):
    """:class:`~pncli.emulator.runner.Emulator` with the C firmware as the device.

    The transport, the fault plan, :meth:`start` / :meth:`stop` / :meth:`stats` are the
    Python emulator's; what differs is that the firmware decides: it decodes the host's
    bytes, and in real time it decides when a tick is due from its own clock
    (``hal_micros``, the host's monotonic clock here).  The fault injector works on whole
    frames between host and firmware: host -> device frames are classified with the
    host's codec and dropped (``[drop_first]``, ``drop_command``, ``drop_commands``) or
    passed on byte for byte; device -> host frames are dropped, stalled or mangled as the
    Python emulator's SAMPLEs are.  ``refuse_arm`` answers ARM in the firmware's place
    (a firmware that refuses; the ARM never reaches it).
    """

    def __init__(self, device: FirmwareDevice, transport: Transport, mode: str = "realtime",
                 faults: FaultPlan | FaultInjector | None = None, record: bool = False, log=None):
        super().__init__(device, transport, mode=mode, faults=faults, record=record, log=log)
        self._rx_carry = bytearray()
        self._rx_raw = False        # a run without delimiter is being passed on raw (the firmware rejects it)
        self._plant_due = False     # the plant still has to be integrated over the current period

    # -- clocks ----------------------------------------------------------------------------------
    def _run_lockstep(self) -> None:
        tr = self.transport
        self._tick_if_due(time.perf_counter())
        while not self._stop.is_set():
            if tr.wait_readable(0.05) or tr.hangup_pending:
                self._pump(time.perf_counter())

    def _run_realtime(self) -> None:
        self._warm_up()
        dev: FirmwareDevice = self.device
        T = dev.plant.period_s
        tr = self.transport
        # the board's clock starts now: tick 0 (due since pn_fw_init) runs one period from here
        dev.rebase_clock(time.perf_counter() + T)
        t_tick = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            dev.set_clock(now)
            if dev.tick_due():
                self._pump(now)          # bytes that arrived up to the tick
                now = time.perf_counter()
                dev.set_clock(now)
                if not self._tick_if_due(now):
                    return
                t_tick = now
                continue
            i = dev.info()
            wait = ((i.next_due_us - dev.clock_us(now)) & 0xFFFFFFFF) / 1e6
            wait = min(wait, T)
            if self._plant_due:
                t_adv = t_tick + T - self.advance_margin_s
                answered = i.has_pending and i.pending_seq == i.k
                if now >= t_adv or (answered and now >= self._t_answer + self.advance_delay_s):
                    dev.advance()
                    self._plant_due = False
                    continue
                wait = min(wait, max(0.0, t_adv - now))
                if answered:
                    wait = min(wait, max(0.0, self._t_answer + self.advance_delay_s - now))
            if tr.wait_readable(min(wait, 0.05)) or tr.hangup_pending:
                self._pump(time.perf_counter())

    # -- one tick -------------------------------------------------------------------------------
    def _tick_if_due(self, t: float) -> bool:
        """Run every tick the firmware says is due (events first); False if the port closed."""
        dev: FirmwareDevice = self.device
        while dev.tick_due():
            if self._plant_due:          # the period that ends now, with the duties driven in it
                dev.advance()
                self._plant_due = False
            if not self._tick(t):
                return False
            self._plant_due = True
            dev.process_rx()
            self._flush(from_tick=False)
        return True

    def _tick(self, t_deadline: float) -> bool:
        self.tick_index += 1
        g = self.tick_index
        dev: FirmwareDevice = self.device
        open_, forced = self._tick_events(g)
        if not open_:
            return False
        i = dev.info()
        if i.state == DeviceState.ARMED and i.started and i.k in self._sent_at \
                and not (i.has_pending and i.pending_seq == i.k):
            self.counters["commands_missing"] += 1
        if self.mode == "realtime":
            dev.set_clock()
            late_us = (dev.clock_us() - i.next_due_us) & 0xFFFFFFFF
            late = late_us / 1e6 if late_us < 0x80000000 else 0.0
            self.tick_lateness.add(late)
            if late > self.late_threshold_s:
                self.counters["late_ticks"] += 1
            if late > dev.plant.period_s:
                self.counters["overrun_ticks"] += 1
        dev.run_tick()
        self._flush(from_tick=True, g=g, forced=forced)
        return True

    def _flush(self, from_tick: bool, g: int | None = None, forced: str | None = None) -> None:
        """Send what the firmware wrote, through the fault injector (whole frames)."""
        g = self.tick_index if g is None else g
        data = self.device.take_tx()
        if not data:
            return
        inj = self.injector
        out = bytearray()
        for body in data.split(b"\x00"):
            if not body:
                continue
            frame = b"\x00" + body + b"\x00"
            msg = decode_frame(body)
            if isinstance(msg, Sample) and from_tick:
                if self.record:
                    self.sent.append(msg)
                if g < self._stall_until:
                    self.counters["samples_stalled"] += 1
                    continue
                frame = inj.mangle(frame, g, msg.seq, forced)
                self._sent_at[msg.seq] = time.perf_counter()
                if len(self._sent_at) > 64:
                    self._sent_at.pop(next(iter(self._sent_at)))
                self.counters["samples_written"] += 1
            else:
                if g < self._stall_until or inj.drop_first(msg, g):
                    continue
                if isinstance(msg, Sample):
                    self.counters["samples_resent"] += 1
            out += frame
        if out:
            self.transport.write(bytes(out))

    # -- host bytes ------------------------------------------------------------------------------
    def _pump(self, now: float) -> None:
        dev: FirmwareDevice = self.device
        data = self.transport.read()
        if self.transport.take_hangup():
            self._host_gone()
        if not data:
            return
        t_rx = time.perf_counter()
        inj = self.injector
        buf = self._rx_carry + data
        parts = bytes(buf).split(b"\x00")
        self._rx_carry = bytearray(parts[-1])
        for body in parts[:-1]:
            if self._rx_raw:                     # the end of that run, as it came
                self._rx_raw = False
                dev.rx(body + b"\x00")
                dev.process_rx()
                self._flush(from_tick=False)
                continue
            if not body:
                continue
            item = decode_frame(body)
            if isinstance(item, DecodeError):
                self.decoder.frames_corrupt += 1
            else:
                self.decoder.frames_ok += 1
                if inj.drop_first(item, self.tick_index):
                    continue
                if isinstance(item, Command) and not self._admit_command(item, t_rx):
                    continue
                if isinstance(item, Arm) and inj.plan.refuse_arm:
                    i = dev.info()
                    st = Status(seq=item.seq, request_type=int(item.TYPE), code=int(StatusCode[inj.plan.refuse_arm]),
                                state=int(i.state), faults=int(i.latched), rx_corrupt=int(i.rx_corrupt))
                    if self.tick_index >= self._stall_until and not inj.drop_first(st, self.tick_index):
                        self.transport.write(encode(st))
                    continue
            dev.rx(b"\x00" + body + b"\x00")
            dev.process_rx()
            self._flush(from_tick=False)
            if self.mode == "lockstep" and not self._tick_if_due(t_rx):
                raise TransportClosed(self.transport.url)
        if len(self._rx_carry) > 2 * MAX_FRAME_BYTES:   # no delimiter: the firmware sees the run (too_long)
            dev.rx(bytes(self._rx_carry))
            self._rx_carry.clear()
            self._rx_raw = True

    def _host_gone(self) -> None:
        dev: FirmwareDevice = self.device
        was = dev.state.name
        self._rx_carry.clear()
        self._rx_raw = False
        dev.host_disconnected()
        self.counters["host_disconnects"] += 1
        if self.log is not None:
            self.log(f"host disconnected at tick {dev.k}: firmware {was} -> {dev.state.name} (vented)")

    def stats(self) -> dict:
        out = super().stats()
        out["firmware"] = self.device.library_path
        out.update({f"hal_{k}": v for k, v in self.device.hal_counts().items()})
        return out
