"""Firmware in the loop: the C reference firmware (``firmware/``) driven by the simulated plant.

:class:`FirmwareDevice` loads the firmware core, built for the host with the "host board"
(``firmware/port/host/hal_host.c``), through :mod:`ctypes`: the simulated plant supplies
the ADC readings (:class:`~pncli.emulator.device.DeviceCalibration` counts of
:meth:`SimulatedRig.measure`), the plant is integrated with the PWM duties the firmware
set (``hal_pwm_set`` / ``hal_vent``), and the host's bytes go to the firmware unchanged
(``pn_fw_rx_byte``): framing, CRC, codec, state machine, watchdog and ticks are all the C
code's.  :class:`~pncli.emulator.firmware_loop.FirmwareEmulator` serves it on a pty or TCP like :class:`~.runner.Emulator`
(same transports, clocks and fault plans): the fault injector sits between the host and
the firmware, on whole frames, both ways.

Each :class:`FirmwareDevice` loads a private copy of the library, so several can live in
one process (the firmware's state is static, as on a microcontroller).
"""

from __future__ import annotations

import ctypes
import os
import random
import shutil
import tempfile
import time

import numpy as np

from pncli.emulator.device import WATCHDOG_TICKS, DeviceCalibration
from pncli.emulator.firmware_build import build_host_library
from pncli.plant.params import RigParams
from pncli.plant.rig import SimulatedRig, warm_up
from pncli.protocol.messages import DUTY_FULL_SCALE, PROTOCOL_VERSION, SCHEMA_HASH, DeviceState

__all__ = ["FirmwareDevice", "FwConfig", "FwInfo"]


class FwConfig(ctypes.Structure):
    """Mirror of ``pn_fw_config_t`` (firmware/core/pn_fw.h)."""

    _fields_ = [("period_us", ctypes.c_uint32), ("schema_hash", ctypes.c_uint32),
                ("force_full_scale", ctypes.c_int32), ("force_zero", ctypes.c_int32),
                ("pot_lsb_m", ctypes.c_float), ("pressure_lsb_Pa", ctypes.c_float), ("force_lsb_N", ctypes.c_float),
                ("version", ctypes.c_uint16), ("watchdog_ticks", ctypes.c_uint16),
                ("pot_full_scale", ctypes.c_uint16), ("pressure_full_scale", ctypes.c_uint16),
                ("pot_zero", ctypes.c_uint16), ("pressure_zero", ctypes.c_uint16),
                ("lockstep", ctypes.c_uint8), ("reserved", ctypes.c_uint8 * 3)]


_INFO_FIELDS = ("k", "started", "state", "latched", "handshake_ok", "applied_seq", "has_pending", "pending_seq",
                "tick_due", "next_due_us", "boot_id", "commands_ok", "commands_rejected", "commands_ignored",
                "rx_corrupt", "rx_overflow", "watchdog_trips", "ticks", "samples_resent", "host_disconnects",
                "overruns", "max_late_us")


class FwInfo(ctypes.Structure):
    """Mirror of ``pn_fw_info_t``."""

    _fields_ = [(n, ctypes.c_uint32) for n in _INFO_FIELDS]


#: Device counters summed over reboots (the C counters restart at each boot, as on a board).
_SUMMED = ("commands_ok", "commands_rejected", "commands_ignored", "rx_corrupt", "watchdog_trips", "ticks",
           "samples_resent", "host_disconnects", "overruns")


