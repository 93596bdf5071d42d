"""What every experiment shares: its declaration file, its lifecycle, its result.

An experiment is a class with

- ``name`` and a ``Params`` dataclass (typed parameters with units and bounds),
- :meth:`Experiment.validate` (refuses bad input before anything is created),
- :meth:`Experiment.execute` (drives the backend through a :class:`Session`),
- :meth:`Experiment.analyse` (metrics and checks from the *record*),
- :meth:`Experiment.figures` (PNG figures from the *record*; ``pncli plot`` calls the same).

The runner (:mod:`pncli.experiments.runner`) owns start-up, the tick loop and the
shut-down in a ``finally`` that vents the valves.

The experiment file has three tables: ``[parameters]`` (the ``Params``), ``[reference]``
(the paper's values, free-form, for the report) and ``[checks]`` (thresholds, typed by the
experiment's ``Checks`` dataclass like ``[parameters]`` by ``Params``).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from pncli.config.schema import build, load_toml, param
from pncli.errors import ConfigError, PncliError

__all__ = ["Experiment", "ExperimentFile", "Check", "LinkChecks", "NoChecks", "load_experiment_file",
           "experiment_file_of_record", "experiments_dir"]


def experiments_dir() -> Path:
    """The experiment files shipped with the package (``pncli/data/experiments``).

    They are package data, so an installed pncli finds them from any folder; the
    clone's top-level ``experiments/`` is a symbolic link to this folder (one copy).
    """
    return Path(str(resources.files("pncli") / "data" / "experiments"))


@dataclass(frozen=True)
class Check:
    """One pass/fail check of a run (``value`` against ``limit`` with ``op``)."""

    name: str
    value: float
    limit: float
    op: str = "<"

    @property
    def passed(self) -> bool:
        v = self.value
        if v is None or not np.isfinite(v):
            return False
        return {"<": v < self.limit, "<=": v <= self.limit, ">": v > self.limit,
                ">=": v >= self.limit}[self.op]

    def to_dict(self) -> dict:
        return {"name": self.name, "value": None if self.value is None else float(self.value),
                "limit": float(self.limit), "op": self.op, "passed": bool(self.passed)}


@dataclass
class ExperimentFile:
    """A loaded experiment file: its ``[parameters]`` and ``[checks]`` typed (``Params``, ``Checks``)."""

    path: Path
    raw: dict
    params: object
    reference: dict
    checks: object
    text: str = ""


def load_experiment_file(path: Path, params_cls, overrides: dict | None = None,
                         checks_cls: type | None = None) -> ExperimentFile:
    """Load ``path``; ``overrides`` (dotted names under ``parameters``) replace file values.

    ``checks_cls`` (the experiment's ``Checks`` dataclass; default :class:`NoChecks`, the
    link checks only) types the ``[checks]`` table like ``[parameters]``: an unknown key (a
    typo) or a missing threshold is an error, and the threshold's one value is the file's.
    ``ExperimentFile.checks`` is the built ``Checks`` object (attributes, not keys).
    """
    raw = load_toml(path)
    where = str(path)
    unknown = set(raw) - {"parameters", "reference", "checks", "experiment"}
    if unknown:
        raise ConfigError(f"{where}: unknown table '{sorted(unknown)[0]}' (allowed: experiment, parameters, reference, checks)")
    table = dict(raw.get("parameters", {}))
    for k, v in (overrides or {}).items():
        table[k] = v
    params = build(params_cls, table, where, prefix="parameters.")
    checks = build(checks_cls or NoChecks, raw.get("checks", {}), where, prefix="checks.")
    return ExperimentFile(path=Path(path), raw=raw, params=params, reference=raw.get("reference", {}),
                          checks=checks, text=Path(path).read_text(encoding="utf-8"))


def experiment_file_of_record(exp_cls, path: Path, metadata: dict, text: str) -> ExperimentFile:
    """The :class:`ExperimentFile` of a recorded run, rebuilt from the record alone.

    ``metadata`` is the record's metadata (its ``experiment`` entry holds the run's complete
    parameters and checks), ``text`` the attached ``experiment.toml``.  Both tables are
    typed as when the run started; a record whose tables no longer fit the experiment (of
    another pncli version) is a :class:`~pncli.errors.PncliError`.
    """
    raw = tomllib.loads(text) if text else {}
    recorded = metadata.get("experiment", {})
    try:
        params = build(exp_cls.Params, recorded.get("parameters", {}), str(path), "parameters.")
        checks = build(exp_cls.Checks, recorded.get("checks", raw.get("checks", {})), str(path), "checks.")
    except (TypeError, ConfigError) as exc:  # a record of another pncli version
        raise PncliError(f"{path}: cannot rebuild the experiment's parameters and checks ({exc})") from None
    return ExperimentFile(path=Path(path), raw=raw, params=params, reference=raw.get("reference", {}),
                          checks=checks, text=text)


@dataclass(frozen=True)
class LinkChecks:
    """The link-quality checks of a run on hardware (:mod:`pncli.experiments.link`); every
    experiment's ``[checks]`` has them (a simulated run has no link and does not check them)."""

    link_not_applied_pct: float = param(unit="%", min=0.0, max=100.0,
                                        help="commands the device did not apply when due, % of ticks")
    link_late_pct: float = param(unit="%", min=0.0, max=100.0, help="late commands, % of commands")
    link_frames_lost_pct: float = param(unit="%", min=0.0, max=100.0, help="lost frames, % of frames")
    link_duplicates_pct: float = param(unit="%", min=0.0, max=100.0, help="duplicated frames, % of frames")
    link_reconnects: float = param(unit="1", min=0.0, max=1e6, help="reconnections (the rig vented meanwhile)")
    link_rearms: float = param(unit="1", min=0.0, max=1e6, help="re-arms after a watchdog trip")


