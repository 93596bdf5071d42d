"""Declarative parameters with units and bounds, loaded from TOML with strict checks.

A configuration section is a frozen dataclass whose fields are declared with
:func:`param` (unit, bounds, help).  :func:`build` turns a TOML table into that
dataclass and refuses, with a one-line :class:`~pncli.errors.ConfigError` naming the
key and the file:

- an unknown key, a missing value, a value of the wrong type,
- NaN or infinity, a zero or negative physical quantity (``positive=True``),
- a value outside ``[min, max]``,
- a value beyond the physically meaningful magnitude of its unit (:data:`UNIT_MAX`) when
  the field declares no ``max`` of its own: a 1e300 m bore or a 1e9 s hold is refused
  here instead of overflowing or running until killed.

A value may be written plainly (``bore_m = 0.010``) or with its provenance
(``bore_m = { value = 0.010, source = "paper §2" }``); the sources are kept for the
record (:func:`section_sources`).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from pathlib import Path
from typing import Any

from pncli.errors import ConfigError

__all__ = ["Param", "param", "build", "load_toml", "section_sources", "UNIT_MAX", "DEFAULT_MAX", "magnitude_bound"]

#: Largest magnitude a parameter of each unit may have (a bench-top pneumatic rig: metres
#: of size, minutes of phase, MPa of supply, kN of force).  A field's own ``max`` wins.
UNIT_MAX = {
    "s": 600.0, "Hz": 1e4, "m": 1.0, "m^2": 1.0, "m^3": 1.0, "m/s": 100.0, "m/s^2": 1e3,
    "N": 1e4, "N/m": 1e8, "N/mm": 1e5, "N s/m": 1e6, "N/m^3": 1e14, "N/Pa": 1.0,
    "Pa": 1e7, "1/Pa": 1.0, "m^3/(s Pa)": 1.0, "kg": 100.0, "kg m^2": 10.0, "K": 1000.0,
    "W/(m^2 K)": 1e5, "rad/s": 1e4, "rad": 10.0, "deg": 360.0, "%": 1000.0, "dB": 200.0, "1": 1e6,
}
#: The bound of a number without a unit (counts, mixed-unit lists checked elsewhere).
DEFAULT_MAX = 1e9


def magnitude_bound(meta: "Param") -> float:
    """The largest ``|value|`` a parameter with ``meta`` accepts."""
    if meta.max is not None:
        return max(abs(meta.max), abs(meta.min) if meta.min is not None else 0.0)
    return UNIT_MAX.get(meta.unit, DEFAULT_MAX)

_SOURCES_ATTR = "_sources"


@dataclasses.dataclass(frozen=True)
class Param:
    """Metadata of one parameter: unit, bounds, whether zero/negative is refused."""

    unit: str = ""
    positive: bool = False
    min: float | None = None
    max: float | None = None
    help: str = ""
    choices: tuple | None = None


def param(default=dataclasses.MISSING, *, unit="", positive=False, min=None, max=None,
          help="", choices=None):
    """Declare a dataclass field as a parameter (see :class:`Param`)."""
    meta = {"param": Param(unit=unit, positive=positive, min=min, max=max, help=help,
                           choices=choices)}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def load_toml(path: str | Path) -> dict:
    """Read a TOML file; a missing or malformed file is a :class:`ConfigError`."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such file")
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text TOML file") from None


def _check_number(x, name, where, meta: Param):
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ConfigError(f"{where}: '{name}' must be a number, got {x!r}")
    x = float(x)
    if not math.isfinite(x):
        raise ConfigError(f"{where}: '{name}' is {x}; a finite number is required")
    if meta.positive and x <= 0:
        raise ConfigError(f"{where}: '{name}' = {x:g} must be > 0 ({meta.unit or 'a physical quantity'})")
    if meta.min is not None and x < meta.min:
        raise ConfigError(f"{where}: '{name}' = {x:g} is below the allowed minimum {meta.min:g} {meta.unit}".rstrip())
    if meta.max is not None and x > meta.max:
        raise ConfigError(f"{where}: '{name}' = {x:g} is above the allowed maximum {meta.max:g} {meta.unit}".rstrip())
    bound = magnitude_bound(meta)
    if abs(x) > bound:
        raise ConfigError(f"{where}: '{name}' = {x:g} {meta.unit} is beyond the physically meaningful "
                          f"magnitude {bound:g} {meta.unit}".replace("  ", " ").rstrip())
    return x


def _convert(value, tp, name, where, meta: Param):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: '{name}' must be a table")
        return build(tp, value, where, prefix=f"{name}.")
    if tp is float:
        return _check_number(value, name, where, meta)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: '{name}' must be an integer, got {value!r}")
        return int(_check_number(value, name, where, meta))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: '{name}' must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: '{name}' must be a string, got {value!r}")
        if meta.choices and value not in meta.choices:
            raise ConfigError(f"{where}: '{name}' = {value!r}; allowed: {', '.join(meta.choices)}")
        return value
    if origin in (tuple, list):
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: '{name}' must be a list")
        inner = args[0] if args else float
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            inner = args[0]
        elif origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where}: '{name}' must have {len(args)} entries, got {len(value)}")
        out = [_convert(v, inner, f"{name}[{i}]", where, meta) for i, v in enumerate(value)]
        return tuple(out)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: '{name}' must be a table")
        return dict(value)
    raise TypeError(f"unsupported parameter type {tp!r} for {name}")


def build(cls, table: dict, where: str, prefix: str = ""):
    """Build dataclass ``cls`` from a TOML ``table`` with the checks of this module.

    ``where`` names the file (for messages); ``prefix`` the dotted path of the table.
    Fields with a default may be omitted; fields without one must be present.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: '{prefix.rstrip('.') or 'top level'}' must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in table if k not in fields]
    if unknown:
        allowed = ", ".join(sorted(fields))
        raise ConfigError(f"{where}: unknown key '{prefix}{unknown[0]}' (allowed here: {allowed})")
    kwargs: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for name, f in fields.items():
        meta: Param = f.metadata.get("param", Param())
        full = prefix + name
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{where}: missing value '{full}'")
            continue
        raw = table[name]
        tp = hints[name]
        if isinstance(raw, dict) and "value" in raw and not dataclasses.is_dataclass(tp) \
                and typing.get_origin(tp) is not dict:
            extra = set(raw) - {"value", "source", "unit"}
            if extra:
                raise ConfigError(f"{where}: unknown key '{full}.{sorted(extra)[0]}' (allowed: value, source, unit)")
            if "unit" in raw and meta.unit and raw["unit"] != meta.unit:
                raise ConfigError(f"{where}: '{full}' has unit {raw['unit']!r}; expected {meta.unit!r}")
            if "source" in raw:
                sources[name] = str(raw["source"])
            raw = raw["value"]
        kwargs[name] = _convert(raw, tp, full, where, meta)
    obj = cls(**kwargs)
    object.__setattr__(obj, _SOURCES_ATTR, sources) if dataclasses.is_dataclass(obj) else None
    post = getattr(obj, "validate", None)
    if callable(post):
        post(where)
    return obj


def section_sources(obj) -> dict[str, str]:
    """The ``source`` strings given in the file for the fields of a built section."""
    return dict(getattr(obj, _SOURCES_ATTR, {}))
