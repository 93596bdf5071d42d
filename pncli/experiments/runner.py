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
import math
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pncli import __version__
from pncli.backends.base import SAFE_DUTIES, LinkLost
from pncli.config.presets import resolve_rig
from pncli.control.params import ControllerParams, load_controller
from pncli.control.position import PositionController
from pncli.errors import PncliError, RunAborted, exit_code_of
from pncli.experiments.base import experiments_dir, load_experiment_file
from pncli.experiments.link import link_checks
from pncli.experiments.session import Session
from pncli.experiments.signals import interrupt_reason, terminate_as_interrupt
from pncli.kinematics.geometry import StewartGeometry
from pncli.plant.params import load_rig

__all__ = ["RunOptions", "RunContext", "PreparedRun", "prepare_run", "run_experiment", "new_run_dir", "git_revision",
           "MAX_RUN_S"]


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
def _finite(obj):
    """``obj`` with NaN and infinities replaced by None (valid JSON; a NaN metric is "none")."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)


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


def prepare_run(exp_cls, opts: RunOptions, check_out: bool = True) -> PreparedRun:
    """Load and check every input of a run (files, parameters, the output folder).

    Raises :class:`PncliError` (exit 2) on bad input; creates nothing.  ``pncli sweep``
    calls it for every point before its cluster starts.
    """
    from pncli.validate import check_output_dir, read_input_text
    if opts.backend not in ("sim", "serial"):
        raise PncliError(f"unknown backend {opts.backend!r}; allowed: sim, serial")
    if opts.backend == "serial" and not opts.port:
        raise PncliError("--backend serial needs --port (a device path or socket://host:port)")
    if check_out and opts.out is not None:
        check_output_dir(opts.out, "--out", force=opts.force)
    cfg_path = Path(opts.config) if opts.config else experiments_dir() / f"{exp_cls.name}.toml"
    efile = load_experiment_file(cfg_path, exp_cls.Params, opts.overrides, getattr(exp_cls, "Checks", None))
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
        from pncli.config.schema import load_toml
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
    exp.validate(ctx)   # bad input stops here: nothing created yet
    if opts.backend == "serial" and not getattr(exp_cls, "serial_ok", True):
        raise PncliError(f"{exp_cls.name} runs on the simulated rig only (--backend sim): "
                         f"{getattr(exp_cls, 'serial_reason', 'it needs the simulator')}")
    total = exp.total_ticks() if hasattr(exp, "total_ticks") else 0
    max_ticks = int(round(MAX_RUN_S / cp.period_s))
    if total > max_ticks:
        raise PncliError(f"{exp_cls.name}: the run would last {total * cp.period_s:.4g} s of device time; "
                         f"at most {MAX_RUN_S:g} s (shorten the phases in {cfg_path})")
    foxglove_at = _host_port(opts.foxglove_server) if opts.foxglove_server else None
    return PreparedRun(exp=exp, ctx=ctx, efile=efile, cfg_path=cfg_path, rig_path=rig_path,
                       cp_path=cp_path, attachments=attachments, foxglove_at=foxglove_at)


#: The longest run pncli starts, s of device time (an hour: the longest experiment takes minutes).
MAX_RUN_S = 3600.0


def _claim(opts: RunOptions, name: str):
    from pncli.validate import claim_new_dir, claim_run_dir
    if opts.out is not None:
        return claim_run_dir(opts.out, "--out", force=opts.force)
    return claim_new_dir(opts.logs_dir, name)


def run_experiment(exp_cls, opts: RunOptions, progress_factory=None) -> dict:
    """Run one experiment under the run contract; return its summary dict.

    ``progress_factory(total_ticks) -> context manager with .update(n)`` shows progress.
    Bad input, an output folder another run owns, a device that cannot be reached:
    :class:`PncliError` before anything exists.  A full disk: :class:`RunFault` after
    the record is left as complete as the disk allowed.  SIGTERM and SIGHUP stop the run
    as Ctrl-C does (:mod:`pncli.experiments.signals`).
    """
    with terminate_as_interrupt() as term:
        return _run_experiment(exp_cls, opts, progress_factory, term)


def _run_experiment(exp_cls, opts: RunOptions, progress_factory, term) -> dict:
    prep = prepare_run(exp_cls, opts)
    ctx = prep.ctx
    backend = _make_backend(opts, ctx.rig)
    try:
        backend.connect()   # a port that cannot be opened or does not answer: exit 2, no folder
    except BaseException as exc:
        try:
            backend.disconnect()
        except Exception:  # noqa: BLE001
            pass
        if isinstance(exc, LinkLost):
            raise PncliError(f"{opts.port}: {exc} (while connecting)") from None
        raise
    try:
        prep.viewer = _open_viewer(opts, ctx.rig, ctx.geometry, exp_cls.name)
        lock = _claim(opts, exp_cls.name)
    except BaseException:
        backend.disconnect()
        if prep.viewer is not None:
            prep.viewer.close()
        raise
    run_dir = lock.folder
    ctx.run_dir = run_dir
    ctx.backend = backend
    try:
        return _run_in(prep, backend, run_dir, lock, progress_factory, term)
    finally:
        lock.release()


def _run_in(prep: PreparedRun, backend, run_dir: Path, lock, progress_factory, term) -> dict:
    from pncli.recorder import Recorder, open_record
    from pncli.errors import RunFault
    from pncli.validate import is_disk_full
    from pncli.recorder.metadata import provenance
    exp, ctx, efile, cfg_path = prep.exp, prep.ctx, prep.efile, prep.cfg_path
    opts, rig, cp, geometry = ctx.opts, ctx.rig, ctx.cp, ctx.geometry
    foxglove_at, viewer = prep.foxglove_at, prep.viewer
    exp_cls = type(exp)
    started = _dt.datetime.now(_dt.timezone.utc)
    meta = {
        "run": {"experiment": exp_cls.name, "backend": opts.backend, "seed": opts.seed,
                "rig_preset": ctx.rig_label, "calibration_origin": ctx.calibration_origin,
                "port": opts.port or "", "pncli_version": __version__, "git_revision": git_revision(),
                "start_utc": started.isoformat(timespec="seconds"), "experiment_file": str(cfg_path),
                "rig_file": str(prep.rig_path), **provenance()},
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
    rec_path = run_dir / "record.mcap"
    try:
        rec = Recorder(rec_path, meta, prep.attachments, centre_height_m=geometry.centre_height_m)
    except (OSError, RuntimeError) as exc:
        backend.disconnect()
        _remove_quiet(rec_path)
        lock.abandon()
        # nothing ran: an output that cannot be written, like a folder that cannot be (exit 2)
        raise PncliError(f"cannot write the record in {run_dir}: {_io_reason(exc)}; nothing was run") from None
    if rec.write_failure:
        backend.disconnect()
        try:
            rec.finish(status="aborted", reason=f"record write failed: {rec.write_failure}")
        except Exception:  # noqa: BLE001
            pass
        _remove_quiet(rec_path)
        lock.abandon()
        raise PncliError(f"cannot write the record in {run_dir}: {rec.write_failure}; nothing was run")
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
            exp.setup(ctx)
            exp.execute(ctx)
        finally:
            try:
                backend.send_action(SAFE_DUTIES)
            except Exception:  # noqa: BLE001 - venting is best effort on a dead link
                pass
            try:
                backend.disconnect()   # vents every valve
            except Exception:  # noqa: BLE001
                pass
    except RunAborted as exc:           # a safety stop (stroke, divergence, device fault)
        status, reason = "aborted", str(exc)
    except LinkLost as exc:
        status, reason = "aborted", f"link lost: {exc}"
    except KeyboardInterrupt as exc:    # Ctrl-C, SIGTERM, SIGHUP
        status, reason = "interrupted", interrupt_reason(exc)
    except PncliError as exc:
        status, reason = "aborted", str(exc)
    except Exception as exc:  # a bug: still finalise the record, then re-raise
        if rec.write_failure:   # the bug is a consequence of the failed write
            status, reason = "aborted", f"record write failed: {rec.write_failure}"
        else:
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
        if viewer is not None:
            try:
                viewer.close()
                ctx.notes["live_view"] = viewer.stats()
            except Exception as exc:  # noqa: BLE001 - the viewer went away: the run still counts
                print(f"warning: live view: {exc}", file=sys.stderr)
    wall = time.perf_counter() - wall0
    t_end = ctx.session.t_s if ctx.session else 0.0
    if rec.write_failure:
        return _finish_after_write_failure(rec, run_dir, rec_path, exp_cls.name, opts, t_end)
    if ctx.session is not None:
        ctx.session.write_events()           # device events of the last moments (refused ARM, trip, ...)
    if reason:
        rec.event(t_end, f"{status}: {reason}")
    rec.flush()
    metrics, checks = {}, []
    reader = None
    try:
        reader = open_record(rec_path)  # every message is in complete chunks after the flush
        with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
            # a run without the data a metric needs gives NaN (a failed check), not warnings
            warnings.simplefilter("ignore", RuntimeWarning)
            metrics, checks = exp.analyse(reader) if status == "completed" else ({}, [])
    except Exception as exc:  # noqa: BLE001
        if status == "completed":
            status, reason = "aborted", f"analysis failed: {type(exc).__name__}: {exc}"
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
        "seed": opts.seed,
        "start_utc": started.isoformat(timespec="seconds"),
        "wall_s": round(wall, 3),
        "wall_control_s": round(ctx.session.wall_control_s, 3) if ctx.session else None,
        "simulated_s": round(t_end, 3),
        "all_checks_passed": bool(checks) and all(c.passed for c in checks),
        "rig_preset": ctx.rig_label,
    }
    if exp.uses_calibration:
        summary["calibration_origin"] = ctx.calibration_origin
        if ctx.calibration_origin == "model":
            summary.setdefault("warnings", []).append(
                "no identified calibration: the link impedance is Eq. 17 fitted to Eq. 4 of the controller, "
                "which is right only if the rig is the controller's nominal model; run `pncli identify --save "
                "cal.toml` and pass --calibration cal.toml")
    if hasattr(backend, "timing"):
        try:
            summary["timing"] = backend.timing()
        except Exception:  # noqa: BLE001
            pass
    if link is not None:
        summary["link"] = link
        summary["device_events"] = ctx.session.device_events if ctx.session else []
    summary.update(ctx.notes)
    summary["exit_code"] = exit_code_of(summary)
    try:
        rec.finish(_finite(json.loads(json.dumps(summary, default=_json_default))), status=status, reason=reason)
    except Exception:  # noqa: BLE001 - the disk filled while finishing
        if not rec.write_failure:
            raise
    if rec.write_failure:
        return _finish_after_write_failure(rec, run_dir, rec_path, exp_cls.name, opts, t_end)
    figs = []
    try:
        if status == "completed" and reader is not None and opts.figures:
            # the same messages the analysis read: the figures need no second pass over the file
            from pncli.plotting.style import output
            with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"), \
                    output(opts.fig_format, opts.dpi):
                warnings.simplefilter("ignore", RuntimeWarning)
                figs = [str(p) for p in exp.figures(reader, run_dir)]
        summary["figures"] = figs
        _write_summary(run_dir, summary)
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        raise RunFault(f"{run_dir}: disk full after the run ({_io_reason(exc)}): the record {rec_path} is "
                       f"finalised with its summary ({status}); summary.json or a figure is missing "
                       "(`pncli plot` redraws the figures)") from None
    return _finite(json.loads(json.dumps(summary, default=_json_default)))


def _io_reason(exc: BaseException) -> str:
    if isinstance(exc, OSError):
        return f"{exc.strerror or exc} (errno {exc.errno})" if exc.errno else str(exc)
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def _remove_quiet(p: Path) -> None:
    try:
        Path(p).unlink()
    except OSError:
        pass


def _finish_after_write_failure(rec, run_dir: Path, rec_path: Path, name: str, opts, t_end: float):
    """The record could not be written (a full disk): the run stopped at the first failure."""
    from pncli.errors import RunFault
    try:
        rec.finish(status="aborted", reason=f"record write failed: {rec.write_failure}")
    except Exception:  # noqa: BLE001 - the writer has failed: the file stays as written
        pass
    try:
        _write_summary(run_dir, {"experiment": name, "backend": opts.backend, "log": str(run_dir),
                                 "record": str(rec_path), "status": "aborted",
                                 "reason": f"record write failed: {rec.write_failure}", "figures": [],
                                 "metrics": {}, "checks": [], "simulated_s": round(t_end, 3)})
    except OSError:
        pass
    raise RunFault(f"writing the record failed ({rec.write_failure}): the run stopped at t = {t_end:.2f} s, "
                   f"valves vented; {rec_path} holds what was written; `pncli logs recover {rec_path} "
                   "--out FILE` makes it whole (on a disk with room)")


def _write_summary(run_dir: Path, summary: dict) -> None:
    """``summary.json``, written atomically (a full disk leaves none, never a truncated one)."""
    from pncli.validate import atomic_write_text
    text = json.dumps(_finite(json.loads(json.dumps(summary, default=_json_default))), indent=2)
    atomic_write_text(Path(run_dir) / "summary.json", text + "\n")
