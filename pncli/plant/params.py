"""The rig's parameters: typed sections, loaded from one documented TOML file.

The default is the ``paper`` preset, ``pncli/data/rigs/paper.toml`` (presets:
:mod:`pncli.config.presets`); every value there carries its source or the reason it was chosen.  A rig owner replaces it with their own file
(``--rig PATH``); the same checks apply (see :mod:`pncli.config.schema`).
All quantities are SI; angles in files are in degrees where the key says ``_deg``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from pncli.config.presets import DEFAULT_PRESET, preset_paths, resolve_rig
from pncli.config.schema import build, load_toml, param, section_sources
from pncli.errors import ConfigError
from pncli.kinematics.geometry import Geometry

__all__ = [
    "Geometry", "Cylinder", "Spring", "Friction", "EndStop", "Chamber", "Valve", "Supply",
    "Platform", "Sensors", "Finger", "Integrator", "RigParams", "load_rig", "default_rig_path",
]


@dataclass(frozen=True)
class Cylinder:
    bore_m: float = param(unit="m", positive=True)
    stroke_m: float = param(unit="m", positive=True)
    rod_piston_mass_kg: float = param(unit="kg", positive=True)
    port_dead_volume_m3: float = param(unit="m^3", positive=True)
    tube_length_m: float = param(unit="m", min=0.0)
    tube_bore_m: float = param(unit="m", positive=True)
    wall_area_m2: float = param(unit="m^2", positive=True, help="gas-wall area for heat transfer")

    @property
    def area_m2(self) -> float:
        return math.pi * self.bore_m ** 2 / 4.0

    @property
    def dead_volume_m3(self) -> float:
        return self.port_dead_volume_m3 + math.pi * self.tube_bore_m ** 2 / 4.0 * self.tube_length_m


@dataclass(frozen=True)
class Spring:
    preload_N: float = param(unit="N", min=0.0)
    rate_N_per_m: float = param(unit="N/m", min=0.0)


@dataclass(frozen=True)
class Friction:
    coulomb_N: float = param(unit="N", min=0.0)
    coulomb_per_pressure_N_per_Pa: float = param(unit="N/Pa", min=0.0)
    static_to_coulomb: float = param(unit="1", min=1.0, max=3.0)
    stribeck_velocity_m_per_s: float = param(unit="m/s", positive=True)
    viscous_N_s_per_m: float = param(unit="N s/m", min=0.0)
    bristle_stiffness_N_per_m: float = param(unit="N/m", positive=True)
    bristle_damping_N_s_per_m: float = param(unit="N s/m", min=0.0)


@dataclass(frozen=True)
class EndStop:
    stiffness_N_per_m: float = param(unit="N/m", positive=True)
    damping_N_s_per_m: float = param(unit="N s/m", min=0.0)


@dataclass(frozen=True)
class Chamber:
    heat_transfer_W_per_m2_K: float = param(unit="W/(m^2 K)", min=0.0)
    wall_temperature_K: float = param(unit="K", positive=True)


@dataclass(frozen=True)
class Valve:
    supply_conductance_m3_per_s_Pa: float = param(unit="m^3/(s Pa)", positive=True,
                                                  help="ISO 6358 sonic conductance C, supply port")
    supply_critical_ratio: float = param(unit="1", min=0.0, max=0.9, help="ISO 6358 b, supply port")
    exhaust_conductance_m3_per_s_Pa: float = param(unit="m^3/(s Pa)", positive=True)
    exhaust_critical_ratio: float = param(unit="1", min=0.0, max=0.9)
    laminar_ratio: float = param(unit="1", min=0.9, max=0.9999,
                                 help="pressure ratio above which the flow is linearised")
    opening_delay_s: float = param(unit="s", min=0.0, max=0.01)
    closing_delay_s: float = param(unit="s", min=0.0, max=0.01)
    pwm_period_s: float = param(unit="s", positive=True)
    pwm_resolution_s: float = param(unit="s", positive=True)


@dataclass(frozen=True)
class Supply:
    pressure_gauge_Pa: float = param(unit="Pa", positive=True)
    atmosphere_Pa: float = param(unit="Pa", positive=True)
    temperature_K: float = param(unit="K", positive=True)

    @property
    def pressure_abs_Pa(self) -> float:
        """Absolute supply pressure."""
        return self.pressure_gauge_Pa + self.atmosphere_Pa


@dataclass(frozen=True)
class Platform:
    mass_kg: float = param(unit="kg", positive=True, help="plate, shell and joints")
    com_above_centre_m: float = param(unit="m", help="centre of mass above the compliance centre, platform frame")
    inertia_xx_kg_m2: float = param(unit="kg m^2", positive=True, help="about the centre of mass")
    inertia_yy_kg_m2: float = param(unit="kg m^2", positive=True)
    inertia_zz_kg_m2: float = param(unit="kg m^2", positive=True)
    shell_radius_m: float = param(unit="m", positive=True)
    gravity_m_per_s2: float = param(unit="m/s^2", min=0.0)


@dataclass(frozen=True)
class Sensors:
    pot_resolution_m: float = param(unit="m", positive=True)
    pot_noise_m: float = param(unit="m", min=0.0)
    pot_offset_std_m: float = param(unit="m", min=0.0)
    pressure_resolution_Pa: float = param(unit="Pa", positive=True)
    pressure_noise_Pa: float = param(unit="Pa", min=0.0)
    pressure_offset_std_Pa: float = param(unit="Pa", min=0.0)
    force_resolution_N: float = param(unit="N", positive=True)
    force_noise_N: float = param(unit="N", min=0.0)
    force_offset_std_N: float = param(unit="N", min=0.0)


@dataclass(frozen=True)
class Finger:
    mass_kg: float = param(unit="kg", positive=True, help="effective mass of the pushing finger")
    damping_N_s_per_m: float = param(unit="N s/m", min=0.0, help="finger/hand damping to ground")
    pad_stiffness_N_per_m: float = param(unit="N/m", positive=True, help="linear term of the pad")
    pad_cubic_N_per_m3: float = param(unit="N/m^3", min=0.0, help="stiffening term of the pad")
    pad_damping_N_s_per_m: float = param(unit="N s/m", min=0.0)


@dataclass(frozen=True)
class Integrator:
    max_step_s: float = param(unit="s", positive=True, max=1e-3)


@dataclass(frozen=True)
class RigParams:
    """All parameters of the simulated rig."""

    geometry: Geometry
    cylinder: Cylinder
    spring: Spring
    friction: Friction
    end_stop: EndStop
    chamber: Chamber
    valve: Valve
    supply: Supply
    platform: Platform
    sensors: Sensors
    finger: Finger
    integrator: Integrator
    name: str = param("rig", help="a name for this rig")

    def validate(self, where: str):
        if self.valve.pwm_resolution_s > self.valve.pwm_period_s:
            raise ConfigError(f"{where}: 'valve.pwm_resolution_s' exceeds 'valve.pwm_period_s'")
        if self.platform.shell_radius_m <= 0:
            raise ConfigError(f"{where}: 'platform.shell_radius_m' must be > 0")

    def to_dict(self) -> dict:
        """Plain nested dict (for records and metadata)."""
        return dataclasses.asdict(self)

    def sources(self) -> dict[str, str]:
        out = {}
        for f in dataclasses.fields(self):
            sub = getattr(self, f.name)
            if dataclasses.is_dataclass(sub):
                for k, v in section_sources(sub).items():
                    out[f"{f.name}.{k}"] = v
        return out


def default_rig_path() -> Path:
    """The default preset's rig file (:mod:`pncli.config.presets`)."""
    return preset_paths(DEFAULT_PRESET).rig


def load_rig(path: str | Path | None = None) -> RigParams:
    """Load and check a rig: a preset name (``paper``, ``light``), a file path, or the default preset."""
    p = resolve_rig(path).rig
    return build(RigParams, load_toml(p), str(p))
