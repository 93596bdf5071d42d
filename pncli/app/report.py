"""``pncli run all``: every experiment and both sweeps on every core, and ``report.md`` beside the paper's numbers.

The report has one row per quantity the paper gives or claims, with the columns
paper | pncli | difference | check, then every figure of every run.
"""

from __future__ import annotations

import datetime as _dt
import json
import time
from concurrent.futures import FIRST_COMPLETED, wait
from pathlib import Path

from pncli.app.cli_common import (Progress, _interactive, execute_run, exit_code_of, sweep_exit_code,
                                  worst_exit_code)
from pncli.app.cli_estimation import save_from_summary
from pncli.app.sweep import Grid, parse_grid_arg, resolve_name
from pncli.app.sweep.grid import load_plan
from pncli.app.sweep.pool import RunPool
from pncli.app.sweep.run import start_sweep, validate_points
from pncli.experiments.base import experiments_dir
from pncli.experiments.registry import RUN_ALL_ORDER, RUN_ALL_SWEEPS, get_experiment
from pncli.experiments.runner import RunOptions, prepare_run
from pncli.experiments.signals import terminate_as_interrupt
from pncli.kinematics import StewartGeometry
from pncli.plant.params import load_rig
from pncli.validate import atomic_write_text, check_output_dir, claim_new_dir, claim_run_dir

__all__ = ["run_all", "report_rows"]


def _geometry_rows(rig_path=None) -> tuple[list[str], list[dict]]:
    r = load_rig(rig_path)
    s = StewartGeometry(r.geometry, r.cylinder.stroke_m).summary()
    rows, checks = [], []
    names = ["x", "y", "z", "φ (roll)", "θ (pitch)", "ψ (yaw)"]
    for i, (a, b) in enumerate(zip(s["jtj_diag"], s["paper_jtj_diag"])):
        sc, unit = (1.0, "") if i < 3 else (1e6, " mm²")
        rel = a / b - 1
        ok = abs(rel) < 0.15
        checks.append({"name": f"geometry.jtj_{i}_within_15pct", "value": abs(rel) * 100, "limit": 15.0,
                       "op": "<", "passed": ok})
        rows.append(f"| Eq. 9 JᵀJ {names[i]} | {b * sc:.3g}{unit} | {a * sc:.4g}{unit} | {rel * 100:+.1f} % | "
                    f"{'pass' if ok else 'FAIL'} (< 15 %) |")
    c = s["compliance_center_mm"][2]
    ok = abs(c - 4.6) < 0.3
    checks.append({"name": "geometry.centre_height_mm", "value": c, "limit": 0.3, "op": "|-4.6|<", "passed": ok})
    rows.append(f"| compliance centre above the bottom plane | 4.6 mm | {c:.2f} mm | {c - 4.6:+.2f} mm | "
                f"{'pass' if ok else 'FAIL'} (± 0.3 mm) |")
    ok = s["max_offdiag_ratio"] < 0.01
    checks.append({"name": "geometry.max_offdiag_ratio", "value": s["max_offdiag_ratio"], "limit": 0.01,
                   "op": "<", "passed": ok})
    rows.append(f"| JᵀJ off-diagonal | \"negligible\" | max ratio {s['max_offdiag_ratio']:.1e} | — | "
                f"{'pass' if ok else 'FAIL'} (< 0.01) |")
    return rows, checks


def _fmt(v, spec=".3g"):
    return "—" if v is None else format(v, spec)


def _check_cell(s, names) -> str:
    cs = [c for c in s["checks"] if c["name"] in names]
    if not cs:
        return "reported (not checked)"
    return ("pass" if all(c["passed"] for c in cs) else "FAIL") + " (" + ", ".join(
        f"{c['op']} {c['limit']:g}" for c in cs) + ")"


