"""The ``pncli`` command line.

Every bad input ends with one line ``error: ...`` on stderr and exit code 2, never a
traceback, and leaves nothing behind (the checks are in :mod:`pncli.validate`).
``pncli run EXPERIMENT`` follows the run contract of :mod:`pncli.experiments.runner`.
Exit codes: 0 every check passed, 1 a check failed, 2 bad input or an unreachable
device, 3 stopped for safety or by a fault, 130 interrupted.
"""

from __future__ import annotations

import errno
import sys

import click

from pncli import __version__
from pncli.app.cli_common import (SEED, Progress, common_run_options, emit_json, execute_run, exit_code_of,
                              progress_factory, report_run, sweep_exit_code)
from pncli.app.cli_estimation import identify, run_force_estimation
from pncli.app.cli_fitrig import fit_rig_command
from pncli.app.cli_recorder import COMMANDS
from pncli.app.cli_records import COMMANDS as RCOMMANDS
from pncli.app.cli_serial import COMMANDS as SCOMMANDS
from pncli.errors import PncliError
from pncli.validate import check_scheduler_url

__all__ = ["main", "cli"]

_AXES = ("x", "y", "z", "roll", "pitch", "yaw")


_emit_json = emit_json


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pncli")
def cli():
    """Reproduce Takaiwa & Noritsugu's pneumatic compliance display.

    Runs the paper's experiments on a simulated rig (default) or on a real rig over a
    serial port, records every run as MCAP under logs/, and draws the paper's figures
    with pncli's numbers beside the paper's.

    \b
    Start here:
      pncli geometry            J^T J at the compliance centre beside Eq. 9
      pncli run open-loop       a duty pattern on the valves, raw response
      pncli run step-response   Fig. 8, positioning step responses
      pncli run all             every experiment, report.md
      pncli logs                list the runs

    \b
    Exit codes (every command; `sweep`: its worst point; `run all`: its
    worst experiment run or report check, its sweeps reported rows):
      0    completed, every check passed
      1    completed, a check failed
      2    bad input, an unwritable output or a device that cannot be
           reached (nothing created)
      3    stopped for safety or by a fault (stroke, divergence, link
           lost, disk full); the record is finalised as far as possible
      130  interrupted (Ctrl-C, SIGTERM, SIGHUP)
    """


# -- geometry --------------------------------------------------------------------------
@cli.command(short_help="J^T J at the compliance centre beside Eq. 9; the workspace.")
@click.option("--rig", default=None, metavar="paper|light|PATH", help="Rig: a preset (paper, the default; light) or a rig file PATH.")
@click.option("--fit", is_flag=True, help="Refit a symmetric geometry to Eq. 9 and print it (TOML).")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def geometry(rig, fit, as_json):
    """J^T J at the compliance centre beside the paper's Eq. 9, the centre, the workspace.

    SI units: translational entries are dimensionless, rotational ones m^2/rad^2 (the
    paper prints mm^2).  The centre's height is above the base joint plane.
    """
    from pncli.kinematics.geometry import StewartGeometry, fit_geometry_to_eq9  # slow (numba): on use, so `pncli --help` is fast
    from pncli.plant.params import load_rig  # slow (numba): on use, so `pncli --help` is fast
    r = load_rig(rig)
    if fit:
        g, cost = fit_geometry_to_eq9()
        geo = StewartGeometry(g, r.cylinder.stroke_m)
        s = geo.summary()
        if as_json:
            _emit_json({"geometry": g.__dict__, "cost": cost, **s})
            return
        click.echo("[geometry]  # least-squares fit to Eq. 9, centre 4.6 mm above the base joint plane")
        for k, v in g.__dict__.items():
            click.echo(f"{k} = {float(v):.7g}")
        click.echo(f"# cost {cost:.4g}; relative residual of the diagonal: "
                   + ", ".join(f"{x:+.3f}" for x in s["jtj_rel_residual"]))
        return
    geo = StewartGeometry(r.geometry, r.cylinder.stroke_m)
    s = geo.summary()
    if as_json:
        _emit_json(s)
        return
    names = ["x", "y", "z", "roll", "pitch", "yaw"]
    click.echo("J^T J at the compliance centre (diagonal, SI) beside Eq. 9:")
    click.echo(f"  {'axis':6s} {'pncli':>12s} {'paper':>12s} {'residual':>9s}")
    for n, a, b, rr in zip(names, s["jtj_diag"], s["paper_jtj_diag"], s["jtj_rel_residual"]):
        click.echo(f"  {n:6s} {a:12.5g} {b:12.5g} {rr:+9.1%}")
    click.echo(f"  max off-diagonal ratio |M_ij|/sqrt(M_ii M_jj): {s['max_offdiag_ratio']:.2e}")
    c = s["compliance_center_mm"]
    click.echo(f"compliance centre: {c[2]:.3f} mm above the {s['compliance_center_plane']} (paper: 4.6 mm)")
    click.echo("reachable range of each axis alone (rods inside the stroke):")
    for n, rg in s["reachable_range"].items():
        vals = list(rg.values())
        unit = "mm" if n in ("x", "y", "z") else "deg"
        sc = 1e3 if unit == "mm" else 57.29578
        click.echo(f"  {n:6s} {vals[0] * sc:+8.2f} .. {vals[1] * sc:+8.2f} {unit}")


