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

What only a simulated rig can do (a finger that pushes the shell, a force along a link,
its ground truth) is an optional capability, :class:`PushCapable`, that a backend declares
by deriving from it (:class:`~pncli.backends.sim.SimBackend` does).  An experiment asks
for it with :func:`pusher` (None on a rig: there a person or an exciter pushes) or
:func:`require_pusher` (an ``error:`` naming what it needs), and the runner refuses an
experiment that needs it (:attr:`~pncli.experiments.base.Experiment.needs_pushing`) on a
backend without it with :func:`can_push`, before anything is created.
"""

from __future__ import annotations

import abc
from typing import Callable

import numpy as np

from pncli.errors import PncliError
from pncli.samples import AppliedCommand, SensorSample

__all__ = ["SensorSample", "AppliedCommand", "Backend", "LinkLost", "SAFE_DUTIES", "PushCapable", "can_push",
           "pusher", "require_pusher"]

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

    def link_metrics(self) -> dict | None:
        """Link quality of the armed run (:mod:`pncli.experiments.link`); None without a link."""
        return None

    def timing(self) -> dict | None:
        """Timing and link statistics for the run summary; None without a link."""
        return None

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.disconnect()
        return False


class PushCapable(abc.ABC):
    """Optional capability of a backend: push on the rig, and show its truth (the simulator).

    A backend that has it derives from this class as well as from :class:`Backend`; a real
    rig has none of it (a person pushes, an external exciter loads a link, and nothing
    knows the truth).  The forces are functions of the rig's own time (s since it started,
    the samples' ``t_s``).
    """

    @abc.abstractmethod
    def set_finger(self, alpha_rad: float, beta_rad: float, push_N: Callable[[float], float]) -> None:
        """Put a finger on the shell at (α, β) pressing along the inward normal with ``push_N(t)`` (N)."""

    @abc.abstractmethod
    def remove_finger(self) -> None:
        """Take the finger off the shell."""

    @abc.abstractmethod
    def set_link_force(self, force_N: Callable[[float], np.ndarray] | None) -> None:
        """Apply ``force_N(t) -> (6,)`` compressive forces along the links, N (None: none)."""

    @abc.abstractmethod
    def ground_truth(self) -> dict:
        """The rig's truth at the last sample (record and evaluation only)."""


def can_push(backend: Backend | type) -> bool:
    """Whether a backend (an instance or its class) has :class:`PushCapable`."""
    return issubclass(backend, PushCapable) if isinstance(backend, type) else isinstance(backend, PushCapable)


def pusher(backend: Backend) -> PushCapable | None:
    """``backend`` as :class:`PushCapable`, or None when it has no such ability (a real rig)."""
    return backend if isinstance(backend, PushCapable) else None


def require_pusher(backend: Backend, who: str, why: str) -> PushCapable:
    """``backend`` as :class:`PushCapable`; :class:`~pncli.errors.PncliError` (exit 2) naming ``why`` otherwise."""
    if not isinstance(backend, PushCapable):
        raise PncliError(f"{who} needs a backend that can push on the rig (the simulator, --backend sim); "
                         f"the {backend.name} backend cannot: {why}")
    return backend
