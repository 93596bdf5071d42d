"""Parameters of the position control system (Fig. 3), loaded from a rig preset's controller file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pncli.config.presets import preset_paths
from pncli.config.schema import build, load_toml, param
from pncli.errors import ConfigError

__all__ = ["ControllerParams", "load_controller", "default_controller_path", "AXES"]

AXES = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class ControllerParams:
    """Every controller parameter (SI); docs/control.md says how each was chosen."""

    period_s: float = param(unit="s", positive=True)
    wn_rad_per_s: tuple[float, ...] = param(unit="rad/s", positive=True)
    zeta: tuple[float, ...] = param(unit="1", positive=True)
    m_n_kg: float = param(unit="kg", positive=True)
    b_n_N_s_per_m: float = param(unit="N s/m", positive=True)
    T_q_s: float = param(unit="s", positive=True)
    T_p_s: float = param(unit="s", positive=True, max=1.0,
                         help="G_p = 1/(1 + T_p s): C2's lead and Eq. 4's pressure loop, with the link moving")
    T_c_s: float = param(unit="s", positive=True)
    area_m2: float = param(unit="m^2", positive=True)
    spring_preload_N: float = param(unit="N", min=0.0)
    spring_rate_N_per_m: float = param(unit="N/m", min=0.0)
    pressure_gain_per_Pa: float = param(unit="1/Pa", min=0.0)
    pressure_integral_time_s: float = param(unit="s", positive=True)
    supply_gauge_Pa: float = param(unit="Pa", positive=True)
    atmosphere_Pa: float = param(unit="Pa", positive=True)
    temperature_K: float = param(unit="K", positive=True)
    valve_supply_C_m3_per_s_Pa: float = param(unit="m^3/(s Pa)", positive=True)
    valve_supply_b: float = param(unit="1", min=0.0, max=0.9)
    valve_exhaust_C_m3_per_s_Pa: float = param(unit="m^3/(s Pa)", positive=True)
    valve_exhaust_b: float = param(unit="1", min=0.0, max=0.9)
    valve_opening_delay_s: float = param(unit="s", min=0.0)
    valve_closing_delay_s: float = param(unit="s", min=0.0)
    fk_tolerance_m: float = param(unit="m", positive=True)
    fk_max_iterations: int = param(unit="1", positive=True)
    stroke_margin_m: float = param(unit="m", min=0.0)
    T_p_blocked_s: float = param(0.0, unit="s", min=0.0, max=1.0,
                                 help="the pressure loop's step with the rods blocked (tests/test_pressure_loop.py); "
                                      "for the record, 0: not measured")
    platform_mass_kg: float = param(0.0, unit="kg", min=0.0, help="nominal moving mass (CAD), weight fed forward")
    platform_com_above_centre_m: float = param(0.0, unit="m", help="nominal centre of mass above the compliance centre")
    platform_inertia_kg_m2: tuple[float, ...] = param((0.0, 0.0, 0.0), unit="kg m^2", min=0.0,
                                                      help="nominal inertia about the centre of mass (xx, yy, zz)")
    inertia_feedforward: bool = param(False, help="feed the platform's inertial wrench of the reference model "
                                                  "forward beyond the m_n that C2 supplies (docs/control.md)")

    def validate(self, where: str):
        for nm in ("wn_rad_per_s", "zeta"):
            if len(getattr(self, nm)) != 6:
                raise ConfigError(f"{where}: '{nm}' needs 6 entries ({', '.join(AXES)})")
        if len(self.platform_inertia_kg_m2) != 3:
            raise ConfigError(f"{where}: 'platform_inertia_kg_m2' needs 3 entries (xx, yy, zz)")


def default_controller_path() -> Path:
    """The default rig preset's controller file."""
    return preset_paths().controller


def load_controller(path: str | Path | None = None) -> ControllerParams:
    """Load a controller file (default: the default rig preset's controller)."""
    p = Path(path) if path is not None else default_controller_path()
    return build(ControllerParams, load_toml(p), str(p))
