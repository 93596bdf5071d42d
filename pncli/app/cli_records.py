"""``pncli plot`` and ``pncli compare``: a run's figures, and two runs side by side, from their records alone.

The experiment of a record is rebuilt from what the record holds (its parameters and
experiment file), so a record of a hardware run and one of a simulated run give the
same figures, made by the same code as the run's own.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from pncli.errors import PncliError
from pncli.recorder import open_record
from pncli.recorder.metadata import to_jsonable
from pncli.recorder.runs import resolve_record
from pncli.validate import check_figure_dir, make_dir

__all__ = ["plot", "compare", "COMMANDS"]


def _experiment_of_record(log):
    """The record at ``log`` and its experiment object rebuilt from the record alone."""
    from pncli.experiments.base import experiment_file_of_record  # slow (numba): on use, so `pncli --help` is fast
    from pncli.experiments.registry import get_experiment  # slow (numba): on use, so `pncli --help` is fast
    path = resolve_record(log)
    rd = open_record(path)
    if rd.truncated:
        click.echo(f"warning: {rd.warning}", err=True)
    if rd.message_count("/sensors") == 0:
        s = rd.summary or {}
        raise PncliError(f"{path}: the record holds no samples (status {rd.status}"
                         + (f": {s.get('reason')}" if s.get("reason") else "") + "); nothing to draw")
    cls = get_experiment(rd.metadata.get("run", {}).get("experiment"))
    text = rd.attachments.get("experiment.toml", b"").decode()
    ef = experiment_file_of_record(cls, path, rd.metadata, text)
    return path, rd, cls(ef)


_FIG_FORMAT = click.option("--format", "fig_format", type=click.Choice(["png", "pdf", "svg"]), default="png",
                           show_default=True, help="Format of the figures.")
_DPI = click.option("--dpi", type=click.FloatRange(min=1), default=None,
                    help="Resolution of raster figures, dots per inch (default 110).")


@click.command()
@click.argument("log", type=click.Path())
@click.option("--out", type=click.Path(), default=None, help="Folder for the figures (default: beside the record).")
@_FIG_FORMAT
@_DPI
def plot(log, out, fig_format, dpi):
    """Regenerate every figure of a run from its record alone (no re-simulation).

    LOG is a record.mcap or its run folder.  A hardware run and a simulated run give
    the same figures; the figures a run writes are made by this same code.
    """
    from pncli.plotting.style import output  # matplotlib: on the first figure
    if out is not None:
        check_figure_dir(out)
    path, rd, exp = _experiment_of_record(log)
    out_dir = Path(out) if out else check_figure_dir(path.parent, "record folder")
    make_dir(out_dir)
    with output(fig_format, dpi):
        for f in _figures(exp, rd, out_dir, log):
            click.echo(f"figure: {f}")


def _run_label(path, rd) -> str:
    return f"{rd.metadata.get('run', {}).get('backend', '?')}, {Path(path).parent.name}"


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _figures(exp, rd, out_dir, log, **kw):
    """The experiment's figures of a record; a damaged or partial record is one error line."""
    try:
        return exp.figures(rd, out_dir, **kw)
    except PncliError:
        raise
    except OSError as exc:
        raise PncliError(f"cannot write the figures in {out_dir}: {exc.strerror or exc}") from None
    except (IndexError, KeyError, ValueError) as exc:
        raise PncliError(f"{log}: cannot draw the figures from this record ({type(exc).__name__}: {exc}); "
                         "it may stop before the experiment's first phase ended") from None


@click.command()
@click.argument("log_a", type=click.Path())
@click.argument("log_b", type=click.Path())
@click.option("--out", type=click.Path(), default=".", show_default=True, help="Folder for the overlay figures.")
@click.option("--json", "as_json", is_flag=True, help="Print both runs' metrics, checks and differences as JSON.")
@_FIG_FORMAT
@_DPI
def compare(log_a, log_b, out, as_json, fig_format, dpi):
    """Two runs of the same experiment (say sim against rig): both runs' metrics and checks,
    their differences (B - A), and overlay figures where the experiment has them."""
    from pncli.experiments.compare import compare_summary  # slow (numba): on use, so `pncli --help` is fast
    from pncli.plotting.style import output  # matplotlib: on the first figure
    check_figure_dir(out)
    pa, ra, ea = _experiment_of_record(log_a)
    pb, rb, eb = _experiment_of_record(log_b)
    if ea.name != eb.name:
        raise PncliError(f"cannot compare a {ea.name} run with a {eb.name} run")
    label_a, label_b = _run_label(pa, ra), _run_label(pb, rb)
    if label_a == label_b:
        label_a, label_b = f"A: {label_a}", f"B: {label_b}"
    (ma, ca), (mb, cb) = ea.analyse(ra), eb.analyse(rb)
    doc = compare_summary(label_a, label_b, ra.metadata.get("run", {}), rb.metadata.get("run", {}), ma, mb,
                          [c.to_dict() for c in ca], [c.to_dict() for c in cb])
    figs = []
    if ea.overlays:
        make_dir(out)
        with output(fig_format, dpi):
            figs = [str(f) for f in _figures(ea, ra, Path(out), log_a, others=[(label_b, rb)], label=label_a)]
    doc["figures"] = figs
    if as_json:
        click.echo(json.dumps(to_jsonable(doc), indent=2))
        return
    click.echo(f"A: {label_a} ({pa})")
    click.echo(f"B: {label_b} ({pb})")
    rows = [("metric", "A", "B", "B - A", "B/A - 1")]
    for name, d in doc["differences"].items():
        rel = "-" if d["b_over_a_pct"] is None else f"{d['b_over_a_pct']:+.3g} %"
        rows.append((name, _fmt(d["a"]), _fmt(d["b"]), _fmt(d["b_minus_a"]), rel))
    rows.append(("checks passed", f"{doc['a']['checks_passed']}/{doc['a']['checks_total']}",
                 f"{doc['b']['checks_passed']}/{doc['b']['checks_total']}", "", ""))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        click.echo("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
    for f in figs:
        click.echo(f"figure: {f}")
    if not figs:
        click.echo(f"note: {ea.name} has no overlay figures", err=True)


#: The commands this module adds to the ``pncli`` group.
COMMANDS = (plot, compare)
