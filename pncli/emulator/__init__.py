"""Rig emulator: the firmware's logic around the simulated plant, served on a pty or TCP.

:mod:`.device` (state machine, watchdog, ADC; no I/O), :mod:`.transport` (pty, TCP),
:mod:`.faults` (seeded fault plans and their log), :mod:`.runner` (real-time and
lock-step clocks).  ``python -m pncli.emulator --help`` runs the ``emulate`` command.
"""

from pncli.emulator.device import WATCHDOG_TICKS, DeviceCalibration, DeviceModel
from pncli.emulator.faults import FaultEvent, FaultInjector, FaultPlan, FaultRecord, load_fault_plan
from pncli.emulator.runner import MODES, Emulator
from pncli.emulator.transport import PtyTransport, TcpTransport, Transport, TransportClosed, parse_host_port

__all__ = ["DeviceModel", "DeviceCalibration", "WATCHDOG_TICKS", "FaultPlan", "FaultEvent", "FaultInjector",
           "FaultRecord", "load_fault_plan", "Emulator", "MODES", "Transport", "PtyTransport", "TcpTransport",
           "TransportClosed", "parse_host_port"]
