"""The run contract shared by every ``pncli run``.

Start-up (load and check every file; nothing is created on bad input), execute (the
experiment drives the backend), shut-down in a ``finally`` that vents the valves and
finalises the record whatever happened.  Each run gets its own folder under ``logs/``
with ``record.mcap``, the figures and ``summary.json``::

    {"experiment", "backend", "log", "figures": [...], "metrics": {...},
     "checks": [{"name", "value", "limit", "passed"}], "status", "reason", ...}
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pncli import __version__
from pncli.backends.base import SAFE_DUTIES, LinkLost
from pncli.control.params import ControllerParams, load_controller, default_controller_path
from pncli.control.position import PositionController
from pncli.errors import PncliError, RunAborted
from pncli.experiments.base import experiments_dir, load_experiment_file
from pncli.experiments.link import link_checks
from pncli.experiments.session import Session
from pncli.experiments.signals import interrupt_reason, terminate_as_interrupt
from pncli.kinematics.geometry import StewartGeometry
from pncli.plant.params import load_rig, default_rig_path

__all__ = ["RunOptions", "RunContext", "run_experiment", "new_run_dir", "git_revision"]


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


def _make_backend(opts: RunOptions, rig):
    if opts.backend == "sim":
        from pncli.backends.sim import SimBackend
        return SimBackend(rig, seed=opts.seed, initial="vented")
    if opts.backend == "serial":
        if not opts.port:
            raise PncliError("--backend serial needs --port (a device path or socket://host:port)")
        try:
            from pncli.backends.serial import open_serial_backend
        except ImportError as exc:  # pragma: no cover
            raise PncliError(f"serial backend unavailable: {exc}") from None
        return open_serial_backend(opts.port, opts.sensor_calibration)
    raise PncliError(f"unknown backend {opts.backend!r}; allowed: sim, serial")


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)


def run_experiment(exp_cls, opts: RunOptions, progress_factory=None) -> dict:
    """Run one experiment under the run contract; return its summary dict.

    ``progress_factory(total_ticks) -> context manager with .update(n)`` shows progress.
    SIGTERM and SIGHUP stop the run as Ctrl-C does (:mod:`pncli.experiments.signals`).
    """
    with terminate_as_interrupt() as term:
        return _run_experiment(exp_cls, opts, progress_factory, term)


def _run_experiment(exp_cls, opts: RunOptions, progress_factory, term) -> dict:
    if opts.backend not in ("sim", "serial"):
        raise PncliError(f"unknown backend {opts.backend!r}; allowed: sim, serial")
    cfg_path = Path(opts.config) if opts.config else experiments_dir() / f"{exp_cls.name}.toml"
    efile = load_experiment_file(cfg_path, exp_cls.Params, opts.overrides)
    rig_path = Path(opts.rig) if opts.rig else default_rig_path()
    rig = load_rig(rig_path)
    cp_path = Path(opts.controller) if opts.controller else default_controller_path()
    cp = load_controller(cp_path)
    geometry = StewartGeometry(rig.geometry, rig.cylinder.stroke_m)
    ctx = RunContext(opts=opts, rig=rig, cp=cp, geometry=geometry)
    exp = exp_cls(efile)
    exp.validate(ctx)   # bad input stops here: nothing created yet
    cp = ctx.cp
    backend = _make_backend(opts, rig)
    run_dir = Path(opts.out) if opts.out else new_run_dir(opts.logs_dir, exp_cls.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    ctx.run_dir = run_dir
    ctx.backend = backend
    from pncli.recorder import Recorder, open_record

    started = _dt.datetime.now(_dt.timezone.utc)
    meta = {
        "run": {"experiment": exp_cls.name, "backend": opts.backend, "seed": opts.seed,
                "port": opts.port or "", "pncli_version": __version__, "git_revision": git_revision(),
                "start_utc": started.isoformat(timespec="seconds"), "experiment_file": str(cfg_path)},
        "experiment": {"name": exp_cls.name, "parameters": dataclasses.asdict(efile.params),
                       "reference": efile.reference, "checks": efile.checks},
        "rig": rig.to_dict(),
        "rig_sources": rig.sources(),
        "controller": dataclasses.asdict(cp),
        "geometry": {"base_joints_m": (geometry.base + [0, 0, geometry.centre_height_m]).tolist(),
                     "platform_joints_m": geometry.plat.tolist(),
                     "centre_height_m": geometry.centre_height_m,
                     "shell_radius_m": rig.platform.shell_radius_m,
                     "L0_m": geometry.L0.tolist(), "stroke_m": geometry.stroke_m,
                     "jtj_diag": np.diag(geometry.jtj()).tolist()},
        "backend": backend.describe(),
    }
    if ctx.calibration is not None:
        meta["calibration"] = ctx.calibration
    attachments = {"experiment.toml": efile.text, "rig.toml": Path(rig_path).read_text(),
                   "controller.toml": Path(cp_path).read_text()}
    if opts.calibration:
        attachments["calibration.toml"] = Path(opts.calibration).read_text()
    rec_path = run_dir / "record.mcap"
    rec = Recorder(rec_path, meta, attachments, centre_height_m=geometry.centre_height_m)
    controller = PositionController(cp, geometry)
    status, reason, exit_code = "completed", "", 0
    wall0 = time.perf_counter()
    total = exp.total_ticks() if hasattr(exp, "total_ticks") else 0
    bar = progress_factory(total) if (progress_factory and opts.progress) else None
    try:
        session = Session(backend, controller, rec, progress=bar.update if bar else None,
                          stroke_m=rig.cylinder.stroke_m)
        ctx.session = session
        try:
            with backend:
                exp.setup(ctx)
                exp.execute(ctx)
        finally:
            try:
                backend.send_action(SAFE_DUTIES)
            except Exception:  # noqa: BLE001 - venting is best effort on a dead link
                pass
    except RunAborted as exc:           # a safety stop (stroke, device fault)
        status, reason, exit_code = "aborted", str(exc), 3
    except LinkLost as exc:
        status, reason, exit_code = "aborted", f"link lost: {exc}", 3
    except KeyboardInterrupt as exc:    # Ctrl-C, SIGTERM, SIGHUP
        status, reason, exit_code = "interrupted", interrupt_reason(exc), 130
    except PncliError as exc:
        status, reason, exit_code = "aborted", str(exc), 2
    except Exception as exc:  # a bug: still finalise the record, then re-raise
        rec.event(0.0, f"aborted: {type(exc).__name__}: {exc}")
        rec.finish({"experiment": exp_cls.name, "backend": opts.backend}, status="aborted",
                   reason=f"{type(exc).__name__}: {exc}")
        _write_summary(run_dir, {"experiment": exp_cls.name, "backend": opts.backend,
                                 "log": str(run_dir), "status": "aborted",
                                 "reason": f"{type(exc).__name__}: {exc}", "figures": [],
                                 "metrics": {}, "checks": []})
        raise
    finally:
        term.hold()                     # a later signal must not cut the record short
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0
    if ctx.session is not None:
        ctx.session.write_events()           # device events of the last moments (refused ARM, trip, ...)
    if reason:
        rec.event(ctx.session.t_s if ctx.session else 0.0, f"{status}: {reason}")
    rec.flush()
    metrics, checks = {}, []
    reader = None
    try:
        reader = open_record(rec_path)  # every message is in complete chunks after the flush
        metrics, checks = exp.analyse(reader) if status == "completed" else ({}, [])
    except Exception as exc:  # noqa: BLE001
        if status == "completed":
            status, reason, exit_code = "aborted", f"analysis failed: {type(exc).__name__}: {exc}", 2
    link = backend.link_metrics() if hasattr(backend, "link_metrics") else None
    if link is not None and status == "completed":   # the link's metrics are summary["link"]
        checks = list(checks) + link_checks(link, efile.checks)
    summary = {
        "experiment": exp_cls.name,
        "backend": opts.backend,
        "log": str(run_dir),
        "record": str(rec_path),
        "figures": [],
        "metrics": metrics,
        "checks": [c.to_dict() for c in checks],
        "status": status,
        "reason": reason,
        "exit_code": exit_code,
        "seed": opts.seed,
        "start_utc": started.isoformat(timespec="seconds"),
        "wall_s": round(wall, 3),
        "wall_control_s": round(ctx.session.wall_control_s, 3) if ctx.session else None,
        "simulated_s": round(ctx.session.t_s, 3) if ctx.session else 0.0,
        "all_checks_passed": bool(checks) and all(c.passed for c in checks),
    }
    if hasattr(backend, "timing"):
        try:
            summary["timing"] = backend.timing()
        except Exception:  # noqa: BLE001
            pass
    if link is not None:
        summary["link"] = link
        summary["device_events"] = ctx.session.device_events if ctx.session else []
    summary.update(ctx.notes)
    rec.finish(json.loads(json.dumps(summary, default=_json_default)), status=status, reason=reason)
    figs = []
    if status == "completed" and reader is not None:
        # the same messages the analysis read: the figures need no second pass over the file
        figs = [str(p) for p in exp.figures(reader, run_dir)]
    summary["figures"] = figs
    _write_summary(run_dir, summary)
    return json.loads(json.dumps(summary, default=_json_default))


def _write_summary(run_dir: Path, summary: dict) -> None:
    (Path(run_dir) / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
