"""The simulated backend: :class:`~pncli.plant.rig.SimulatedRig` behind the device interface.

It keeps the project's time rule: the command answering sample ``k`` is applied from
tick ``k + 1``, exactly as the serial device does (docs/protocol.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from typing import Callable

from pncli.backends.base import Backend, PushCapable
from pncli.plant.params import RigParams
from pncli.plant.rig import FingerContact, SimulatedRig
from pncli.samples import AppliedCommand, SensorSample

__all__ = ["SimBackend", "clean_duties"]


@njit(cache=True)
def clean_duties(duties, out):
    """``out = clip(duties, 0, 1)`` with NaN as 0 (``np.clip(np.nan_to_num(duties, nan=0.0), 0, 1)``)."""
    for i in range(out.shape[0]):
        d = duties[i]
        if d != d:
            d = 0.0
        out[i] = min(max(d, 0.0), 1.0)


class SimBackend(Backend, PushCapable):
    """Lock-step simulated rig: each :meth:`get_observation` advances one period.

    It has the simulator's capability (:class:`~pncli.backends.base.PushCapable`): a finger
    on the shell, forces along the links, the ground truth.

    Parameters
    ----------
    rig : RigParams
        Rig parameters.
    seed : int
        Sensor noise and offset seed.
    initial : {"vented", "home"}
        Initial state of the plant.
    """

    name = "sim"

    def __init__(self, rig: RigParams, seed: int = 0, initial: str = "vented"):
        self.rig_params = rig
        self.seed = seed
        self.initial = initial
        self.plant = SimulatedRig(rig, seed=seed, initial=initial)
        self.period_s = self.plant.period_s
        self._connected = False
        self._k = -1
        self._active = np.zeros(6)    # applied during the current period
        self._pending = np.zeros(6)   # sent in answer to the last sample
        self._pending_seq = -1
        self._active_seq = -1

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        if self._connected:
            self._pending = np.zeros(6)
            self._active = np.zeros(6)
        self._connected = False

    def get_observation(self) -> SensorSample:
        if not self._connected:
            raise RuntimeError("backend not connected")
        if self._k >= 0:
            self.plant.step(self._active)
            self._active = self._pending
            self._active_seq = self._pending_seq
        self._k += 1
        rod, pr, f = self.plant.measure()
        return SensorSample(seq=self._k, t_s=self.plant.t_s, rod_m=rod, pressure_Pa=pr, force_N=f,
                            faults=0, applied_seq=self._active_seq)

    def send_action(self, duties) -> AppliedCommand:
        d = np.empty(6)
        clean_duties(np.ascontiguousarray(duties, dtype=float).reshape(6), d)
        self._pending = d
        self._pending_seq = self._k
        return AppliedCommand(seq=self._k, duties=d.copy(), armed=self._connected)

    def ground_truth(self) -> dict:
        return self.plant.truth()

    # -- PushCapable ---------------------------------------------------------------------
    def set_finger(self, alpha_rad: float, beta_rad: float, push_N: Callable[[float], float]) -> None:
        self.plant.set_finger(FingerContact(alpha_rad, beta_rad, push_N))

    def remove_finger(self) -> None:
        self.plant.set_finger(None)

    def set_link_force(self, force_N: Callable[[float], np.ndarray] | None) -> None:
        self.plant.set_link_force(force_N)

    def describe(self) -> dict:
        return {"backend": "sim", "period_s": self.period_s, "seed": self.seed, "initial": self.initial,
                "max_step_s": self.rig_params.integrator.max_step_s}