def _load_private(lib_path) -> ctypes.CDLL:
    """dlopen a private copy of the library (its static state is this device's alone)."""
    d = tempfile.mkdtemp(prefix="pnfw-")
    try:
        p = os.path.join(d, "libpnfw.so")
        shutil.copyfile(lib_path, p)
        lib = ctypes.CDLL(p)
    finally:
        shutil.rmtree(d, ignore_errors=True)   # the mapping stays valid once loaded
    u32, u16p, u8p = ctypes.c_uint32, ctypes.POINTER(ctypes.c_uint16), ctypes.POINTER(ctypes.c_uint8)
    sig = {"pn_fw_init": ([ctypes.POINTER(FwConfig), u32], None), "pn_fw_process_rx": ([], None),
           "pn_fw_tick_due": ([], ctypes.c_int), "pn_fw_run_tick": ([], None),
           "pn_fw_host_disconnected": ([], None), "pn_fw_get_info": ([ctypes.POINTER(FwInfo)], None),
           "host_set_adc": ([u16p, u16p, ctypes.c_int32], None), "host_set_time_us": ([u32], None),
           "host_get_pwm": ([u16p], None), "host_take_tx": ([u8p, u32], u32), "host_rx": ([u8p, u32], None),
           "host_info_size": ([], u32), "host_config_size": ([], u32),
           "host_get_counts": ([ctypes.POINTER(ctypes.c_uint32)], None)}
    for name, (args, res) in sig.items():
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, res
    if lib.host_info_size() != ctypes.sizeof(FwInfo) or lib.host_config_size() != ctypes.sizeof(FwConfig):
        raise RuntimeError("pn_fw_info_t / pn_fw_config_t and their ctypes mirrors differ")  # pragma: no cover
    return lib