def sweep_rows(sweeps) -> list[str]:
    rows = []
    for sw in sweeps:
        t = sw["table"]
        ok = t[t["status"] == "completed"]
        if sw["plan"].startswith("sweep-contact"):
            rows.append(f"| \"any other contact point\" (K_d = 5 N/mm): worst α / β error over {len(t)} points "
                        f"({len(ok)} completed) | \"almost the same\" | {ok['alpha_err_deg'].max():.2f}° / "
                        f"{ok['beta_err_deg'].max():.2f}°; force error ≤ {ok['force_rms_err_pct'].max():.1f} %; "
                        f"loading stiffness error ≤ {ok['stiffness_err_pct'].max():.0f} % (worst at β = "
                        f"{ok.loc[ok['stiffness_err_pct'].idxmax(), 'beta_deg']:g}°) | — | reported (sweep) |")
        elif sw["plan"].startswith("sweep-kd"):
            for _, r in ok.iterrows():
                rows.append(f"| K_d = {r['kd_N_per_mm']:g} N/mm: force error / loading stiffness / hold stiffness | "
                            f"K_d = 2 \"gets worse\" | {r['force_rms_err_pct']:.1f} % / "
                            f"{r['displayed_stiffness_N_per_mm']:.2f} / {r['hold_stiffness_N_per_mm']:.2f} N/mm | "
                            f"{r['stiffness_err_pct']:.0f} % (loading) | reported (sweep) |")
            for _, r in t[t["status"] != "completed"].iterrows():
                rows.append(f"| K_d = {r['kd_N_per_mm']:g} N/mm | | {r['status']}: {r['reason']} | — | reported |")
    return rows


def report_rows(summaries: list[dict]) -> list[str]:
    """Rows of the paper-vs-pncli table for the experiments' summaries."""
    rows = []
    for s in summaries:
        m = s.get("metrics", {})
        if s["experiment"] == "identify" and m:
            rows.append(f"| Eq. 17 K_i (identified, fitted 0.2-10 Hz) | 460 N/m | {_fmt(m.get('K_i'))} N/m | "
                        f"model (Eq. 4) {_fmt(m.get('K_i_model'))} | {_check_cell(s, ('K_i_fit_vs_model_pct',))} |")
            rows.append(f"| Eq. 17 T_2 (identified) | 0.047 s | {_fmt(m.get('T2'))} s | model {_fmt(m.get('T2_model'))} s | "
                        f"{_check_cell(s, ('T2_fit_vs_model_pct',))} |")
            rows.append(f"| Eq. 4 from the controller: K_i, T_2 | 460 N/m, 0.047 s | {_fmt(m.get('K_i_model'))} N/m, "
                        f"{_fmt(m.get('T2_model'))} s | — | reported |")
        if s["experiment"] == "force-estimation" and m:
            for seg in ("push", "sine"):
                mm = m.get(seg, {})
                rows.append(f"| Fig. 9(b) force on a link, {seg}: RMS error / lag | \"agrees approximately\" | "
                            f"{_fmt(mm.get('rms_err_pct_of_peak'), '.1f')} % of peak / {_fmt(mm.get('lag_ms'), '.0f')} ms "
                            f"| — | {_check_cell(s, (seg + '.rms_err_pct_of_peak',))} |")
        if s["experiment"] == "compliance-display" and m:
            claim = '"almost satisfactory"' if m["kd"] >= 5 else '"gets worse"'
            verdict = ("pass" if all(c["passed"] for c in s["checks"]) else "FAIL") if s["checks"] \
                else "reported (not checked)"
            rows.append(f"| Fig. 10 K_d = {m['kd']:g} N/mm: α / β error, force error, displayed stiffness "
                        f"(loading / hold) | {claim} | {_fmt(m.get('alpha_err_deg'), '.2f')}° / {_fmt(m.get('beta_err_deg'), '.2f')}°, "
                        f"{_fmt(m.get('force_rms_err_pct'), '.1f')} %, {_fmt(m.get('displayed_stiffness_N_per_mm'), '.2f')} / "
                        f"{_fmt(m.get('hold_stiffness_N_per_mm'), '.2f')} N/mm | stiffness {_fmt(m.get('stiffness_err_pct'), '.0f')} % "
                        f"(loading) | {verdict} |")
        if s["experiment"] == "compliance-frequency" and m:
            rows.append(f"| Fig. 7: x, y, z curves of R coincide (Eq. 13) | \"equivalent except the static gain\" | "
                        f"model spread {_fmt(m.get('model_xyz_spread_db'), '.2f')} dB; measured vs model ≤ "
                        f"{max(v.get('max_abs_err_db_in_band', v['max_abs_err_db']) for k, v in m.items() if isinstance(v, dict)):.1f} dB "
                        "(to the checked frequency) | — | "
                        f"{'pass' if all(c['passed'] for c in s['checks']) else 'FAIL'} |")
        if s["experiment"] == "step-response":
            for ax, m in s["metrics"].items():
                if not isinstance(m, dict):
                    continue
                ok = all(c["passed"] for c in s["checks"] if c["name"].startswith(ax + "."))
                rows.append(f"| Fig. 8 step response {ax}: RMS deviation from Eq. 1 / steady-state error / "
                            f"largest cross-coupling | \"almost the same as the model\" | {_fmt(m.get('rms_dev_pct'), '.2f')} / "
                            f"{_fmt(m.get('steady_state_err_pct'), '.2f')} / {_fmt(m.get('max_cross_coupling_pct'), '.2f')} % of step | — | "
                            f"{'pass' if ok else 'FAIL'} (< 5 / 2 / 5 %) |")
    rows += kd_question_rows(summaries)
    return rows


