"""``pncli fit-rig``: the command (registered by :mod:`pncli.app.cli`)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import click

from pncli.config.presets import resolve_rig
from pncli.errors import PncliError
from pncli.validate import check_output_file, check_scheduler_url

__all__ = ["fit_rig_command"]


def _log(as_json):
    def say(s):
        if not as_json:
            click.echo(s, err=True)
    return say


def _resolve_log(p: str) -> Path:
    q = Path(p)
    if q.is_dir() and (q / "record.mcap").is_file():
        return q / "record.mcap"
    return q


@click.command("fit-rig", short_help="Fit the rig's physical parameters to its own records.")
@click.argument("logs", nargs=-1, metavar="LOG...")
@click.option("--params", "params", default=None, metavar="NAME,...",
              help="Parameters to estimate (default: mass, coulomb, viscous, supply_conductance, "
                   "exhaust_conductance, dead_volume, spring_preload, opening_delay). See docs/fit-rig.md.")
@click.option("--rig", default=None, metavar="paper|light|PATH", help="Start rig (the prior): a preset or a rig file.")
@click.option("--out", default="fitted-rig.toml", show_default=True, type=click.Path(),
              help="The fitted rig file; the figures go beside it (<stem>-<record>.png).")
@click.option("--validate", "held_out", multiple=True, metavar="LOG",
              help="A held-out record: not fitted, its residual reported for the start and fitted rigs.")
@click.option("--horizon", "horizon_s", default=3.0, show_default=True, type=float,
              help="Seconds of a closed-loop record replayed open loop (0: all; open-loop records: all).")
@click.option("--target", type=click.Choice(["paper"]), default=None,
              help="Fit to the paper's reported numbers (Eq. 17's K_i, T_2) instead of records.")
@click.option("--workers", default=None, type=click.IntRange(0, 64),
              help="Local Dask workers (default: one per core; 0: no cluster, this process).")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT", help="An existing Dask scheduler.")
@click.option("--max-steps", "max_nfev", default=60, show_default=True, type=click.IntRange(1, 1000),
              help="Largest number of least-squares steps.")
@click.option("--json", "as_json", is_flag=True, help="The result as JSON on stdout.")
def fit_rig_command(logs, params, rig, out, held_out, horizon_s, target, workers, scheduler, max_nfev, as_json):
    """Estimate named physical parameters of the rig from its records (docs/fit-rig.md).

    The simulator replays what each LOG says the valves were commanded and its
    parameters are fitted (least squares, log-scaled and bounded, the Jacobian's
    simulations on a Dask cluster) until the simulated rods and pressures match the
    recorded ones.  Writes the fitted rig file (--out), a figure per record, and prints
    each parameter with its standard error; parameters the records cannot identify are
    named and kept at their prior.  Exit 0 when the fitted rig reproduces every record
    (fitted and held out) at least as well as the start rig, 1 otherwise.
    """
    from pncli.fitrig.params import parse_names  # slow (numba): on use, so `pncli --help` is fast
    from pncli.plant.params import load_rig  # slow (numba): on use, so `pncli --help` is fast

    if horizon_s < 0 or horizon_s > 600:
        raise PncliError(f"--horizon {horizon_s:g}: must be within 0..600 s")
    choice = resolve_rig(rig)
    rig0 = load_rig(rig)
    if target:
        if logs or held_out:
            raise PncliError("--target paper fits the paper's numbers; give no LOG and no --validate")
        from pncli.fitrig.target import fit_paper_target  # slow (numba): on use, so `pncli --help` is fast
        names = parse_names(params) if params else ("mass", "viscous")
        check_output_file(out, "--out")
        if scheduler is not None:
            check_scheduler_url(scheduler)
        client = cluster = None
        if workers != 0 or scheduler:
            from pncli.app.sweep.run import _connect  # slow (numba): on use, so `pncli --help` is fast
            client, cluster = _connect(scheduler, workers)
        try:
            res = fit_paper_target(rig0, names, client=client, log=_log(as_json), max_nfev=max_nfev)
        finally:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
        from pncli.fitrig.output import write_rig_toml  # slow (numba): on use, so `pncli --help` is fast
        write_rig_toml(out, choice.rig, res["fit"].rig, res["fit"], ["the paper's Eq. 17 (K_i 460 N/m, T_2 0.047 s)"])
        res["rig_file"] = str(out)
        _print_target(res, as_json)
        return 0
    if not logs:
        raise PncliError("fit-rig needs at least one LOG (a record.mcap or its run folder), or --target paper")
    names = parse_names(params)
    if scheduler is not None:
        check_scheduler_url(scheduler)
    check_output_file(out, "--out")
    from pncli.fitrig.records import load_fit_record  # slow (numba): on use, so `pncli --help` is fast
    paths = [_resolve_log(p) for p in logs]
    vpaths = [_resolve_log(p) for p in held_out]
    records = [load_fit_record(p, rig0) for p in paths]
    validation = [load_fit_record(p, rig0) for p in vpaths]
    from pncli.fitrig.fit import FitConfig, fit_rig, rms_report  # slow (numba): on use, so `pncli --help` is fast
    from pncli.fitrig.output import record_figure, write_rig_toml  # slow (numba): on use, so `pncli --help` is fast
    from pncli.fitrig.simulate import ReplayOptions, rest_offsets, simulate_record, sensor_sigma  # slow (numba): on use, so `pncli --help` is fast
    opts = ReplayOptions(horizon_s=horizon_s)
    cfg = FitConfig(names=names, opts=opts, max_nfev=max_nfev)
    say = _log(as_json)
    client = cluster = None
    if workers != 0 or scheduler:
        from pncli.app.sweep.run import _connect  # slow (numba): on use, so `pncli --help` is fast
        client, cluster = _connect(scheduler, workers)
    try:
        res = fit_rig(records, rig0, cfg, client=client, log=say)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    fitted = dataclasses.replace(res.rig, name=f"{rig0.name}-fitted")
    labels = [r.label for r in records]
    outp = write_rig_toml(out, choice.rig, fitted, res, labels)
    sigma = sensor_sigma(rig0)
    before = rms_report(rig0, records + validation, opts, sigma, offsets_rig=rig0)
    after = rms_report(fitted, records + validation, opts, sigma, offsets_rig=rig0)
    figs = []
    stem = outp.with_suffix("")
    for rec in records + validation:
        off = rest_offsets(rec, rig0)
        b = simulate_record(rig0, rec, opts, off)
        a = simulate_record(fitted, rec, opts, off)
        kind = "held out" if rec in validation else "fitted"
        figs.append(record_figure(rec, b, a, f"{stem}-{rec.label}.png",
                                  f"{rec.label} ({rec.experiment}, {kind}): recorded, start rig {rig0.name}, fitted rig"))
    rows = []
    for rec, b, a in zip(records + validation, before, after):
        rows.append({"record": str(rec.path), "label": rec.label, "held_out": rec in validation,
                     "start_rms_sigma": b["residual_rms_sigma"], "fitted_rms_sigma": a["residual_rms_sigma"],
                     "start_rod_rms_m": b["rod_rms_m"], "fitted_rod_rms_m": a["rod_rms_m"],
                     "start_pressure_rms_Pa": b["pressure_rms_Pa"], "fitted_pressure_rms_Pa": a["pressure_rms_Pa"]})
    ok = res.converged and all(r["fitted_rms_sigma"] <= r["start_rms_sigma"] * 1.0001 for r in rows)
    summary = {"rig_file": str(outp), "start_rig": str(choice.rig), "figures": figs, "records": rows,
               "passed": ok, **res.to_dict()}
    if as_json:
        click.echo(json.dumps(summary, indent=2, default=float))
    else:
        _print_fit(summary)
    return 0 if ok else 1


def _print_fit(s: dict) -> None:
    from pncli.fitrig.params import PARAMETERS  # slow (numba): on use, so `pncli --help` is fast
    click.echo(f"{'parameter':22s} {'prior':>11s} {'fitted':>11s} {'s.e.':>7s} {'resol.':>7s}  unit")
    for n in s["parameters"]:
        u = PARAMETERS[n].unit
        if n in s["unidentified"]:
            click.echo(f"{n:22s} {s['prior'][n]:11.4g} {'(prior)':>11s} {'-':>7s} {'-':>7s}  {u}   not identifiable: "
                       f"{s['unidentified'][n]}")
        else:
            click.echo(f"{n:22s} {s['prior'][n]:11.4g} {s['value'][n]:11.4g} {s['rel_se'][n] * 100:6.2g}% "
                       f"{s['resolution'][n] * 100:6.2g}%  {u}")
    for c in s["correlations"]:
        click.echo(f"correlated: {c['a']} and {c['b']} (r = {c['r']:+.2f})")
    click.echo(f"{'record':28s} {'':9s} {'start rig':>26s} {'fitted rig':>26s}")
    for r in s["records"]:
        kind = "held out" if r["held_out"] else "fitted"
        click.echo(f"{r['label']:28s} {kind:9s} {r['start_rms_sigma']:9.3g} sigma "
                   f"({r['start_rod_rms_m'] * 1e6:7.3g} um) {r['fitted_rms_sigma']:9.3g} sigma "
                   f"({r['fitted_rod_rms_m'] * 1e6:7.3g} um)")
    click.echo(f"{s['simulations']} simulations, {s['nfev']} least-squares steps, {s['wall_s']:.1f} s")
    click.echo(f"rig: {s['rig_file']}")
    for f in s["figures"]:
        click.echo(f"figure: {f}")


def _print_target(res: dict, as_json: bool) -> None:
    if as_json:
        d = {k: v for k, v in res.items() if k != "fit"}
        d.update(res["fit"].to_dict())
        click.echo(json.dumps(d, indent=2, default=float))
        return
    f = res["fit"]
    click.echo(f"{'parameter':12s} {'start':>9s} {'fitted':>9s} {'s.e.':>6s} {'paper preset':>13s} {'fitted/preset':>14s}")
    for n in f.names:
        if n in f.unidentified:
            click.echo(f"{n:12s} {f.prior[n]:9.4g} {'(start)':>9s}   not identifiable: {f.unidentified[n]}")
            continue
        click.echo(f"{n:12s} {f.prior[n]:9.4g} {f.value[n]:9.4g} {f.rel_se[n] * 100:5.2g}% {res['preset'][n]:13.4g} "
                   f"{(f.value[n] / res['preset'][n] - 1) * 100:+13.1f}%")
    for k, (val, paper) in res["targets"].items():
        click.echo(f"{k:12s} fitted rig {val:9.4g}   paper {paper:9.4g}   paper preset {res['preset_identify'][k]:9.4g}")
    click.echo(f"{f.simulations} simulated identify runs, {f.nfev} least-squares steps, {f.wall_s:.0f} s")
    click.echo(f"rig: {res['rig_file']}")
