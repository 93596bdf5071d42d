"""Start-up of a run: its options, its context, and every input loaded and checked before anything exists.

:func:`prepare_run` is the first part of the run contract of
:mod:`pncli.experiments.runner`: it reads the rig, the controller, the experiment file and
the calibration (:func:`choose_calibration`), checks the output folder, and builds the
experiment with its :class:`RunContext`.  Bad input raises :class:`~pncli.errors.PncliError`
(exit 2) and creates nothing; ``pncli sweep`` and ``pncli run all`` call it for every run
before any starts.
"""

from __future__ import annotations

import datetime as _dt
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from pncli.backends.base import can_push
from pncli.backends.serial.host import SerialBackend
from pncli.backends.sim import SimBackend
from pncli.config.presets import resolve_rig
from pncli.config.schema import load_toml
from pncli.control.params import ControllerParams, load_controller
from pncli.errors import PncliError
from pncli.experiments.base import experiments_dir, load_experiment_file
from pncli.experiments.session import Session
from pncli.kinematics.geometry import StewartGeometry
from pncli.plant.params import load_rig
from pncli.validate import check_output_dir, read_input_text

__all__ = ["RunOptions", "RunContext", "PreparedRun", "prepare_run", "choose_calibration", "new_run_dir",
           "git_revision", "MAX_RUN_S"]


@dataclass
class RunOptions:
    """Options every ``pncli run`` accepts."""

    experiment: str
    config: Path | None = None
    overrides: dict = field(default_factory=dict)
    backend: str = "sim"
    port: str | None = None
    seed: int = 0
    out: Path | None = None
    rig: Path | None = None
    controller: Path | None = None
    calibration: Path | None = None
    sensor_calibration: Path | None = None
    logs_dir: Path = Path("logs")
    progress: bool = True
    force: bool = False
    fig_format: str = "png"
    dpi: float | None = None
    view: bool = False
    view_connect: str | None = None
    view_save: str | None = None
    foxglove_server: str | None = None
    #: Draw the run's figures (sweep points do not, unless asked).
    figures: bool = True


@dataclass
class RunContext:
    """Everything an experiment may use while it runs."""

    opts: RunOptions
    rig: object
    cp: ControllerParams
    geometry: StewartGeometry
    backend: object = None
    session: Session | None = None
    run_dir: Path | None = None
    calibration: dict | None = None
    calibration_path: Path | None = None
    calibration_origin: str = "model"
    rig_label: str = ""
    notes: dict = field(default_factory=dict)


