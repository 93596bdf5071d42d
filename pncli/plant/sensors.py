"""Sensor models: potentiometers, pressure sensors and the evaluation force sensor.

Each channel reads ``quantise(true + offset + noise)``: a fixed offset drawn once per
rig from the seed (a calibration residual), white Gaussian noise, and the ADC
resolution.  The same seed gives the identical sensor stream.  One reading is one
compiled call (:func:`read_sensors`); the noise comes from the seed's generator in
blocks of 1024 periods.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pncli.plant.params import Sensors

__all__ = ["SensorModel", "read_sensors"]


@njit(cache=True)
def _quantise(v, res):
    """The ADC: ``v`` to the nearest multiple of ``res`` (halves to even, as ``np.round``)."""
    return np.rint(v / res) * res


@njit(cache=True)
def read_sensors(rod_m, pressure_Pa, force_N, rod_offset_m, pressure_offset_Pa, force_offset_N, noise, k,
                 pot_noise_m, pot_res_m, pressure_noise_Pa, pressure_res_Pa, force_noise_N, force_res_N,
                 rod_out, pressure_out):
    """``quantise(true + offset + noise)`` for the 6 rods and 6 pressures (into ``*_out``) and the
    force sensor (returned); ``noise[k]`` the period's 13 standard normal draws."""
    for i in range(6):
        rod_out[i] = _quantise(rod_m[i] + rod_offset_m[i] + pot_noise_m * noise[k, i], pot_res_m)
        pressure_out[i] = _quantise(pressure_Pa[i] + pressure_offset_Pa[i] + pressure_noise_Pa * noise[k, 6 + i],
                                    pressure_res_Pa)
    return _quantise(force_N + force_offset_N + force_noise_N * noise[k, 12], force_res_N)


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

    def noise_rows(self):
        """``(block, k)``: the noise of the next readings are rows ``k, k + 1, ..`` of ``block`` (13
        standard normal draws a period; a new block of 1024 periods is drawn when one is used up).
        A caller that reads ``n`` of them itself (a compiled block of ticks) then calls
        :meth:`consume`."""
        if self._i >= len(self._block):
            self._block = self.rng.standard_normal((1024, 13))
            self._i = 0
        return self._block, self._i

    def consume(self, n: int) -> None:
        """Count ``n`` rows of :meth:`noise_rows` as read."""
        self._i += int(n)

    def read(self, rod_m, pressure_Pa, force_N):
        """Readings of the 6 potentiometers, 6 pressure sensors and the force sensor."""
        block, k = self.noise_rows()
        self._i += 1
        s = self.s
        rod, pr = np.empty(6), np.empty(6)
        f = read_sensors(np.ascontiguousarray(rod_m, dtype=float), np.ascontiguousarray(pressure_Pa, dtype=float),
                         float(force_N), self.rod_offset_m, self.pressure_offset_Pa, self.force_offset_N,
                         block, k, s.pot_noise_m, s.pot_resolution_m, s.pressure_noise_Pa,
                         s.pressure_resolution_Pa, s.force_noise_N, s.force_resolution_N, rod, pr)
        return rod, pr, f

    def read_reference(self, rod_m, pressure_Pa, force_N):
        """:meth:`read` in NumPy (the reference of :func:`read_sensors`)."""
        s = self.s
        e = self._noise()
        rod = self._q(rod_m + self.rod_offset_m + s.pot_noise_m * e[0:6], s.pot_resolution_m)
        pr = self._q(pressure_Pa + self.pressure_offset_Pa + s.pressure_noise_Pa * e[6:12],
                     s.pressure_resolution_Pa)
        f = float(self._q(force_N + self.force_offset_N + s.force_noise_N * e[12], s.force_resolution_N))
        return rod, pr, f