# -- run ---------------------------------------------------------------------------------
_common_run_options = common_run_options
_Progress = Progress
_progress_factory = progress_factory
_run = execute_run
_report = report_run


@cli.group()
def run():
    """Run an experiment of the paper (see `pncli run EXPERIMENT --help`)."""


@run.command("step-response", short_help="Fig. 8: positioning step responses against Eq. 1.")
@click.option("--axis", default=None, help="Run one axis only: x, y, z, roll, pitch or yaw.",
              shell_complete=lambda ctx, param, incomplete: [a for a in _AXES if a.startswith(incomplete)])
@_common_run_options
def run_step_response(axis, as_json, **kw):
    """Fig. 8: step responses of x, y, z (a) and roll, pitch, yaw (b) against Eq. 1.

    omega_n = 8.0 rad/s and zeta = 1.0 on every axis but y and theta (2.0), as the paper
    sets; the step amplitudes are in experiments/step-response.toml.
    """
    overrides = {}
    if axis is not None:
        if axis not in _AXES:
            raise PncliError(f"unknown axis {axis!r}; allowed: {', '.join(_AXES)}")
        overrides["axes"] = [axis]
    _report(_run("step-response", as_json, overrides, **kw), as_json)


@run.command("compliance-display", short_help="Fig. 10: the compliance display (contact point, force, K_d).")
@click.option("--kd", type=float, default=None, help="Desired stiffness K_d, N/mm (paper: 5 and 2).")
@click.option("--alpha", type=float, default=None, help="Contact point alpha, deg (paper: -120).")
@click.option("--beta", type=float, default=None, help="Contact point beta, deg, 0 < beta <= 90 (paper: 60).")
@_common_run_options
def run_compliance_display(kd, alpha, beta, as_json, **kw):
    """Fig. 10: a finger pushes the shell; contact point and force from the servo alone.

    The device estimates where and how hard it is pushed (Eq. 3, 5, 7, 8; no force sensor
    in the loop) and displays the stiffness K_d in that direction (Eq. 11, 13-16).
    """
    overrides = {k: v for k, v in (("kd_N_per_mm", kd), ("alpha_deg", alpha), ("beta_deg", beta)) if v is not None}
    _report(_run("compliance-display", as_json, overrides, **kw), as_json)


