"""What one tick carries across the device interface: the sample a rig measures and the command it applies.

The controller (:mod:`pncli.control`) reads a :class:`SensorSample`; the backends
(:mod:`pncli.backends`) produce it and answer the controller's duties with an
:class:`AppliedCommand`.  Both import these types from here, one floor below both, so
neither imports the other (docs/architecture.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SensorSample", "AppliedCommand"]


@dataclass(frozen=True)
class SensorSample:
    """One tick of what a real rig measures (SI units).

    Attributes
    ----------
    seq : int
        Tick index ``k`` (device sample counter).
    t_s : float
        Device time of the sample, s.
    rod_m : (6,) ndarray
        Potentiometer readings, rod displacements of links a..f, m.
    pressure_Pa : (6,) ndarray
        Head-chamber pressures, gauge, Pa.
    force_N : float
        Evaluation force-sensor reading, N (positive = pushing).  Controllers and
        estimators must not read it; it is for identification and evaluation.
    faults : int
        Device fault flags (0 = none).
    applied_seq : int
        Sequence number of the last command the device applied (-1 = none yet).
    """

    seq: int
    t_s: float
    rod_m: np.ndarray
    pressure_Pa: np.ndarray
    force_N: float
    faults: int = 0
    applied_seq: int = -1


@dataclass(frozen=True)
class AppliedCommand:
    """What the backend actually applies for a command (after clipping and arming)."""

    seq: int
    duties: np.ndarray
    armed: bool = True
    note: str = ""
