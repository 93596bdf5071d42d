"""Run every point of a sweep, each with its own record, on this machine or a Dask cluster.

Worker processes forked on this machine by default (one per core,
:class:`pncli.app.sweep.pool.RunPool`: nothing to start, where a local Dask cluster cost about
2 s a sweep), or an existing Dask scheduler (``--scheduler tcp://HOST:PORT``).  Each point runs the experiment
under the normal run contract in ``<sweep>/<point id>/``; a point whose folder already
holds a completed ``summary.json`` is skipped, so an interrupted sweep started again
resumes.  A failing point is recorded (status and reason), not fatal.  Results gather
into a pandas table saved as Parquet, with a figure.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from pncli.app.sweep.grid import Grid
from pncli.app.sweep.pool import RunPool
from pncli.errors import PncliError
from pncli.experiments.registry import get_experiment
from pncli.experiments.signals import Terminated
from pncli.experiments.runner import RunOptions, prepare_run, run_experiment
from pncli.validate import atomic_write_text, check_output_dir, claim_new_dir, claim_run_dir

__all__ = ["SweepResult", "PendingSweep", "run_sweep", "start_sweep", "run_point", "validate_points",
           "check_sweep_out"]


def validate_points(experiment: str, grid: Grid, seed: int = 0, config: str | None = None,
                    calibration: str | None = None, backend: str = "sim", rig: str | None = None) -> None:
    """Check every point of ``grid`` as its run would (schema, bounds, the experiment's
    own checks) before a cluster or a folder exists; :class:`PncliError` names the point."""
    cls = get_experiment(experiment)
    for pt in grid.points():
        try:
            prepare_run(cls, RunOptions(experiment, config=config, overrides=dict(pt), seed=seed,
                                        calibration=calibration, backend=backend, rig=rig, progress=False),
                        check_out=False)
        except PncliError as exc:
            where = ", ".join(f"{k}={v}" for k, v in pt.items())
            raise type(exc)(f"sweep point {where}: {exc}") from None


def check_sweep_out(out, experiment: str) -> Path:
    """A sweep's ``--out``: new, or the folder of an earlier sweep of ``experiment`` (resumed)."""
    p = check_output_dir(out, "--out", resume_marker="sweep.json")
    sj = p / "sweep.json"
    if sj.is_file():
        try:
            other = json.loads(sj.read_text()).get("experiment")
        except (OSError, ValueError, AttributeError):
            other = None
        if other != experiment:
            raise PncliError(f"--out {p}: holds a sweep of {other!r}, not of {experiment!r}; give another folder")
    return p


def run_point(experiment: str, overrides: dict, out: str, seed: int, config: str | None,
              calibration: str | None = None, rig: str | None = None, figures: bool = False) -> dict:
    """Worker task: one experiment run (in a worker process); never raises.

    The point's own figures are drawn only when ``figures`` (the sweep's table and
    figure do not need them; ``pncli plot`` draws them from the point's record).
    """
    t0 = time.perf_counter()
    try:
        # the sweep owns its point folders: a point left unfinished by a killed sweep is redone
        s = run_experiment(get_experiment(experiment),
                           RunOptions(experiment, config=config, overrides=overrides, out=Path(out), seed=seed,
                                      calibration=calibration, rig=rig, progress=False, force=True,
                                      figures=figures))
    except BaseException as exc:  # noqa: BLE001 - a point's failure is data
        s = {"experiment": experiment, "status": "failed", "reason": f"{type(exc).__name__}: {exc}",
             "metrics": {}, "checks": [], "log": out}
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "summary.json").write_text(json.dumps(s, indent=2))
    s["point_wall_s"] = time.perf_counter() - t0
    return s


def _flatten(prefix: str, obj, out: dict) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(obj, (int, float, str, bool)) or obj is None:
        out[prefix] = obj


@dataclass
class SweepResult:
    table: pd.DataFrame
    parquet: Path
    figure: Path | None
    folder: Path
    skipped: int
    ran: int