@run.command("compliance-frequency", short_help="Fig. 7: |R| of Eq. 12.b, model and measured.")
@_common_run_options
def run_compliance_frequency(as_json, **kw):
    """Fig. 7: |R| of Eq. 12.b normalised by its static gain, model beside measurement."""
    _report(_run("compliance-frequency", as_json, **kw), as_json)


@run.command("open-loop")
@_common_run_options
def run_open_loop(as_json, **kw):
    """A duty pattern on every valve, no control: the raw response of the rig."""
    _report(_run("open-loop", as_json, **kw), as_json)


@run.command("all")
@_common_run_options
def run_all(as_json, **kw):
    """Every experiment in order, then the two sweeps; report.md in its own run folder.

    identify runs first and saves the calibration that force-estimation, the compliance
    display (K_d = 5 and 2 N/mm) and compliance-frequency then use.
    """
    from pncli.app.report import run_all as _run_all  # slow (numba): on use, so `pncli --help` is fast
    combined = _run_all(kw, as_json)
    if as_json:
        _emit_json(combined)
    else:
        n = sum(c["passed"] for c in combined["checks"])
        click.echo(f"run all: {n}/{len(combined['checks'])} checks passed in {combined['wall_s']:.0f} s; "
                   f"report: {combined['report']}")
    code = combined["exit_code"]
    if code in (3, 130):
        bad = [s["label"] for s in combined["experiments"] if exit_code_of(s) in (3, 130)]
        click.echo(f"error: run all: {', '.join(bad) or 'a sweep point'} did not complete; "
                   f"see {combined['report']}", err=True)
    if code:
        sys.exit(code)


# -- sweep -----------------------------------------------------------------------------
@cli.command()
@click.argument("experiment")
@click.option("--grid", "grids", multiple=True, metavar="NAME=VALUES",
              help="A parameter of the experiment file and its values: a list 1,2,5 or a range 1:8:0.5 "
                   "(stop included). Repeat for a map.")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
              help="An existing Dask scheduler to run the points on (default: worker processes on this "
                   "machine, one per core).")
@click.option("--workers", type=click.IntRange(1, 256), default=None,
              help="Worker processes on this machine (default: cores; the cluster's own with --scheduler).")
@click.option("--out", type=click.Path(), default=None, help="Sweep folder (default: logs/<time>-sweep-<experiment>); "
              "an interrupted sweep started again with the same --out skips the points already done.")
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("--config", type=click.Path(), default=None, help="Experiment file.")
@click.option("--calibration", type=click.Path(), default=None, help="Calibration from `pncli identify --save`.")
@click.option("--rig", default=None, metavar="paper|light|PATH",
              help="Rig: a preset (paper, the default; light) or a rig file PATH.")
@click.option("--figures", is_flag=True, help="Every point also draws its own figures (default: only sweep.png; "
              "`pncli plot` draws a point's from its record).")