def git_revision() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=2)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def new_run_dir(logs_dir: Path, name: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(logs_dir) / f"{stamp}-{name}"
    p, i = base, 1
    while p.exists():
        i += 1
        p = Path(f"{base}-{i}")
    return p


def _host_port(text: str) -> tuple[str, int]:
    """``"[HOST:]PORT"`` -> ``(host, port)`` (host default 127.0.0.1)."""
    host, sep, port = str(text).rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise PncliError(f"--foxglove must be [HOST:]PORT with a port 1..65535, got {text!r}")
    return (host if sep and host else "127.0.0.1"), int(port)


def choose_calibration(opts: RunOptions, choice) -> tuple[Path | None, str]:
    """The one rule for a run's link impedance (docs/identify.md, "Which calibration a run uses").

    ``--calibration FILE`` wins (``"file"``).  Otherwise a simulated run on a packaged preset
    with the preset's own controller uses the calibration identified on that preset and shipped
    with it (``"preset"``).  Anything else, a serial rig above all, falls back to Eq. 4 of the
    controller (``"model"``), and the summary warns.
    """
    if opts.calibration:
        return Path(opts.calibration), "file"
    if opts.backend == "sim" and choice.preset is not None and choice.calibration is not None \
            and not opts.controller:
        return choice.calibration, "preset"
    return None, "model"


@dataclass
class PreparedRun:
    """A run whose every input was checked (:func:`prepare_run`); nothing created yet."""

    exp: object
    ctx: RunContext
    efile: object
    cfg_path: Path
    rig_path: Path
    cp_path: Path
    attachments: dict
    foxglove_at: tuple | None = None   # (host, port) of a live Foxglove server, or None
    viewer: object = None              # the live view, opened once the device answered


def _backend_class(name: str) -> type:
    """The class of backend ``name`` (``sim``, ``serial``), to ask what it can do before one exists."""
    if name == "sim":
        return SimBackend
    if name == "serial":
        return SerialBackend
    raise PncliError(f"unknown backend {name!r}; allowed: sim, serial")


def prepare_run(exp_cls, opts: RunOptions, check_out: bool = True) -> PreparedRun:
    """Load and check every input of a run (files, parameters, the output folder).

    Raises :class:`PncliError` (exit 2) on bad input; creates nothing.  ``pncli sweep``
    calls it for every point before its cluster starts.
    """
    if opts.backend not in ("sim", "serial"):
        raise PncliError(f"unknown backend {opts.backend!r}; allowed: sim, serial")
    if opts.backend == "serial" and not opts.port:
        raise PncliError("--backend serial needs --port (a device path or socket://host:port)")
    if check_out and opts.out is not None:
        check_output_dir(opts.out, "--out", force=opts.force)
    cfg_path = Path(opts.config) if opts.config else experiments_dir() / f"{exp_cls.name}.toml"
    efile = load_experiment_file(cfg_path, exp_cls.Params, opts.overrides, exp_cls.Checks)
    choice = resolve_rig(opts.rig)
    rig_path = choice.rig
    rig = load_rig(rig_path)
    cp_path = Path(opts.controller) if opts.controller else choice.controller
    cp = load_controller(cp_path)
    attachments = {"experiment.toml": efile.text, "rig.toml": read_input_text(rig_path, "--rig"),
                   "controller.toml": read_input_text(cp_path, "--controller")}
    if opts.calibration:
        # read (and check) here, whether or not the experiment uses it: nothing exists yet
        attachments["calibration.toml"] = read_input_text(opts.calibration, "--calibration")
        load_toml(opts.calibration)
    if opts.sensor_calibration:
        read_input_text(opts.sensor_calibration, "--sensor-calibration")
    geometry = StewartGeometry(rig.geometry, rig.cylinder.stroke_m)
    cal_path, cal_origin = choose_calibration(opts, choice)
    ctx = RunContext(opts=opts, rig=rig, cp=cp, geometry=geometry, calibration_path=cal_path,
                     calibration_origin=cal_origin, rig_label=choice.label)
    exp = exp_cls(efile)
    if cal_path is not None and exp.uses_calibration and "calibration.toml" not in attachments:
        attachments["calibration.toml"] = read_input_text(cal_path, "the preset's calibration")
    if exp_cls.needs_pushing and not can_push(_backend_class(opts.backend)):
        raise PncliError(f"{exp_cls.name} runs on the simulated rig only (--backend sim): {exp_cls.needs_pushing}")
    exp.validate(ctx)   # bad input stops here: nothing created yet
    total = exp.total_ticks()
    max_ticks = int(round(MAX_RUN_S / cp.period_s))
    if total > max_ticks:
        raise PncliError(f"{exp_cls.name}: the run would last {total * cp.period_s:.4g} s of device time; "
                         f"at most {MAX_RUN_S:g} s (shorten the phases in {cfg_path})")
    foxglove_at = _host_port(opts.foxglove_server) if opts.foxglove_server else None
    return PreparedRun(exp=exp, ctx=ctx, efile=efile, cfg_path=cfg_path, rig_path=rig_path,
                       cp_path=cp_path, attachments=attachments, foxglove_at=foxglove_at)


#: The longest run pncli starts, s of device time (an hour: the longest experiment takes minutes).
MAX_RUN_S = 3600.0
