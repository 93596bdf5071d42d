"""What every ``pncli run`` command shares: its options, progress display and report.

Used by :mod:`pncli.app.cli` and by the commands that sub-packages contribute
(:mod:`pncli.app.cli_estimation`), so that each run command is the same contract.
"""

from __future__ import annotations

import json
import sys

import click

from pncli.errors import exit_code_of

__all__ = ["common_run_options", "Progress", "progress_factory", "execute_run", "report_run", "emit_json",
           "SEED", "exit_code_of", "worst_exit_code", "sweep_exit_code"]

#: ``--seed``: what numpy's generators accept (a negative seed is refused by click, exit 2).
SEED = click.IntRange(0, 2 ** 32 - 1)


def emit_json(obj) -> None:
    click.echo(json.dumps(obj, indent=2))


def common_run_options(f):
    """The options every ``pncli run`` accepts."""
    opts = [
        click.option("--backend", default="sim", show_default=True, metavar="sim|serial",
                     help="Where to run: the simulated rig or a rig on a serial port.",
                     shell_complete=lambda ctx, param, incomplete: [b for b in ("sim", "serial")
                                                                    if b.startswith(incomplete)]),
        click.option("--port", default=None, help="Serial device path or socket://host:port (serial backend)."),
        click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the simulator's sensor noise."),
        click.option("--out", type=click.Path(), default=None,
                     help="Run folder (default: logs/<time>-<experiment>); refused if it holds a run."),
        click.option("--force", is_flag=True, help="Replace the finished run held in --out."),
        click.option("--config", type=click.Path(), default=None,
                     help="Experiment file (default: experiments/<experiment>.toml)."),
        click.option("--rig", default=None, metavar="paper|light|PATH",
                     help="Rig: a preset (paper, the default; light) or a rig file PATH. A preset brings its controller and its identified calibration."),
        click.option("--controller", type=click.Path(), default=None,
                     help="Controller parameter file (default: the rig preset's own)."),
        click.option("--calibration", type=click.Path(), default=None,
                     help="Link impedance from `pncli identify --save` (default: on the simulator, the one identified on the --rig preset and shipped with it; otherwise Eq. 17 fitted to Eq. 4, with a warning)."),
        click.option("--sensor-calibration", type=click.Path(), default=None,
                     help="Serial backend: counts -> SI calibration file."),
        click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout (quiet)."),
        click.option("--format", "fig_format", type=click.Choice(["png", "pdf", "svg"]), default="png",
                     show_default=True, help="Format of the figures."),
        click.option("--dpi", type=click.FloatRange(min=1, min_open=False), default=None,
                     help="Resolution of raster figures, dots per inch (default 110)."),
        click.option("--view", is_flag=True, help="Watch the run live in a spawned rerun viewer."),
        click.option("--view-connect", default=None, metavar="URL",
                     help="Watch the run live in a running rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy."),
        click.option("--view-save", default=None, metavar="OUT.rrd",
                     help="Stream the live view into an .rrd file as the run runs."),
        click.option("--foxglove", "foxglove_server", default=None, metavar="[HOST:]PORT",
                     help="Serve the run live to Foxglove (WebSocket, e.g. 8765 -> ws://127.0.0.1:8765)."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


class Progress:
    """A click progress bar on stderr with ``update`` and ``close``."""

    def __init__(self, total, label):
        self._bar = click.progressbar(length=max(total, 1), label=label, file=sys.stderr, show_eta=True)
        self._bar.__enter__()

    def update(self, n):
        self._bar.update(n)

    def close(self):
        self._bar.__exit__(None, None, None)


def _interactive() -> bool:
    """A progress bar only on a terminal (a log file or a pipe gets no bar label lines)."""
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def progress_factory(label):
    return lambda total: Progress(total, label)


def execute_run(name, as_json, overrides=None, **kw) -> dict:
    """Run experiment ``name`` under the run contract with the common options ``kw``."""
    from pncli.experiments.registry import get_experiment  # slow (numba): on use, so `pncli --help` is fast
    from pncli.experiments.runner import RunOptions, run_experiment  # slow (numba): on use, so `pncli --help` is fast
    cls = get_experiment(name)
    opts = RunOptions(experiment=name, config=kw.get("config"), overrides=overrides or {},
                      backend=kw.get("backend", "sim"), port=kw.get("port"), seed=kw.get("seed", 0),
                      out=kw.get("out"), rig=kw.get("rig"), controller=kw.get("controller"),
                      calibration=kw.get("calibration"), sensor_calibration=kw.get("sensor_calibration"),
                      progress=not as_json and _interactive(), force=bool(kw.get("force", False)),
                      fig_format=kw.get("fig_format") or "png", dpi=kw.get("dpi"),
                      view=bool(kw.get("view")), view_connect=kw.get("view_connect"),
                      view_save=kw.get("view_save"), foxglove_server=kw.get("foxglove_server"))
    return run_experiment(cls, opts, progress_factory(f"{name:>18s}"))


def worst_exit_code(codes) -> int:
    """The exit code of several runs (a sweep, ``run all``): interrupted > fault > failed check."""
    codes = set(codes)
    for c in (130, 3, 2, 1):
        if c in codes:
            return c
    return 0


def sweep_exit_code(table) -> int:
    """A sweep's exit code: its worst point (see `pncli --help`)."""
    codes = []
    for _, r in table.iterrows():
        s = {"status": r["status"], "checks": [{"passed": r["checks_passed"] == r["checks_total"]}]}
        codes.append(3 if r["status"] == "failed" else exit_code_of(s))
    return worst_exit_code(codes)


def report_run(summary: dict, as_json: bool) -> None:
    """Print a run's summary (table or JSON); exit with :func:`exit_code_of` the summary."""
    if as_json:
        emit_json(summary)
    else:
        checks = summary.get("checks", [])
        n_ok = sum(c["passed"] for c in checks)
        click.echo(f"{summary['experiment']}: {summary['status']}"
                   + (f" ({summary['reason']})" if summary.get("reason") else "")
                   + f"; checks {n_ok}/{len(checks)} passed; wall {summary.get('wall_s', 0):.1f} s")
        for c in checks:
            value = "nan" if c["value"] is None else f"{c['value']:.4g}"
            click.echo(f"  [{'ok' if c['passed'] else 'FAIL'}] {c['name']} = {value} (limit {c['op']} {c['limit']:g})")
        click.echo(f"record: {summary.get('record', '')}")
        for f in summary.get("figures", []):
            click.echo(f"figure: {f}")
    code = exit_code_of(summary)
    if code in (3, 130):
        click.echo(f"error: {summary.get('experiment')} {summary.get('status')}: {summary.get('reason', '')}; "
                   f"record {summary.get('record', '')}", err=True)
    if code:
        sys.exit(code)
