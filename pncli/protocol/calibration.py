"""Sensor calibration of the serial rig: ADC counts -> SI, per channel, from a TOML file.

Every channel is linear: ``SI = (counts - offset_counts) * gain``.  The device announces
a nominal calibration in HELLO_ACK (one zero count and one gain per sensor kind); a
calibration file overrides it with per-channel offsets and gains::

    # SI value = (counts - offset_counts) * gain
    [pot]
    offset_counts = [256.0, 256.0, 256.0, 256.0, 256.0, 256.0]
    gain_m_per_count = [3.66e-06, 3.66e-06, 3.66e-06, 3.66e-06, 3.66e-06, 3.66e-06]
    [pressure]
    offset_counts = [1024.0, 1024.0, 1024.0, 1024.0, 1024.0, 1024.0]
    gain_Pa_per_count = [122.0, 122.0, 122.0, 122.0, 122.0, 122.0]
    [force]
    offset_counts = 0.0
    gain_N_per_count = 0.01

``pncli calibrate-sensors`` writes such a file from the rig vented at rest (rods on
their retracted stops = 0 m, chambers at atmosphere = 0 Pa gauge, nothing on the force
sensor = 0 N): offsets are the mean counts of N samples, gains are kept.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pncli.config.schema import load_toml
from pncli.errors import ConfigError
from pncli.protocol.messages import HelloAck, Sample

__all__ = ["Calibration", "load_calibration", "save_calibration"]

_SECTIONS = (("pot", "gain_m_per_count", 6), ("pressure", "gain_Pa_per_count", 6),
             ("force", "gain_N_per_count", 1))


def _vec(x, n):
    return np.array(np.broadcast_to(np.asarray(x, dtype=float), (n,)), dtype=float)


@dataclass(frozen=True, eq=False)
class Calibration:
    """Linear counts -> SI calibration of the 6 pots, 6 pressure sensors and the force sensor.

    Attributes
    ----------
    pot_offset, pot_gain : (6,) ndarray
        Count at 0 m and m per count of links a..f.
    pressure_offset, pressure_gain : (6,) ndarray
        Count at 0 Pa gauge and Pa per count of chambers a..f.
    force_offset, force_gain : float
        Count at 0 N and N per count.
    source : str
        Where it came from (a file path, ``"device nominal"``, ...).
    """

    pot_offset: np.ndarray
    pot_gain: np.ndarray
    pressure_offset: np.ndarray
    pressure_gain: np.ndarray
    force_offset: float
    force_gain: float
    source: str = field(default="")

    @classmethod
    def nominal(cls, pot_zero, pot_lsb_m, pressure_zero, pressure_lsb_Pa, force_zero, force_lsb_N,
                source: str = "nominal") -> "Calibration":
        """Same zero count and gain on every channel of a kind."""
        return cls(_vec(pot_zero, 6), _vec(pot_lsb_m, 6), _vec(pressure_zero, 6),
                   _vec(pressure_lsb_Pa, 6), float(force_zero), float(force_lsb_N), source)

    @classmethod
    def from_hello_ack(cls, ack: HelloAck) -> "Calibration":
        """The nominal calibration a device announces in its HELLO_ACK (f32 gains)."""
        return cls.nominal(ack.pot_zero, ack.pot_lsb_m, ack.pressure_zero, ack.pressure_lsb_Pa,
                           ack.force_zero, ack.force_lsb_N, source="device nominal (HELLO_ACK)")

    def with_offsets(self, pot, pressure, force, source: str) -> "Calibration":
        """A copy with new offsets (same gains)."""
        return replace(self, pot_offset=_vec(pot, 6), pressure_offset=_vec(pressure, 6),
                       force_offset=float(force), source=source)

    def to_si(self, s: Sample):
        """Rod displacements (m), gauge pressures (Pa) and force (N) of a SAMPLE."""
        rod = (np.asarray(s.pot, dtype=float) - self.pot_offset) * self.pot_gain
        pr = (np.asarray(s.pressure, dtype=float) - self.pressure_offset) * self.pressure_gain
        f = (float(s.force) - self.force_offset) * self.force_gain
        return rod, pr, f

    def to_dict(self) -> dict:
        """Plain nested dict (the TOML layout)."""
        return {
            "pot": {"offset_counts": self.pot_offset.tolist(), "gain_m_per_count": self.pot_gain.tolist()},
            "pressure": {"offset_counts": self.pressure_offset.tolist(),
                         "gain_Pa_per_count": self.pressure_gain.tolist()},
            "force": {"offset_counts": self.force_offset, "gain_N_per_count": self.force_gain},
        }


def _num(x, where) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
        raise ConfigError(f"{where}: expected a finite number, got {x!r}")
    return float(x)


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration TOML file (layout in the module docstring).

    Raises
    ------
    ConfigError
        One line naming the file and the key, if the file is missing or malformed.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: calibration file not found")
    doc = load_toml(p)
    vals = {}
    for sec, gain_key, n in _SECTIONS:
        tab = doc.get(sec)
        if not isinstance(tab, dict):
            raise ConfigError(f"{p}: missing section [{sec}]")
        unknown = set(tab) - {"offset_counts", gain_key}
        if unknown:
            raise ConfigError(f"{p}: unknown key '{sec}.{sorted(unknown)[0]}'")
        for key in ("offset_counts", gain_key):
            if key not in tab:
                raise ConfigError(f"{p}: missing '{sec}.{key}'")
            v = tab[key]
            where = f"{p}: '{sec}.{key}'"
            if n == 1:
                vals[(sec, key)] = _num(v, where)
            else:
                if not isinstance(v, list) or len(v) != n:
                    raise ConfigError(f"{where}: expected a list of {n} numbers")
                vals[(sec, key)] = np.array([_num(x, where) for x in v])
            if key != "offset_counts" and np.any(np.asarray(vals[(sec, key)]) == 0):
                raise ConfigError(f"{where}: a gain of 0 would erase the channel")
    return Calibration(vals[("pot", "offset_counts")], vals[("pot", "gain_m_per_count")],
                       vals[("pressure", "offset_counts")], vals[("pressure", "gain_Pa_per_count")],
                       vals[("force", "offset_counts")], vals[("force", "gain_N_per_count")],
                       source=str(p))


def _fmt(x) -> str:
    if isinstance(x, list):
        return "[" + ", ".join(repr(float(v)) for v in x) + "]"
    return repr(float(x))


def save_calibration(cal: Calibration, path: str | Path, header: dict | None = None) -> Path:
    """Write ``cal`` as TOML (with a comment header and optional top-level string keys)."""
    p = Path(path)
    lines = ["# pncli sensor calibration: SI value = (counts - offset_counts) * gain",
             "# written by `pncli calibrate-sensors` (rig vented at rest: 0 m, 0 Pa gauge, 0 N)"]
    for k, v in (header or {}).items():
        lines.append(f"{k} = {v!r}" if isinstance(v, (int, float)) else f"{k} = {json.dumps(str(v))}")
    for sec, tab in cal.to_dict().items():
        lines.append("")
        lines.append(f"[{sec}]")
        for k, v in tab.items():
            lines.append(f"{k} = {_fmt(v)}")
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p