@dataclass(frozen=True)
class NoChecks(LinkChecks):
    """An experiment without checks of its own: its ``[checks]`` table holds the link checks only."""


class Experiment:
    """Base class of experiments (see the module docstring).

    Every hook the runner, ``pncli plot``, ``pncli compare`` and ``pncli sweep`` call is
    declared here with its default; an experiment overrides what it has.
    """

    name: str = ""
    title: str = ""
    Params: type = object
    #: whether the run uses a link-impedance calibration (``--calibration``, the preset's own, or Eq. 4)
    uses_calibration: bool = False
    #: The ``[checks]`` thresholds (a dataclass of :func:`~pncli.config.schema.param`).
    Checks: type = NoChecks
    #: Why the experiment needs a backend that pushes on the rig
    #: (:class:`~pncli.backends.base.PushCapable`, the simulator); "" runs on any backend.
    #: The runner refuses it on a backend without the capability (exit 2, nothing created).
    needs_pushing: str = ""
    #: The metrics ``pncli sweep`` plots against the swept parameters (() : every numeric one).
    sweep_metrics: tuple[str, ...] = ()
    #: Whether :meth:`figures` overlays further runs (``others``; ``pncli compare``).
    overlays: bool = False

    def __init__(self, file: ExperimentFile):
        self.file = file
        self.p = file.params

    # lifecycle hooks --------------------------------------------------------------
    def validate(self, ctx) -> None:
        """Refuse bad parameters (raise PncliError) before the run folder exists."""

    def total_ticks(self) -> int:
        """The run's length in device ticks (0: not known ahead; no progress total, no length check)."""
        return 0

    def setup(self, ctx) -> None:
        """Put external forces and the controller in their initial state."""

    def execute(self, session) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def analyse(self, reader) -> tuple[dict, list[Check]]:
        return {}, []

    def figures(self, reader, out_dir: Path, others=(), label: str | None = None) -> list[Path]:
        """The experiment's figures from the record ``reader``, written in ``out_dir``.

        ``others`` (``[(label, reader)]``) are further runs to overlay and ``label`` names this
        one; only an experiment with :attr:`overlays` draws them, the others ignore them.
        """
        return []
