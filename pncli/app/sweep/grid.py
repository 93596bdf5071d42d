"""Sweep grids: ``NAME=1,2,5`` (a list) or ``NAME=1:8:0.5`` (start:stop:step, stop included)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass


from pncli.config.schema import load_toml
from pncli.errors import PncliError

__all__ = ["Grid", "parse_values", "parse_grid_arg", "resolve_name", "load_plan"]


def parse_values(text: str, name: str) -> list:
    """``"1,2,5"`` -> [1.0, 2.0, 5.0]; ``"1:8:0.5"`` -> 1, 1.5, ..., 8; strings kept as strings."""
    text = text.strip()
    if ":" in text:
        parts = text.split(":")
        try:
            a, b, c = (float(x) for x in parts) if len(parts) == 3 else (None, None, None)
        except ValueError:
            a = None
        if a is None or not all(math.isfinite(x) for x in (a, b, c)) or c <= 0 or b < a:
            raise PncliError(f"malformed range for {name}: {text!r}; use start:stop:step with step > 0 and stop >= start")
        n = int(math.floor((b - a) / c + 1e-9)) + 1
        if n > 10000:
            raise PncliError(f"range for {name} has {n} points; at most 10000")
        return [round(a + i * c, 12) for i in range(n)]
    vals = [v.strip() for v in text.split(",") if v.strip()]
    if not vals:
        raise PncliError(f"no values for {name}: {text!r}")
    out = []
    for v in vals:
        try:
            out.append(float(v))
        except ValueError:
            out.append(v)
    return out


def resolve_name(name: str, params_cls) -> str:
    """A parameter of ``params_cls`` by exact name, dotted name (``parameters.x``) or unique prefix."""
    fields = [f.name for f in dataclasses.fields(params_cls)]
    short = name.split(".", 1)[1] if name.startswith("parameters.") else name
    if short in fields:
        return short
    cands = [f for f in fields if f.startswith(short)]
    if len(cands) == 1:
        return cands[0]
    hint = f" (matches {', '.join(cands)})" if cands else ""
    raise PncliError(f"{name!r} is not a parameter of this experiment{hint}; allowed: {', '.join(fields)}")


def parse_grid_arg(arg: str) -> tuple[str, list]:
    if "=" not in arg:
        raise PncliError(f"--grid {arg!r}: use NAME=VALUES (a list 1,2,5 or a range 1:8:0.5)")
    name, values = arg.split("=", 1)
    return name.strip(), parse_values(values, name.strip())


@dataclass
class Grid:
    """The cartesian product of named value lists."""

    axes: dict  # name -> list of values

    def points(self) -> list[dict]:
        names = list(self.axes)
        return [dict(zip(names, combo)) for combo in itertools.product(*self.axes.values())]

    @staticmethod
    def point_id(point: dict) -> str:
        def fmt(v):
            return f"{v:g}" if isinstance(v, float) else str(v)
        return "_".join(f"{k}={fmt(v)}" for k, v in point.items()).replace("/", "-")


def load_plan(path) -> tuple[str, list[str]]:
    """A sweep plan file: ``[sweep] experiment = NAME`` and ``[grid] NAME = "VALUES"``."""
    raw = load_toml(path)
    exp = raw.get("sweep", {}).get("experiment")
    grid = raw.get("grid", {})
    if not isinstance(exp, str) or not isinstance(grid, dict) or not grid:
        raise PncliError(f"{path}: a sweep plan needs [sweep] experiment = NAME and a non-empty [grid] table")
    return exp, [f"{k}={v if isinstance(v, str) else ','.join(str(x) for x in v)}" for k, v in grid.items()]
