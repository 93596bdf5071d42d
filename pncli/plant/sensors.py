"""Sensor models: potentiometers, pressure sensors and the evaluation force sensor.

Each channel reads ``quantise(true + offset + noise)``: a fixed offset drawn once per
rig from the seed (a calibration residual), white Gaussian noise, and the ADC
resolution.  The same seed gives the identical sensor stream.
"""

from __future__ import annotations

import numpy as np

from pncli.plant.params import Sensors

__all__ = ["SensorModel"]


class SensorModel:
    """Turns true rod displacements, gauge pressures and force into readings."""

    def __init__(self, s: Sensors, rng: np.random.Generator):
        self.s = s
        self.rng = rng
        self.rod_offset_m = rng.normal(0.0, s.pot_offset_std_m, 6) if s.pot_offset_std_m > 0 else np.zeros(6)
        self.pressure_offset_Pa = (rng.normal(0.0, s.pressure_offset_std_Pa, 6)
                                   if s.pressure_offset_std_Pa > 0 else np.zeros(6))
        self.force_offset_N = float(rng.normal(0.0, s.force_offset_std_N)) if s.force_offset_std_N > 0 else 0.0
        self._block = np.empty((0, 13))
        self._i = 0

    def _noise(self) -> np.ndarray:
        if self._i >= len(self._block):
            self._block = self.rng.standard_normal((1024, 13))
            self._i = 0
        row = self._block[self._i]
        self._i += 1
        return row

    @staticmethod
    def _q(x, res):
        return np.round(x / res) * res

    def read(self, rod_m, pressure_Pa, force_N):
        """Readings of the 6 potentiometers, 6 pressure sensors and the force sensor."""
        s = self.s
        e = self._noise()
        rod = self._q(rod_m + self.rod_offset_m + s.pot_noise_m * e[0:6], s.pot_resolution_m)
        pr = self._q(pressure_Pa + self.pressure_offset_Pa + s.pressure_noise_Pa * e[6:12],
                     s.pressure_resolution_Pa)
        f = float(self._q(force_N + self.force_offset_N + s.force_noise_N * e[12], s.force_resolution_N))
        return rod, pr, f