def kd_question_rows(summaries: list[dict]) -> list[str]:
    """The paper's open question (§4.3): does K_d = 2 N/mm display worse than 5, through the force estimate?

    Read off the two compliance-display runs: the force estimate's error and the loading stiffness's
    error at each K_d.  Reported, not checked (docs/compliance.md: what the simulation shows and why).
    """
    by_kd = {s["metrics"]["kd"]: s["metrics"] for s in summaries
             if s["experiment"] == "compliance-display" and s.get("metrics")}
    if 2.0 not in by_kd or 5.0 not in by_kd:
        return []
    a, b = by_kd[2.0], by_kd[5.0]
    worse_f = a["force_rms_err_pct"] > 1.2 * b["force_rms_err_pct"]
    worse_k = a["stiffness_err_pct"] > 1.2 * b["stiffness_err_pct"]
    verdict = ("worse through the force estimate" if worse_f else "not worse through the force estimate") + \
        ("; the displayed stiffness is worse" if worse_k else "; the displayed stiffness is not worse")
    return [f"| The paper's open question: K_d = 2 \"gets worse\" than 5, through the force estimate? | "
            f"\"gets worse\" (§4.3) | force error {a['force_rms_err_pct']:.1f} % at 2 vs {b['force_rms_err_pct']:.1f} % "
            f"at 5; loading stiffness error {a['stiffness_err_pct']:.0f} % vs {b['stiffness_err_pct']:.0f} % | "
            f"{verdict} | reported (docs/compliance.md) |"]


