"""Click commands of the recorder: ``replay``, ``logs`` (with ``logs recover``), ``export``, ``info``.

Register them on the main group::

    from pncli.app.cli_recorder import COMMANDS
    for cmd in COMMANDS:
        main.add_command(cmd)

Bad input raises :class:`pncli.errors.PncliError` (one line, exit code 2 in the main
CLI).  ``LOG`` is a record file or a run folder holding ``record.mcap``.
"""

from __future__ import annotations

import json

import click

from pncli.errors import PncliError, RunFault
from pncli.recorder.export import export_record
from pncli.recorder.info import format_info, record_info
from pncli.recorder.metadata import to_jsonable
from pncli.recorder.reader import open_record
from pncli.recorder.recover import recover
from pncli.recorder.runs import list_runs, resolve_record
from pncli.validate import check_figure_dir, check_output_file

__all__ = ["replay_command", "logs_group", "recover_command", "export_command", "info_command", "COMMANDS"]


def _open(log):
    rd = open_record(resolve_record(log))
    if rd.truncated:
        click.echo(f"warning: {rd.warning}", err=True)
    return rd


def _window_options(f):
    """``--start``, ``--end`` (device time, s) and ``--topics`` of export and replay."""
    f = click.option("--topics", default=None, metavar="T1,T2,...",
                     help="Only these topics (comma separated, e.g. /sensors,/tf).")(f)
    f = click.option("--end", "end_s", type=float, default=None, metavar="S",
                     help="Only messages up to this device time, s.")(f)
    f = click.option("--start", "start_s", type=float, default=None, metavar="S",
                     help="Only messages from this device time on, s.")(f)
    return f


def _window(rd, start_s, end_s, topics):
    if start_s is None and end_s is None and topics is None:
        return rd
    names = None if topics is None else [t.strip() for t in topics.split(",") if t.strip()]
    return rd.view(start_s, end_s, names)


@click.command("replay")
@click.argument("log", type=click.Path())
@click.option("--spawn", "spawn", is_flag=True, help="Start a rerun viewer (default).")
@click.option("--connect", "connect", metavar="URL", default=None,
              help="Send to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy.")
@click.option("--save", "save", metavar="OUT.rrd", default=None, help="Write an .rrd file instead.")
@click.option("--speed", type=float, default=1.0, show_default=True,
              help="Device seconds per wall second for --spawn/--connect (0 = as fast as possible).")
@_window_options
def replay_command(log, spawn, connect, save, speed, start_s, end_s, topics):
    """Replay the record LOG in rerun: the rig in 3-D and its time series."""
    if sum([bool(spawn), connect is not None, save is not None]) > 1:
        raise PncliError("replay: use only one of --spawn, --connect, --save")
    if not (speed >= 0 and speed < float("inf")):
        raise PncliError(f"replay: --speed must be a finite number >= 0, got {speed}")
    if connect is not None and not connect.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        raise PncliError(f"--connect {connect!r}: not a viewer address; use rerun+http://HOST:PORT/proxy")
    if save is not None:
        check_output_file(save, "--save")   # before rerun opens a sink (and warns at exit)
        if not str(save).endswith(".rrd"):
            raise PncliError(f"--save {save}: the file must end in .rrd")
    rd = _window(_open(log), start_s, end_s, topics)
    from pncli.recorder.replay import replay  # rerun is heavy: import on use
    notes = replay(rd, spawn=spawn, connect=connect, save=save, speed=speed)
    for n in notes:
        click.echo(f"note: {n}", err=True)
    if save is not None:
        click.echo(f"wrote {save}")


def _fmt_checks(r) -> str:
    return "-" if r.checks_total is None else f"{r.checks_passed}/{r.checks_total}"


@click.group("logs", invoke_without_command=True)
@click.option("--dir", "logs_dir", default="logs", show_default=True, help="Logs directory.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
@click.pass_context
def logs_group(ctx, logs_dir, as_json):
    """List the runs under --dir (time, experiment, backend, checks, status)."""
    if ctx.invoked_subcommand is not None:
        return
    runs = list_runs(logs_dir)
    if as_json:
        click.echo(json.dumps([r.to_dict() for r in runs], indent=2))
        return
    if not runs:
        click.echo(f"no runs in {logs_dir}")
        return
    rows = [("time", "experiment", "backend", "checks", "status", "path")]
    rows += [(r.time, r.experiment, r.backend or "-", _fmt_checks(r), r.status, r.path) for r in runs]
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    for row in rows:
        click.echo("  ".join(c.ljust(w) for c, w in zip(row, widths)) + "  " + row[-1])


@logs_group.command("recover")
@click.argument("log", type=click.Path())
@click.option("--out", default=None, metavar="PATH",
              help="Write the recovered record here (default: in place, original kept as *.truncated).")
def recover_command(log, out):
    """Finalise the record LOG whose writer died (status "interrupted")."""
    path = resolve_record(log)
    if out is not None:
        check_output_file(out, "--out")
    else:
        check_figure_dir(path.parent, "record folder")
    rd = open_record(path)
    if not rd.truncated:
        click.echo(f"{path} is complete (status {rd.status}); nothing to recover")
        if out is None:
            return
    try:
        target = recover(path, out)
    except OSError as exc:
        raise RunFault(f"cannot write the recovered record {out or str(path) + ' (in place)'}: "
                       f"{exc.strerror or exc}; nothing changed (give --out FILE on a disk with room)") from None
    rd2 = open_record(target)
    n = sum(rd2.message_count(t) for t in rd2.topics())
    click.echo(f"recovered {n} messages into {target} (status {rd2.status})")


@click.command("export")
@click.argument("log", type=click.Path())
@click.option("--format", "fmt", type=click.Choice(["csv", "parquet"]), default="csv", show_default=True)
@click.option("--out", "out_dir", default=None, metavar="DIR",
              help="Output folder (default: <folder of LOG>/export).")
@click.option("--names", type=click.Choice(["units", "record"]), default="units", show_default=True,
              help="Column names: per element with the unit last (h_x_m, rod_a_m) or the record's (h_0, rod_m_0).")
@_window_options
@click.option("--json", "as_json", is_flag=True, help="Print what was written as JSON.")
def export_command(log, fmt, out_dir, names, start_s, end_s, topics, as_json):
    """Export the topics of the record LOG as one table per topic (units in the column
    names, and as Parquet field metadata)."""
    path = resolve_record(log)
    out = out_dir if out_dir is not None else path.parent / "export"
    check_figure_dir(out)
    rd = _window(_open(path), start_s, end_s, topics)
    files = export_record(rd, out, fmt, names)
    if as_json:
        click.echo(json.dumps({"out": str(out), "format": fmt, "names": names,
                               "start_s": start_s, "end_s": end_s,
                               "rows": {t: rd.message_count(t) for t in rd.topics()},
                               "files": [str(f) for f in files]}, indent=2))
    else:
        click.echo(f"wrote {len(files)} files to {out}")


@click.command("info")
@click.argument("log", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
def info_command(log, as_json):
    """What the record LOG holds: topics (schema, count, rate), time range, the run's
    metadata (experiment, backend, rig, seed, version, git sha and dirty flag,
    dependency versions, command line) and its checks."""
    info = record_info(_open(log))
    if as_json:
        click.echo(json.dumps(to_jsonable(info), indent=2))
    else:
        click.echo(format_info(info))


#: The commands to register on the main group.
COMMANDS = [replay_command, logs_group, export_command, info_command]