def _connect(scheduler: str | None, workers: int | None):
    """A client of ``scheduler``, or of a local cluster of ``workers`` processes (and the cluster;
    ``pncli fit-rig``'s; a local sweep runs on :class:`~pncli.app.sweep.pool.RunPool` instead)."""
    from dask.distributed import Client, LocalCluster  # dask (~0.5 s): only when a cluster is used
    if scheduler:
        try:
            return Client(scheduler, timeout="4s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise PncliError(f"cannot reach the Dask scheduler at {scheduler}: "
                             f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def run_sweep(experiment: str, grid: Grid, out: Path | None, scheduler: str | None = None,
              workers: int | None = None, seed: int = 0, config: str | None = None, progress=None,
              calibration: str | None = None, logs_dir: Path = Path("logs"), rig: str | None = None,
              pool=None, figures: bool = False) -> SweepResult:
    """Run ``grid`` of ``experiment`` into ``out``; return the gathered table.

    ``out`` None: a new folder ``<logs_dir>/<time>-sweep-<experiment>[-N]``.  The folder is
    created (and locked for the sweep's lifetime) only once the cluster is reachable.
    ``scheduler``: the points run on that Dask cluster; without one they run on forked
    worker processes of this machine (:class:`pncli.app.sweep.pool.RunPool`, ``workers`` of
    them, default one per core), or on ``pool`` (``pncli run all``'s).  ``figures``: each point draws its own
    figures too (default: only the sweep's figure).
    """
    return start_sweep(experiment, grid, out, scheduler=scheduler, workers=workers, seed=seed, config=config,
                       progress=progress, calibration=calibration, logs_dir=logs_dir, rig=rig, pool=pool,
                       figures=figures).result()


def start_sweep(experiment: str, grid: Grid, out: Path | None, scheduler: str | None = None,
                workers: int | None = None, seed: int = 0, config: str | None = None, progress=None,
                calibration: str | None = None, logs_dir: Path = Path("logs"), rig: str | None = None,
                pool=None, figures: bool = False) -> "PendingSweep":
    """As :func:`run_sweep`, but return once every point is submitted: ``.result()`` gathers.

    Several sweeps started on one ``pool`` share its workers (no worker idles at the end
    of one sweep while the other has points left).
    """
    points = grid.points()
    todo, done = [], []
    for pt in points:
        if out is None:
            todo.append(pt)
            continue
        d = Path(out) / Grid.point_id(pt)
        sj = d / "summary.json"
        if sj.is_file():
            try:
                s = json.loads(sj.read_text())
                if s.get("status") in ("completed", "failed", "aborted"):
                    done.append((pt, s))
                    continue
            except json.JSONDecodeError:
                pass
        todo.append(pt)
    client = cluster = own_pool = None
    if todo and pool is None:
        if scheduler:
            client, cluster = _connect(scheduler, workers)
        else:   # on this machine: forked workers, no cluster to start
            pool = own_pool = RunPool(workers)
    try:
        lock = claim_new_dir(logs_dir, f"sweep-{experiment}") if out is None else \
            claim_run_dir(out, "--out", check_markers=False)
    except BaseException:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        if own_pool is not None:
            own_pool.close()
        raise
    out = lock.folder
    sweep = PendingSweep(experiment, grid, out, points, todo, done, lock, client, cluster, progress, own_pool)
    try:
        args = (seed, config, str(calibration) if calibration else None, rig, figures)
        if pool is not None:
            sweep.futures = {pool.submit(run_point, experiment, pt, str(out / Grid.point_id(pt)), *args): pt
                             for pt in todo}
        elif todo:
            sweep.futures = {client.submit(run_point, experiment, pt, str(out / Grid.point_id(pt)), *args,
                                           pure=False,
                                           key=f"pncli-{experiment}-{Grid.point_id(pt)}-{time.time_ns()}"): pt
                             for pt in todo}
    except BaseException:
        sweep.close()
        raise
    return sweep


class PendingSweep:
    """A sweep whose points are submitted (:func:`start_sweep`); :meth:`result` gathers them."""

    def __init__(self, experiment, grid, out, points, todo, done, lock, client, cluster, progress, own_pool=None):
        self.experiment, self.grid, self.out, self.points = experiment, grid, out, points
        self.todo, self.done, self.lock, self.progress = todo, done, lock, progress
        self.client, self.cluster = client, cluster
        self.own_pool = own_pool   # the local workers this sweep started (closed with it)
        self.futures: dict = {}

    def close(self) -> None:
        """Cancel what has not run, stop the sweep's own workers, release the folder."""
        futures, self.futures = self.futures, {}
        for fut in futures:
            if not fut.done():
                fut.cancel()
        self._stop_workers(futures)
        if self.lock is not None:
            lock, self.lock = self.lock, None
            lock.release()

    def _stop_workers(self, futures=()) -> None:
        """Close the worker pool or the cluster this sweep started (not a pool it was given)."""
        if self.own_pool is not None:   # a point still running is stopped as a run stops (vented, finalised)
            pool, self.own_pool = self.own_pool, None
            if any(not f.done() for f in futures):   # the points' reason names the signal the sweep got
                pool.interrupt(signal.SIGTERM if isinstance(sys.exc_info()[1], Terminated) else signal.SIGINT)
            pool.close()
        if self.client is not None:
            client, self.client = self.client, None
            client.close()
        if self.cluster is not None:
            cluster, self.cluster = self.cluster, None
            cluster.close()

    def result(self) -> SweepResult:
        """Wait for every point; the table (Parquet), the sweep's figure, ``sweep.json``."""
        results = list(self.done)
        try:
            if self.futures:
                if self.client is not None:
                    from dask.distributed import as_completed  # dask: only when a cluster is used
                else:
                    from concurrent.futures import as_completed
                for fut in as_completed(self.futures):
                    pt = self.futures[fut]
                    try:
                        s = fut.result()
                    except Exception as exc:  # noqa: BLE001 - worker died
                        s = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}", "metrics": {},
                             "checks": []}
                    results.append((pt, s))
                    if self.progress:
                        self.progress(1)
            self.futures = {}
            self._stop_workers()   # the workers are not needed for the table
            return _gather(self.experiment, self.grid, self.out, self.points, self.todo, self.done, results)
        finally:
            self.close()