def run_all(kw: dict, as_json: bool) -> dict:
    """Run :data:`RUN_ALL_ORDER` then :data:`RUN_ALL_SWEEPS` with the common run options ``kw``.

    identify's calibration (saved to ``<run folder>/calibration.toml``) is passed to every
    later run that estimates forces.  Writes ``report.md`` and ``summary.json``.
    """
    t0 = time.perf_counter()
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    # every input first: nothing is created on bad input
    if kw.get("out"):
        check_output_dir(kw["out"], "--out", force=bool(kw.get("force")))
    plans = []
    for plan in RUN_ALL_SWEEPS:
        exp, grids = load_plan(experiments_dir() / plan)
        cls = get_experiment(exp)
        axes = {}
        for g in grids:
            n, v = parse_grid_arg(g)
            axes[resolve_name(n, cls.Params)] = v
        plans.append((plan, exp, Grid(axes)))
    for label, name, overrides, uses_cal in RUN_ALL_ORDER:
        prepare_run(get_experiment(name), RunOptions(
            experiment=name, config=kw.get("config"), overrides=dict(overrides), backend=kw.get("backend", "sim"),
            port=kw.get("port"), seed=kw.get("seed", 0), rig=kw.get("rig"), controller=kw.get("controller"),
            calibration=kw.get("calibration"), sensor_calibration=kw.get("sensor_calibration")), check_out=False)
    for plan, exp, grid in plans:
        validate_points(exp, grid, seed=kw.get("seed", 0), calibration=kw.get("calibration"), rig=kw.get("rig"))
    lock = claim_run_dir(kw["out"], "--out", force=bool(kw.get("force"))) if kw.get("out") else \
        claim_new_dir(Path("logs"), "all")
    try:
        return _run_all_in(lock.folder, stamp, plans, kw, as_json, t0)
    finally:
        lock.release()


def _run_one(name: str, overrides: dict, args: dict) -> dict:
    """Task of a worker process: one experiment run under the run contract (no progress bar)."""
    return execute_run(name, True, dict(overrides), **args)


