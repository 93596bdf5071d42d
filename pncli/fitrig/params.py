"""The rig parameters ``pncli fit-rig`` can estimate, by name.

Each :class:`FitParam` reads its value from a :class:`~pncli.plant.params.RigParams`
and writes a new one back (a new frozen rig, the rest unchanged).  The fit works on
``log(value / prior)`` so that every parameter moves on the same relative scale;
its bounds are the prior times ``[1/4, 4]`` clipped to the rig file's own limits.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

from pncli.errors import PncliError
from pncli.plant.params import RigParams

__all__ = ["FitParam", "PARAMETERS", "DEFAULT_PARAMS", "parse_names", "get_value", "with_values"]


@dataclass(frozen=True)
class FitParam:
    """One estimable parameter.

    ``keys`` are the rig-file entries it writes (``section.key``); ``lo``/``hi`` are
    absolute limits (the schema's), applied on top of the prior's ``[1/4, 4]`` band.
    """

    name: str
    unit: str
    help: str
    keys: tuple[str, ...]
    get: Callable[[RigParams], float]
    set: Callable[[RigParams, float], RigParams]
    lo: float = 0.0
    hi: float = math.inf


def _rep(rig: RigParams, section: str, **kw) -> RigParams:
    return dataclasses.replace(rig, **{section: dataclasses.replace(getattr(rig, section), **kw)})


def _simple(name, section, key, unit, help, lo=0.0, hi=math.inf) -> FitParam:
    return FitParam(name, unit, help, (f"{section}.{key}",), lambda r: float(getattr(getattr(r, section), key)),
                    lambda r, v: _rep(r, section, **{key: float(v)}), lo, hi)


def _set_mass(rig: RigParams, m: float) -> RigParams:
    pl = rig.platform
    k = m / pl.mass_kg
    return _rep(rig, "platform", mass_kg=float(m), inertia_xx_kg_m2=pl.inertia_xx_kg_m2 * k,
                inertia_yy_kg_m2=pl.inertia_yy_kg_m2 * k, inertia_zz_kg_m2=pl.inertia_zz_kg_m2 * k)


def _tube_volume(rig: RigParams) -> float:
    c = rig.cylinder
    return math.pi * c.tube_bore_m ** 2 / 4.0 * c.tube_length_m


def _set_dead(rig: RigParams, v: float) -> RigParams:
    port = float(v) - _tube_volume(rig)
    if port <= 0:
        raise ValueError("dead volume below the tube volume")
    return _rep(rig, "cylinder", port_dead_volume_m3=port)


def _set_both(keys_c):
    def f(rig, v):
        return _rep(rig, "valve", **{k: float(v) for k in keys_c})
    return f


#: Every parameter by name, in the order they are reported.
PARAMETERS: dict[str, FitParam] = {p.name: p for p in [
    FitParam("mass", "kg", "platform mass (plate, shell, joints); the inertias scale with it (same shape)",
             ("platform.mass_kg", "platform.inertia_xx_kg_m2", "platform.inertia_yy_kg_m2",
              "platform.inertia_zz_kg_m2"), lambda r: r.platform.mass_kg, _set_mass),
    _simple("coulomb", "friction", "coulomb_N", "N", "Coulomb friction of each piston seal (LuGre)"),
    _simple("viscous", "friction", "viscous_N_s_per_m", "N s/m", "viscous damping of each link"),
    _simple("supply_conductance", "valve", "supply_conductance_m3_per_s_Pa", "m^3/(s Pa)",
            "ISO 6358 sonic conductance C of the supply port"),
    _simple("exhaust_conductance", "valve", "exhaust_conductance_m3_per_s_Pa", "m^3/(s Pa)",
            "ISO 6358 sonic conductance C of the exhaust port"),
    FitParam("conductance", "m^3/(s Pa)", "one sonic conductance C for both ports (supply = exhaust)",
             ("valve.supply_conductance_m3_per_s_Pa", "valve.exhaust_conductance_m3_per_s_Pa"),
             lambda r: r.valve.supply_conductance_m3_per_s_Pa,
             _set_both(("supply_conductance_m3_per_s_Pa", "exhaust_conductance_m3_per_s_Pa"))),
    _simple("supply_critical_ratio", "valve", "supply_critical_ratio", "1",
            "ISO 6358 critical pressure ratio b of the supply port", 0.01, 0.9),
    _simple("exhaust_critical_ratio", "valve", "exhaust_critical_ratio", "1",
            "ISO 6358 critical pressure ratio b of the exhaust port", 0.01, 0.9),
    FitParam("critical_ratio", "1", "one critical pressure ratio b for both ports",
             ("valve.supply_critical_ratio", "valve.exhaust_critical_ratio"),
             lambda r: r.valve.supply_critical_ratio,
             _set_both(("supply_critical_ratio", "exhaust_critical_ratio")), 0.01, 0.9),
    FitParam("dead_volume", "m^3", "dead volume of each head chamber (port, end cap and tube); "
             "written back as cylinder.port_dead_volume_m3 (the tube is kept)",
             ("cylinder.port_dead_volume_m3",), lambda r: r.cylinder.dead_volume_m3, _set_dead),
    _simple("spring_rate", "spring", "rate_N_per_m", "N/m", "return spring rate"),
    _simple("spring_preload", "spring", "preload_N", "N", "return spring preload"),
    _simple("opening_delay", "valve", "opening_delay_s", "s", "valve opening (pull-in) delay", 1e-5, 0.01),
    _simple("closing_delay", "valve", "closing_delay_s", "s", "valve closing (release) delay", 1e-5, 0.01),
    _simple("heat_transfer", "chamber", "heat_transfer_W_per_m2_K", "W/(m^2 K)", "gas-wall heat transfer"),
    _simple("coulomb_per_pressure", "friction", "coulomb_per_pressure_N_per_Pa", "N/Pa",
            "rise of the seal friction with pressure"),
]}

#: What ``--params`` defaults to.
DEFAULT_PARAMS = ("mass", "coulomb", "viscous", "supply_conductance", "exhaust_conductance", "dead_volume",
                  "spring_preload", "opening_delay")


def parse_names(text: str | None) -> tuple[str, ...]:
    """``"mass,viscous"`` -> ``("mass", "viscous")``; an unknown or repeated name is a PncliError."""
    if text is None:
        return DEFAULT_PARAMS
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    if not names:
        raise PncliError(f"--params {text!r}: no parameter named; allowed: {', '.join(PARAMETERS)}")
    for n in names:
        if n not in PARAMETERS:
            raise PncliError(f"--params: unknown parameter {n!r}; allowed: {', '.join(PARAMETERS)}")
    if len(set(names)) != len(names):
        raise PncliError(f"--params {text!r}: a parameter is named twice")
    clash = {"conductance": ("supply_conductance", "exhaust_conductance"),
             "critical_ratio": ("supply_critical_ratio", "exhaust_critical_ratio")}
    for both, parts in clash.items():
        if both in names and any(p in names for p in parts):
            raise PncliError(f"--params: {both!r} sets {' and '.join(parts)}; name either it or them")
    return names


def get_value(rig: RigParams, name: str) -> float:
    return float(PARAMETERS[name].get(rig))


def with_values(rig: RigParams, names, values) -> RigParams:
    """A copy of ``rig`` with parameter ``names[i]`` set to ``values[i]``."""
    for n, v in zip(names, values):
        rig = PARAMETERS[n].set(rig, float(v))
    return rig


def bounds(rig: RigParams, names) -> tuple[list[float], list[float]]:
    """Absolute (low, high) of each parameter: prior x [1/4, 4] within its limits."""
    lo, hi = [], []
    for n in names:
        p, v = PARAMETERS[n], get_value(rig, n)
        a, b = max(v / 4.0, p.lo), min(v * 4.0, p.hi)
        if n == "dead_volume":
            a = max(a, _tube_volume(rig) * 1.02)
        lo.append(a)
        hi.append(b)
    return lo, hi