def _gather(experiment, grid, out, points, todo, done, results) -> SweepResult:
    rows = []
    for pt, s in results:
        row = dict(pt)
        row["status"] = s.get("status")
        row["reason"] = s.get("reason", "")
        flat = {}
        _flatten("", s.get("metrics", {}), flat)
        row.update({k: v for k, v in flat.items() if k not in pt})
        checks = s.get("checks", [])
        row["checks_passed"] = sum(bool(c.get("passed")) for c in checks)
        row["checks_total"] = len(checks)
        row["record"] = s.get("record", "")
        rows.append(row)
    names = list(grid.axes)
    table = pd.DataFrame(rows).sort_values(names).reset_index(drop=True)
    pq = out / "sweep.parquet"
    table.to_parquet(pq)
    fig = _figure(table, names, out, experiment)
    atomic_write_text(out / "sweep.json", json.dumps({"experiment": experiment, "grid": grid.axes,
                                                      "points": len(points), "ran": len(todo),
                                                      "skipped": len(done), "parquet": str(pq),
                                                      "figure": str(fig) if fig else None}, indent=2))
    return SweepResult(table, pq, fig, out, skipped=len(done), ran=len(todo))


def _metric_columns(table: pd.DataFrame, names) -> list[str]:
    skip = set(names) | {"status", "reason", "record", "checks_passed", "checks_total", "kd"}
    cols = []
    for c in table.columns:
        if c in skip or c.endswith("freqs_hz"):
            continue
        if pd.api.types.is_numeric_dtype(table[c]) and table[c].notna().any():
            cols.append(c)
    return cols


def _figure(table: pd.DataFrame, names, out: Path, experiment: str):
    from pncli.plotting.style import new_figure, save  # matplotlib (slow to import): on the first figure
    cols = _metric_columns(table, names)
    wanted = get_experiment(experiment).sweep_metrics
    if wanted:
        cols = [c for c in wanted if c in cols]
    if not cols:
        return None
    if len(names) == 1:
        x = names[0]
        # a fixed layout: the constrained one took half of the figure's 1.6 s, the serial end of every sweep
        rows = len(cols)
        fig, axs = new_figure(rows, 1, w=6.0, h_per_row=1.5, sharex=True, layout=None)
        height = max(2.4, 1.5 * rows)
        fig.subplots_adjust(left=0.2, right=0.97, top=1 - 0.6 / height, bottom=0.5 / height, hspace=0.3)
        ok = table["status"] == "completed"
        for ax, c in zip(axs[:, 0], cols):
            ax.plot(table[x][ok], table[c][ok], "o-", ms=4)
            ax.set_ylabel(c.replace("_", " "), fontsize=7)
        for v in table[x][~ok]:
            for ax in axs[:, 0]:
                ax.axvline(v, color="r", ls=":", lw=1)
        axs[-1, 0].set_xlabel(x)
        fig.suptitle(f"sweep of {experiment} over {x}", fontsize=9)
        return Path(save(fig, out / "sweep.png"))
    x, y = names[0], names[1]
    n = len(cols)
    fig, axs = new_figure((n + 1) // 2, 2, w=9.0, h_per_row=3.0)
    for k, c in enumerate(cols):
        ax = axs[k // 2, k % 2]
        piv = table.pivot_table(index=y, columns=x, values=c)
        im = ax.pcolormesh(piv.columns.values, piv.index.values, piv.values, shading="nearest")
        fig.colorbar(im, ax=ax)
        ax.set_title(c, fontsize=8)
        ax.set_xlabel(x)
        ax.set_ylabel(y)
    for k in range(n, axs.size):
        axs[k // 2, k % 2].axis("off")
    fig.suptitle(f"sweep of {experiment}: {x} x {y}", fontsize=9)
    return Path(save(fig, out / "sweep.png"))