@click.option("--json", "as_json", is_flag=True, help="Print the table as JSON records.")
def sweep(experiment, grids, scheduler, workers, out, seed, config, calibration, rig, figures, as_json):
    """Run EXPERIMENT over a grid of parameters, each point with its own record.

    EXPERIMENT is an experiment name, or a sweep plan file (experiments/sweep-*.toml with
    [sweep] experiment = NAME and a [grid] table of NAME = "VALUES").

    \b
    Example: pncli sweep compliance-display --grid kd=1:8:1
    Results: sweep.parquet (one row per point: parameters, metrics, checks, record) and
    sweep.png (a line per metric for one parameter, a map for two).
    """
    from pncli.experiments.registry import get_experiment  # slow (numba): on use, so `pncli --help` is fast
    from pncli.app.sweep import Grid, parse_grid_arg, resolve_name, run_sweep  # slow (numba): on use, so `pncli --help` is fast
    from pncli.app.sweep.grid import load_plan  # slow (numba): on use, so `pncli --help` is fast
    from pncli.app.sweep.run import check_sweep_out, validate_points  # slow (numba): on use, so `pncli --help` is fast
    from pncli.experiments.signals import terminate_as_interrupt  # in the experiments package: on use, as above
    if experiment.endswith(".toml"):
        experiment, plan_grids = load_plan(experiment)
        grids = tuple(plan_grids) + tuple(grids)
    if not grids:
        raise PncliError("no --grid given (NAME=VALUES, e.g. --grid kd=1:8:1)")
    cls = get_experiment(experiment)
    axes = {}
    for g in grids:
        name, values = parse_grid_arg(g)
        axes[resolve_name(name, cls.Params)] = values
    grid = Grid(axes)
    if scheduler is not None:
        check_scheduler_url(scheduler)
    if out is not None:
        out = check_sweep_out(out, experiment)
    validate_points(experiment, grid, seed=seed, config=config, calibration=calibration, rig=rig)  # before any cluster
    n = len(grid.points())
    bar = None if as_json or not sys.stderr.isatty() else _Progress(n, f"{'sweep ' + experiment:>18s}")
    try:
        # SIGTERM and SIGHUP as Ctrl-C: the points running stop as a run stops (vented, record
        # finalised), the workers end with the sweep, exit 130
        with terminate_as_interrupt():
            res = run_sweep(experiment, grid, out, scheduler=scheduler, workers=workers, seed=seed,
                            config=config, progress=bar.update if bar else None, calibration=calibration,
                            rig=rig, figures=figures)
    finally:
        if bar:
            bar.close()
    if as_json:
        click.echo(res.table.to_json(orient="records", indent=1))
    else:
        click.echo(f"sweep: {res.ran} points run, {res.skipped} skipped (done before); "
                   f"{int((res.table['status'] == 'completed').sum())} completed")
        click.echo(f"table: {res.parquet}")
        if res.figure:
            click.echo(f"figure: {res.figure}")
    code = sweep_exit_code(res.table)
    if code in (3, 130):
        bad = res.table[res.table["status"] != "completed"]
        click.echo(f"error: sweep: {len(bad)} of {len(res.table)} points did not complete "
                   f"(first: {bad['status'].iloc[0]}: {bad['reason'].iloc[0]}); table {res.parquet}", err=True)
    if code:
        sys.exit(code)


def _register_commands():
    """The commands of the other modules of the app.  An ImportError here is a broken install
    and propagates: a sub-command never silently disappears."""
    for c in COMMANDS:
        cli.add_command(c)
    cli.add_command(identify)
    cli.add_command(fit_rig_command)
    run.add_command(run_force_estimation)
    for c in SCOMMANDS + RCOMMANDS:
        cli.add_command(c)


_register_commands()


def _one_line(e) -> str:
    return " ".join(str(e).split("\n")).strip()


def main(argv=None) -> None:
    """Entry point: one-line errors, exit code 2 on bad input."""
    try:
        rv = cli.main(args=argv, prog_name="pncli", standalone_mode=False)
        sys.exit(rv if isinstance(rv, int) else 0)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.exceptions.Abort as e:
        sig = getattr(e.__cause__, "signame", None)    # SIGTERM/SIGHUP (pncli.experiments.signals)
        click.echo(f"error: terminated by {sig}" if sig else "error: aborted", err=True)
        sys.exit(130)
    except click.ClickException as e:
        click.echo(f"error: {e.format_message()}", err=True)
        sys.exit(2)
    except PncliError as e:
        click.echo(f"error: {_one_line(e)}", err=True)
        sys.exit(e.exit_code)
    except OSError as e:  # the environment (a full or read-only disk) outside a run's own handling
        where = f" ({e.filename})" if getattr(e, "filename", None) else ""
        click.echo(f"error: {e.strerror or e}{where}", err=True)
        sys.exit(3 if e.errno in (errno.ENOSPC, errno.EDQUOT) else 2)
    except KeyboardInterrupt:
        click.echo("error: interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