def _run_all_in(root: Path, stamp: str, plans, kw: dict, as_json: bool, t0: float) -> dict:
    """The experiments and both sweeps on one pool of worker processes (one per core).

    The runs that do not need identify's calibration start at once; those that do (and
    the sweeps' points) once identify has finished and its calibration is saved.  The
    report lists them in :data:`RUN_ALL_ORDER` whatever order they finished in.  An
    interrupt (Ctrl-C, SIGTERM, SIGHUP) stops every run in flight as it stops one run
    (valves vented, record finalised), runs nothing more and writes the report of what
    finished (exit 130).
    """
    cal_path = root / "calibration.toml"
    n_points = sum(len(grid.points()) for _, _, grid in plans)
    bar = Progress(len(RUN_ALL_ORDER) + n_points, f"{'run all':>18s}") \
        if not as_json and _interactive() else None
    tick = bar.update if bar is not None else None

    def args_for(label: str, uses_cal: bool) -> dict:
        return dict(kw, out=root / label, calibration=str(cal_path) if uses_cal and cal_path.is_file() else
                    kw.get("calibration"))

    futures: dict = {}      # label -> future
    started: list = []      # (plan, experiment, grid, PendingSweep)
    sweeps = []
    interrupted = False
    try:
        with terminate_as_interrupt(), RunPool() as pool:
            for label, name, overrides, uses_cal in RUN_ALL_ORDER:
                if not uses_cal:
                    futures[label] = pool.submit(_run_one, name, overrides, args_for(label, False))
            waiting = dict((f, label) for label, f in futures.items())
            dependents = [r for r in RUN_ALL_ORDER if r[3]]
            while waiting:
                done, _ = wait(list(waiting), return_when=FIRST_COMPLETED)
                for fut in done:
                    label = waiting.pop(fut)
                    s = fut.result()
                    if tick:
                        tick(1)
                    name = next(r[1] for r in RUN_ALL_ORDER if r[0] == label)
                    if name == "identify":
                        if s["status"] == "completed":
                            # the bar is identify's own coherence check (checks.coherence_min of its file)
                            thr = next(float(c["limit"]) for c in s["checks"] if c["name"] == "coherence_min")
                            try:
                                save_from_summary(s, cal_path, thr)
                            except Exception as exc:  # noqa: BLE001 - the report says so
                                s.setdefault("notes", []).append(f"calibration not saved: {exc}")
                        for dlabel, dname, doverrides, _ in dependents:
                            futures[dlabel] = pool.submit(_run_one, dname, doverrides, args_for(dlabel, True))
                            waiting[futures[dlabel]] = dlabel
                        for plan, exp, grid in plans:
                            started.append((plan, exp, grid, start_sweep(
                                exp, grid, root / Path(plan).stem, seed=kw.get("seed", 0),
                                calibration=str(cal_path) if cal_path.is_file() else None, rig=kw.get("rig"),
                                pool=pool, progress=tick)))
                        dependents = []
            while started:
                plan, exp, grid, pending = started[0]
                res = pending.result()
                started.pop(0)
                sweeps.append({"plan": plan, "experiment": exp, "grid": grid.axes, "parquet": str(res.parquet),
                               "figure": str(res.figure) if res.figure else None, "table": res.table})
    except KeyboardInterrupt:
        interrupted = True
    finally:
        for *_, pending in started:
            pending.close()
        if bar is not None:
            bar.close()
    summaries = []
    for label, _name, _overrides, _uses_cal in RUN_ALL_ORDER:
        fut = futures.get(label)
        if fut is None or fut.cancelled() or not fut.done() or fut.exception() is not None:
            continue
        s = fut.result()
        s["label"] = label
        summaries.append(s)
    g_rows, g_checks = _geometry_rows(kw.get("rig"))
    checks = g_checks + [dict(c, name=f"{s['label']}.{c['name']}") for s in summaries for c in s["checks"]]
    wall = time.perf_counter() - t0
    lines = ["# pncli: the paper's experiments", "",
             f"Run {stamp}; backend {kw.get('backend', 'sim')}; {wall:.0f} s wall. Every figure below was drawn "
             "from its run's MCAP record (`pncli plot LOG` redraws it).", "",
             f"Checks: {sum(c['passed'] for c in checks)} of {len(checks)} passed.", "",
             "| quantity | paper | pncli | difference | check |", "|---|---|---|---|---|"]
    lines += g_rows + report_rows(summaries) + sweep_rows(sweeps)
    lines.append("")
    for s in summaries:
        lines.append(f"## {s['label']} ({s['status']}, {s.get('wall_s', 0):.1f} s wall)")
        lines.append("")
        if s.get("reason"):
            lines += [f"Reason: {s['reason']}", ""]
        lines.append(f"Record: `{s.get('record', '')}`")
        lines.append("")
        for f in s.get("figures", []):
            lines += [f"![{Path(f).stem}]({_rel(f, root)})", ""]
    for sw in sweeps:
        lines += [f"## sweep {sw['plan']} ({sw['experiment']})", "", f"Table: `{sw['parquet']}`", ""]
        if sw["figure"]:
            lines += [f"![sweep]({_rel(sw['figure'], root)})", ""]
    report = root / "report.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    # the experiments' runs and the report's checks decide; the sweeps are reported rows of the
    # report (a point that stopped for safety, K_d = 1 N/mm beyond the stroke, or a K_d the checks
    # do not hold for, is data shown there), so they count only when interrupted (130) or when a
    # point crashed (status "failed": 3)
    sweep_codes = [130 if sweep_exit_code(sw["table"]) == 130 else
                   3 if (sw["table"]["status"] == "failed").any() else 0 for sw in sweeps]
    code = worst_exit_code([exit_code_of(s) for s in summaries] + sweep_codes
                           + [0 if all(c["passed"] for c in checks) else 1] + ([130] if interrupted else []))
    combined = {"experiments": summaries, "checks": checks, "report": str(report), "log": str(root),
                "wall_s": round(wall, 1), "exit_code": code,
                "sweeps": [{k: v for k, v in sw.items() if k != "table"} for sw in sweeps]}
    atomic_write_text(root / "summary.json", json.dumps(combined, indent=2, default=str) + "\n")
    return json.loads(json.dumps(combined, default=str))


def _rel(f, root: Path):
    fp = Path(f).resolve()
    return fp.relative_to(root.resolve()) if fp.is_relative_to(root.resolve()) else fp
