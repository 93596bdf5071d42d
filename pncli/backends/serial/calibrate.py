"""The sensor-calibration procedure (``pncli calibrate-sensors``).

With the rig vented at rest (every coil off; rods on their retracted stops, 0 m;
chambers at atmosphere, 0 Pa gauge; nothing touching the force sensor, 0 N), record N
samples with the device DISARMED and take the mean count of every channel as its
offset.  Gains are kept from the base calibration (the device's nominal one, or a
file).  The rig must not move: a channel whose counts spread more than the limits
below refuses the calibration.
"""

from __future__ import annotations

import numpy as np

from pncli.backends.base import SAFE_DUTIES
from pncli.errors import PncliError
from pncli.protocol.calibration import Calibration
from pncli.protocol.messages import DeviceState, FaultFlag

__all__ = ["collect_rest_counts", "offsets_from_rest", "MAX_POT_SPREAD", "MAX_PRESSURE_SPREAD",
           "MAX_FORCE_SPREAD"]

#: Largest peak-to-peak spread (counts) accepted on a pot / pressure / force channel at rest.
MAX_POT_SPREAD = 16
MAX_PRESSURE_SPREAD = 64
MAX_FORCE_SPREAD = 64

_LINKS = "abcdef"


def collect_rest_counts(backend, n: int) -> np.ndarray:
    """``n`` raw samples from a connected, *disarmed* serial backend as an ``(n, 13)`` array.

    Columns: 6 pot counts, 6 pressure counts, force count.  Each sample is answered
    with :data:`~pncli.backends.base.SAFE_DUTIES` (ignored by a disarmed device; it
    clocks a lock-step emulator).
    """
    rows = np.empty((int(n), 13))
    before = getattr(backend, "connected_seq", None)
    i = 0
    while i < int(n):
        backend.get_observation()
        s = backend.last_raw
        if before is not None and s.seq <= before:
            # taken before the DISARM of connect() (a lock-step device resends its last SAMPLE
            # after HELLO): its state and readings are those of the previous session
            backend.send_action(SAFE_DUTIES)
            continue
        if s.state == DeviceState.ARMED:
            raise PncliError(f"{backend.port}: device is ARMED; calibration needs it vented (DISARMED)")
        if s.faults & FaultFlag.SATURATED:
            raise PncliError(f"{backend.port}: a sensor is saturated at its ADC limit; check the wiring")
        rows[i, 0:6] = s.pot
        rows[i, 6:12] = s.pressure
        rows[i, 12] = s.force
        i += 1
        backend.send_action(SAFE_DUTIES)
    return rows


def offsets_from_rest(counts: np.ndarray, base: Calibration, source: str) -> Calibration:
    """Offsets = mean counts at rest; refuse if a channel moved.

    Raises
    ------
    PncliError
        If a channel's peak-to-peak spread exceeds its limit (the rig is not at rest).
    """
    counts = np.asarray(counts, dtype=float)
    spread = counts.max(axis=0) - counts.min(axis=0)
    for i in range(6):
        if spread[i] > MAX_POT_SPREAD:
            raise PncliError(f"link {_LINKS[i]} moved by {spread[i]:.0f} counts during calibration "
                             f"(limit {MAX_POT_SPREAD}): vent the rig and let it rest")
        if spread[6 + i] > MAX_PRESSURE_SPREAD:
            raise PncliError(f"chamber {_LINKS[i]} pressure varied by {spread[6 + i]:.0f} counts "
                             f"(limit {MAX_PRESSURE_SPREAD}): vent the rig and let it rest")
    if spread[12] > MAX_FORCE_SPREAD:
        raise PncliError(f"force sensor varied by {spread[12]:.0f} counts (limit {MAX_FORCE_SPREAD}): "
                         "nothing may touch the shell during calibration")
    mean = counts.mean(axis=0)
    return base.with_offsets(mean[0:6], mean[6:12], mean[12], source=source)