class FirmwareDevice:
    """The C firmware with the simulated plant as its board.

    The attributes mirror :class:`~pncli.emulator.device.DeviceModel` where the runner
    and tests read them (``state``, ``latched``, ``k``, ``active``, ``counters``, ``adc``,
    ``plant``, ``period_us``, ``lockstep``, ``boot_id``).

    Parameters
    ----------
    rig : RigParams
    seed : int
        Plant seed (as for :class:`~pncli.backends.sim.SimBackend`).
    initial : {"vented", "home"}
    lockstep : bool
        Build the firmware's configuration with ``lockstep = 1`` (docs/protocol.md 7.4).
    protocol_version, schema_hash : int, optional
        What the firmware announces (fault injection: another value).
    boot_seed : int
        Seed of the boot ids (the board's random number at power-on).
    library : path, optional
        A built ``libpnfw.so`` (default: :func:`build_host_library`).
    """

    def __init__(self, rig: RigParams, seed: int = 0, initial: str = "vented", *, lockstep: bool = False,
                 watchdog_ticks: int = WATCHDOG_TICKS, protocol_version: int | None = None,
                 schema_hash: int | None = None, boot_seed: int = 0, library=None,
                 calibration: DeviceCalibration | None = None):
        self.library_path = str(library or build_host_library())
        self.lib = _load_private(self.library_path)
        self.rig = rig
        warm_up(rig)
        self.plant = SimulatedRig(rig, seed=seed, initial=initial)
        self.period_us = int(round(self.plant.period_s * 1e6))
        self.adc = calibration or DeviceCalibration.from_rig(rig)
        self.lockstep = bool(lockstep)
        a = self.adc
        self.config = FwConfig(
            period_us=self.period_us, schema_hash=SCHEMA_HASH if schema_hash is None else int(schema_hash),
            force_full_scale=a.force_full_scale, force_zero=a.force_zero, pot_lsb_m=a.pot_lsb_m,
            pressure_lsb_Pa=a.pressure_lsb_Pa, force_lsb_N=a.force_lsb_N,
            version=PROTOCOL_VERSION if protocol_version is None else int(protocol_version),
            watchdog_ticks=int(watchdog_ticks), pot_full_scale=a.pot_full_scale,
            pressure_full_scale=a.pressure_full_scale, pot_zero=a.pot_zero, pressure_zero=a.pressure_zero,
            lockstep=1 if self.lockstep else 0)
        self._boot_rng = random.Random(boot_seed)
        self._base = dict.fromkeys(_SUMMED, 0)
        self.reboots = 0
        self._pwm = (ctypes.c_uint16 * 6)()
        self._pot = (ctypes.c_uint16 * 6)()
        self._pr = (ctypes.c_uint16 * 6)()
        self._txbuf = (ctypes.c_uint8 * 16384)()
        self._clock0 = time.perf_counter()
        self.set_clock()
        self.boot()

    # -- board ------------------------------------------------------------------------------------
    def clock_us(self, t: float | None = None) -> int:
        """The board's microsecond clock (``hal_micros``) at perf-counter time ``t`` (default now)."""
        t = time.perf_counter() if t is None else t
        return int((t - self._clock0) * 1e6) & 0xFFFFFFFF

    def set_clock(self, t: float | None = None) -> None:
        """Set ``hal_micros`` to :meth:`clock_us` of ``t``."""
        self.lib.host_set_time_us(self.clock_us(t))

    def rebase_clock(self, t_due: float) -> None:
        """Shift the board's clock so the tick due now falls at perf-counter time ``t_due``."""
        self._clock0 = t_due - self.info().next_due_us / 1e6
        self.set_clock()

    def boot(self) -> None:
        """Power-on: ``pn_fw_init`` with a new boot id (the plant keeps its state)."""
        self.lib.pn_fw_init(ctypes.byref(self.config), self._boot_rng.getrandbits(32))

    def reboot(self) -> None:
        """A reset of the microcontroller (fault injection): DISARMED, vented, seq back to 0."""
        i = self.info()
        for k in _SUMMED:
            self._base[k] += getattr(i, k)
        self.reboots += 1
        self.boot()

    def info(self) -> FwInfo:
        """A snapshot of the firmware (``pn_fw_get_info``; a new struct: tests read it from another thread)."""
        i = FwInfo()
        self.lib.pn_fw_get_info(ctypes.byref(i))
        return i

    def rx(self, data: bytes) -> None:
        """Bytes from the host, through the byte-received callback ``pn_fw_rx_byte``."""
        if data:
            buf = (ctypes.c_uint8 * len(data)).from_buffer_copy(data)
            self.lib.host_rx(buf, len(data))

    def process_rx(self) -> None:
        self.lib.pn_fw_process_rx()

    def tick_due(self) -> bool:
        return bool(self.lib.pn_fw_tick_due())

    def run_tick(self) -> None:
        """One tick of the firmware, its ADC reading the plant now."""
        rod, pr, f = self.plant.measure()
        pot, prc, fc, _ = self.adc.to_counts(rod, pr, f)
        self._pot[:] = pot
        self._pr[:] = prc
        self.lib.host_set_adc(self._pot, self._pr, int(fc))
        self.lib.pn_fw_run_tick()

    def advance(self) -> None:
        """Integrate the plant over one period with the duties the firmware drives now."""
        self.plant.step(self.active)

    def take_tx(self) -> bytes:
        """The bytes the firmware wrote (``hal_write``) since the last call."""
        out = bytearray()
        while True:
            n = self.lib.host_take_tx(self._txbuf, len(self._txbuf))
            if n == 0:
                return bytes(out)
            out += bytes(self._txbuf[:n])

    def host_disconnected(self) -> None:
        """The host closed the port (``pn_fw_host_disconnected``; acted on at the next poll)."""
        self.lib.pn_fw_host_disconnected()
        self.lib.pn_fw_process_rx()

    # -- DeviceModel-like view -------------------------------------------------------------------
    @property
    def active(self) -> np.ndarray:
        """Duties the valves are driven with (``hal_pwm_set``; zeros once vented), 0..1."""
        self.lib.host_get_pwm(self._pwm)
        return np.array(self._pwm[:], dtype=float) / DUTY_FULL_SCALE

    @property
    def state(self) -> DeviceState:
        return DeviceState(self.info().state)

    @property
    def latched(self) -> int:
        return int(self.info().latched)

    @property
    def k(self) -> int:
        i = self.info()
        return int(i.k) if i.started else -1

    @property
    def boot_id(self) -> int:
        return int(self.info().boot_id)

    @property
    def pending_seq(self) -> int | None:
        i = self.info()
        return int(i.pending_seq) if i.has_pending else None

    @property
    def counters(self) -> dict:
        i = self.info()
        out = {k: self._base[k] + getattr(i, k) for k in _SUMMED}
        out["reboots"] = self.reboots
        out["rx_overflow"] = int(i.rx_overflow)
        return out

    def hal_counts(self) -> dict:
        c = (ctypes.c_uint32 * 4)()
        self.lib.host_get_counts(c)
        return dict(zip(("adc_reads", "pwm_sets", "vents", "tx_frames_dropped"), c[:]))
