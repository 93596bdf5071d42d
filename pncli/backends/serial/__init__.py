"""Serial hardware backend: the host end of the wire protocol (docs/protocol.md).

The protocol itself (layouts, codec, framing, the sensor calibration) is
:mod:`pncli.protocol`, shared with the emulator.  Modules: :mod:`.port` (opening the
port), :mod:`.calibrate` (zeroing the sensors, counts -> SI), :mod:`.ledger` (the fate of
each command), :mod:`.host` (:class:`SerialBackend`).  The click commands are in
:mod:`pncli.app`.
"""

from pncli.backends.serial.host import SerialBackend, open_serial_backend
from pncli.protocol.calibration import Calibration, load_calibration, save_calibration

__all__ = ["SerialBackend", "open_serial_backend", "Calibration", "load_calibration", "save_calibration"]
