"""The device interface: what the controller sees of a rig, and nothing more.

Every 10 ms tick the backend delivers one :class:`~pncli.samples.SensorSample` (time, 6 rod
displacements, 6 chamber pressures, the force-sensor reading) and takes 6 PWM duty
ratios.  Time base (one rule for the whole project): sample ``k`` is taken at device
time ``t_k = k * period``; the command sent in answer to sample ``k`` is applied by the
device from tick ``k + 1`` (the device is the clock; see docs/protocol.md).  A simulated
backend honours the same rule, so sim and serial runs are the same experiment.

The simulator's ground truth is *not* part of this interface: a backend that has it
exposes it through :meth:`Backend.ground_truth` for the record and for evaluation only;
controllers and estimators never call it.
"""

from __future__ import annotations

import abc

import numpy as np

from pncli.samples import AppliedCommand, SensorSample

__all__ = ["SensorSample", "AppliedCommand", "Backend", "LinkLost", "SAFE_DUTIES"]

#: Safe state: every coil off, i.e. every chamber vented to the exhaust.
SAFE_DUTIES = np.zeros(6)


class LinkLost(RuntimeError):
    """The backend lost its device (no valid sample for 3 periods, port closed, ...)."""


class Backend(abc.ABC):
    """A rig, real or simulated (LeRobot-style device class).

    Use as a context manager: ``connect()`` on entry, ``disconnect()`` (which vents every
    valve) on exit, whatever happened inside.  A run calls :meth:`arm` for its first
    sample; a hardware backend reports what the device did meanwhile (ARM confirmed, a
    watchdog trip, a reconnection) through :meth:`pop_events`.
    """

    name: str = "abstract"
    period_s: float = 0.01

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the device (valves vented; :meth:`arm` arms it)."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Vent every valve and release the device.  Safe to call twice."""

    @abc.abstractmethod
    def get_observation(self) -> SensorSample:
        """Block until the next sample and return it."""

    @abc.abstractmethod
    def send_action(self, duties: np.ndarray) -> AppliedCommand:
        """Queue 6 duty ratios in [0, 1] for the next tick; return what will be applied."""

    def arm(self) -> SensorSample:
        """Arm the device and return the first sample of the armed run.

        A simulated rig is armed from the start (its first sample); a hardware backend
        returns only once the device has confirmed ARM and applied a command.
        """
        return self.get_observation()

    def pop_events(self) -> list[tuple[int, str]]:
        """Device events since the last call, ``(seq, text)`` (arming, trips, reconnections)."""
        return []

    def ground_truth(self) -> dict | None:  # pragma: no cover - default
        """The simulator's truth at the last sample (record/evaluation only); None on hardware."""
        return None

    def describe(self) -> dict:
        """Self-description for the record (backend kind, port, parameters)."""
        return {"backend": self.name, "period_s": self.period_s}

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.disconnect()
        return False
