"""Rig presets: a rig file, the controller tuned for it and the calibration identified on it.

A preset is named by ``--rig NAME`` on every command that takes ``--rig``; ``--rig PATH``
names a rig file of one's own instead.  The packaged presets live in
``pncli/data/rigs/``:

- ``paper`` (the default): the rig whose link behaves like the paper's, its unknown
  parameters inferred from the paper's own measurements (``shared/notes/paper-rig.md``,
  docs/identify.md); every value names its source.
- ``light``: the light, seal-dominated rig of sourced datasheet values, kept as the
  contrast that shows why such a link cannot display the paper's numbers.

Each preset is three files: ``NAME.toml`` (rig), ``NAME-controller.toml`` (the Fig. 3
controller for it) and ``NAME-calibration.toml`` (``pncli identify --rig NAME --save``
on the simulator, seed 0; ``tests/test_presets.py`` fails when it is stale).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from pncli.errors import ConfigError

__all__ = ["PRESETS", "DEFAULT_PRESET", "RigChoice", "preset_paths", "resolve_rig", "rigs_dir"]

PRESETS = ("paper", "light")
DEFAULT_PRESET = "paper"


def rigs_dir() -> Path:
    return Path(str(resources.files("pncli") / "data" / "rigs"))


@dataclass(frozen=True)
class RigChoice:
    """What ``--rig`` resolved to.

    ``preset`` is the preset's name, or ``None`` for a rig file given by path;
    ``controller`` the controller file to use when ``--controller`` is not given;
    ``calibration`` the preset's shipped calibration (``None`` for a rig file).
    """

    label: str
    preset: str | None
    rig: Path
    controller: Path
    calibration: Path | None


def preset_paths(name: str = DEFAULT_PRESET) -> RigChoice:
    """The files of packaged preset ``name``."""
    if name not in PRESETS:
        raise ConfigError(f"unknown rig preset {name!r}; allowed: {', '.join(PRESETS)} or a rig file path")
    d = rigs_dir()
    cal = d / f"{name}-calibration.toml"
    return RigChoice(label=name, preset=name, rig=d / f"{name}.toml", controller=d / f"{name}-controller.toml",
                     calibration=cal if cal.is_file() else None)


def resolve_rig(value: str | Path | None) -> RigChoice:
    """Resolve a ``--rig`` value: ``None`` (the default preset), a preset name, or a path.

    A path must name an existing file; it runs with the default preset's controller and no
    shipped calibration.  A value that is neither is a :class:`ConfigError` naming both kinds.
    """
    if value is None:
        return preset_paths(DEFAULT_PRESET)
    s = str(value)
    if s in PRESETS:
        return preset_paths(s)
    p = Path(s)
    if not p.is_file():
        raise ConfigError(f"--rig {s!r}: no such file, and not a preset (allowed: {', '.join(PRESETS)} "
                          "or the path of a rig file)")
    d = preset_paths(DEFAULT_PRESET)
    return RigChoice(label=str(p), preset=None, rig=p, controller=d.controller, calibration=None)
