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
import sys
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
from pncli.experiments.session import Session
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
    fig_format: str = "png"
    dpi: float | None = None
    view: bool = False
    view_connect: str | None = None
    view_save: str | None = None
    foxglove_server: str | None = None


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


def _host_port(text: str) -> tuple[str, int]:
    """``"[HOST:]PORT"`` -> ``(host, port)`` (host default 127.0.0.1)."""
    host, sep, port = str(text).rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise PncliError(f"--foxglove must be [HOST:]PORT with a port 1..65535, got {text!r}")
    return (host if sep and host else "127.0.0.1"), int(port)


def _open_viewer(opts: RunOptions, rig, geometry, name: str):
    """The run's live view (:class:`pncli.recorder.live.LiveView`), or None when none is asked."""
    asked = [o for o in ("view", "view_connect", "view_save") if getattr(opts, o)]
    if not asked:
        return None
    if len(asked) > 1:
        raise PncliError("use only one of --view, --view-connect, --view-save")
    from pncli.recorder.live import open_live_view
    from pncli.recorder.scene import Geometry
    geom = Geometry(geometry.base + [0, 0, geometry.centre_height_m], geometry.plat, geometry.centre_height_m,
                    float(rig.platform.shell_radius_m), np.zeros(3))
    try:
        return open_live_view(spawn=opts.view, connect=opts.view_connect, save=opts.view_save, geometry=geom,
                              name=f"{name} {opts.backend} (live)")
    except (RuntimeError, OSError, ValueError) as exc:
        raise PncliError(f"live view: {' '.join(str(exc).split())}") from None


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
    """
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
    foxglove_at = _host_port(opts.foxglove_server) if opts.foxglove_server else None
    viewer = _open_viewer(opts, rig, geometry, exp_cls.name)
    backend = _make_backend(opts, rig)
    run_dir = Path(opts.out) if opts.out else new_run_dir(opts.logs_dir, exp_cls.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    ctx.run_dir = run_dir
    ctx.backend = backend
    from pncli.recorder import Recorder, open_record
    from pncli.recorder.metadata import provenance

    started = _dt.datetime.now(_dt.timezone.utc)
    meta = {
        "run": {"experiment": exp_cls.name, "backend": opts.backend, "seed": opts.seed,
                "port": opts.port or "", "pncli_version": __version__, "git_revision": git_revision(),
                "start_utc": started.isoformat(timespec="seconds"), "experiment_file": str(cfg_path),
                "rig_preset": Path(rig_path).stem, "rig_file": str(rig_path), **provenance()},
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
    if foxglove_at is not None:
        try:
            rec.serve(*foxglove_at)
        except Exception as exc:  # noqa: BLE001 - e.g. the port is taken
            print(f"warning: no Foxglove live server on {opts.foxglove_server}: {exc}", file=sys.stderr)
    if viewer is not None:
        rec.event_listeners.append(viewer.event)
    controller = PositionController(cp, geometry)
    status, reason = "completed", ""
    wall0 = time.perf_counter()
    total = exp.total_ticks() if hasattr(exp, "total_ticks") else 0
    bar = progress_factory(total) if (progress_factory and opts.progress) else None
    try:
        session = Session(backend, controller, rec, progress=bar.update if bar else None,
                          stroke_m=rig.cylinder.stroke_m)
        ctx.session = session
        session.viewer = viewer
        try:
            with backend:
                exp.setup(ctx)
                exp.execute(ctx)
        finally:
            try:
                backend.send_action(SAFE_DUTIES)
            except Exception:  # noqa: BLE001 - venting is best effort on a dead link
                pass
    except RunAborted as exc:
        status, reason = "aborted", str(exc)
    except LinkLost as exc:
        status, reason = "aborted", f"link lost: {exc}"
    except KeyboardInterrupt:
        status, reason = "interrupted", "interrupted by the user (Ctrl-C)"
    except PncliError as exc:
        status, reason = "aborted", str(exc)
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
        if bar is not None:
            bar.close()
        if viewer is not None:
            try:
                viewer.close()
                ctx.notes["live_view"] = viewer.stats()
            except Exception as exc:  # noqa: BLE001 - the viewer went away: the run still counts
                print(f"warning: live view: {exc}", file=sys.stderr)
    wall = time.perf_counter() - wall0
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
            status, reason = "aborted", f"analysis failed: {type(exc).__name__}: {exc}"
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
    summary.update(ctx.notes)
    rec.finish(json.loads(json.dumps(summary, default=_json_default)), status=status, reason=reason)
    figs = []
    if status == "completed" and reader is not None:
        # the same messages the analysis read: the figures need no second pass over the file
        from pncli.plotting.style import output
        with output(opts.fig_format, opts.dpi):
            figs = [str(p) for p in exp.figures(reader, run_dir)]
    summary["figures"] = figs
    _write_summary(run_dir, summary)
    return json.loads(json.dumps(summary, default=_json_default))


def _write_summary(run_dir: Path, summary: dict) -> None:
    (Path(run_dir) / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
