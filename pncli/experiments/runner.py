"""The run contract shared by every ``pncli run``.

Start-up (load and check every file; nothing is created on bad input), execute (the
experiment drives the backend), shut-down in a ``finally`` that vents the valves and
finalises the record whatever happened.  Each run gets its own folder under ``logs/``
with ``record.mcap``, the figures and ``summary.json``::

    {"experiment", "backend", "log", "figures": [...], "metrics": {...},
     "checks": [{"name", "value", "limit", "passed"}], "status", "reason", ...}

Start-up is :mod:`pncli.experiments.prepare` (:func:`prepare_run`, whose names this module
re-exports); the run itself, its shut-down and its summary are here.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from pncli import __version__
from pncli.backends.base import SAFE_DUTIES, LinkLost
from pncli.backends.serial import open_serial_backend
from pncli.backends.sim import SimBackend
from pncli.control.position import PositionController
from pncli.errors import PncliError, RunAborted, RunFault, exit_code_of, interrupt_behind
from pncli.experiments.link import link_checks
from pncli.experiments.prepare import (
    MAX_RUN_S, PreparedRun, RunContext, RunOptions, git_revision, new_run_dir, prepare_run,
)
from pncli.experiments.session import Session
from pncli.experiments.signals import interrupt_reason, terminate_as_interrupt
from pncli.recorder import Recorder, open_record
from pncli.recorder.metadata import provenance
from pncli.validate import atomic_write_text, claim_new_dir, claim_run_dir, is_disk_full

__all__ = ["RunOptions", "RunContext", "PreparedRun", "prepare_run", "run_experiment", "new_run_dir", "git_revision",
           "MAX_RUN_S"]


def _open_viewer(opts: RunOptions, rig, geometry, name: str):
    """The run's live view (:class:`pncli.recorder.live.LiveView`), or None when none is asked."""
    asked = [o for o in ("view", "view_connect", "view_save") if getattr(opts, o)]
    if not asked:
        return None
    if len(asked) > 1:
        raise PncliError("use only one of --view, --view-connect, --view-save")
    from pncli.recorder.live import open_live_view  # rerun (~2 s): only with --view
    from pncli.recorder.scene import Geometry  # with --view only
    geom = Geometry(geometry.base + [0, 0, geometry.centre_height_m], geometry.plat, geometry.centre_height_m,
                    float(rig.platform.shell_radius_m), np.zeros(3))
    try:
        return open_live_view(spawn=opts.view, connect=opts.view_connect, save=opts.view_save, geometry=geom,
                              name=f"{name} {opts.backend} (live)")
    except (RuntimeError, OSError, ValueError) as exc:
        raise PncliError(f"live view: {' '.join(str(exc).split())}") from None


def _make_backend(opts: RunOptions, rig):
    if opts.backend == "sim":
        return SimBackend(rig, seed=opts.seed, initial="vented")
    if opts.backend == "serial":
        if not opts.port:
            raise PncliError("--backend serial needs --port (a device path or socket://host:port)")
        return open_serial_backend(opts.port, opts.sensor_calibration)
    raise PncliError(f"unknown backend {opts.backend!r}; allowed: sim, serial")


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


def _claim(opts: RunOptions, name: str):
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
                       "reference": efile.reference, "checks": dataclasses.asdict(efile.checks)},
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
    total = exp.total_ticks()
    bar = progress_factory(total) if (progress_factory and opts.progress) else None
    try:
        session = Session(backend, controller, rec, progress=bar.update if bar else None,
                          stroke_m=rig.cylinder.stroke_m, viewer=viewer)
        ctx.session = session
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
        interrupt = interrupt_behind(exc)
        if interrupt is not None:       # the interrupt arrived as a compiled call returned
            status, reason = "interrupted", interrupt_reason(interrupt)
        elif rec.write_failure:   # the bug is a consequence of the failed write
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
    except KeyboardInterrupt as exc:   # Ctrl-C while analysing: the record is whole, its metrics are not
        status, reason = "interrupted", (f"{interrupt_reason(exc)} during the analysis: the run is recorded whole, "
                                         f"without its metrics and checks")
        metrics, checks = {}, []
    except Exception as exc:  # noqa: BLE001
        if status == "completed":
            status, reason = "aborted", f"analysis failed: {type(exc).__name__}: {exc}"
    link = backend.link_metrics()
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
    try:
        timing = backend.timing()
    except Exception:  # noqa: BLE001
        timing = None
    if timing is not None:
        summary["timing"] = timing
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
        try:
            if status == "completed" and reader is not None and opts.figures:
                # the same messages the analysis read: the figures need no second pass over the file
                from pncli.plotting.style import output  # matplotlib (slow to import): on the first figure
                with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"), \
                        output(opts.fig_format, opts.dpi):
                    warnings.simplefilter("ignore", RuntimeWarning)
                    figs = [str(p) for p in exp.figures(reader, run_dir)]
        except KeyboardInterrupt as exc:   # Ctrl-C while drawing: the run and its record are complete
            summary["status"] = "interrupted"
            summary["reason"] = (f"{interrupt_reason(exc)} while drawing the figures: the run and its record are "
                                 f"complete (`pncli plot {rec_path}` draws them)")
            summary["exit_code"] = exit_code_of(summary)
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
    text = json.dumps(_finite(json.loads(json.dumps(summary, default=_json_default))), indent=2)
    atomic_write_text(Path(run_dir) / "summary.json", text + "\n")
