"""Serial hardware backend: wire protocol (docs/protocol.md), codec, host loop, calibration.

Modules: :mod:`.crc`, :mod:`.cobs` (framing primitives), :mod:`.messages` (layouts,
schema hash), :mod:`.codec` (frames and the stream decoder), :mod:`.port` (opening the
port), :mod:`.calibration` and :mod:`.calibrate` (counts -> SI), :mod:`.stats`,
:mod:`.host` (:class:`SerialBackend`), :mod:`.cli` (click commands).
"""

from pncli.backends.serial.calibration import Calibration, load_calibration, save_calibration
from pncli.backends.serial.host import SerialBackend, open_serial_backend

__all__ = ["SerialBackend", "open_serial_backend", "Calibration", "load_calibration", "save_calibration"]
