"""``pncli run all``: every experiment in order, and ``report.md`` beside the paper's numbers.

The report has one row per quantity the paper gives or claims, with the columns
paper | pncli | difference | check, then every figure of every run.
"""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

import numpy as np

from pncli.experiments.registry import RUN_ALL_ORDER

__all__ = ["run_all", "report_rows"]


def _geometry_rows(rig_path=None) -> tuple[list[str], list[dict]]:
    from pncli.kinematics import StewartGeometry
    from pncli.plant.params import load_rig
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


def report_rows(summaries: list[dict]) -> list[str]:
    """Rows of the paper-vs-pncli table for the experiments' summaries."""
    rows = []
    for s in summaries:
        if s["experiment"] == "step-response":
            for ax, m in s["metrics"].items():
                ok = all(c["passed"] for c in s["checks"] if c["name"].startswith(ax + "."))
                rows.append(f"| Fig. 8 step response {ax}: RMS deviation from Eq. 1 / steady-state error / "
                            f"largest cross-coupling | \"almost the same as the model\" | {m['rms_dev_pct']:.2f} / "
                            f"{m['steady_state_err_pct']:.2f} / {m['max_cross_coupling_pct']:.2f} % of step | — | "
                            f"{'pass' if ok else 'FAIL'} (< 5 / 2 / 5 %) |")
    return rows


def run_all(run_one, out: Path | None = None) -> dict:
    """Run :data:`RUN_ALL_ORDER` with ``run_one(name, out_dir) -> summary``; write report.md."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    root = Path(out) if out else Path("logs") / f"{stamp}-all"
    root.mkdir(parents=True, exist_ok=True)
    summaries = [run_one(name, root / name) for name in RUN_ALL_ORDER]
    g_rows, g_checks = _geometry_rows()
    checks = g_checks + [dict(c, name=f"{s['experiment']}.{c['name']}") for s in summaries for c in s["checks"]]
    lines = ["# pncli: the paper's experiments", "",
             f"Run {stamp}; backend {summaries[0]['backend'] if summaries else '?'}. Every figure below was drawn "
             "from its run's MCAP record (`pncli plot LOG` redraws it).", "",
             f"Checks: {sum(c['passed'] for c in checks)} of {len(checks)} passed.", "",
             "| quantity | paper | pncli | difference | check |", "|---|---|---|---|---|"]
    lines += g_rows + report_rows(summaries)
    lines.append("")
    for s in summaries:
        lines.append(f"## {s['experiment']} ({s['status']}, {s.get('wall_s', 0):.1f} s wall)")
        lines.append("")
        lines.append(f"Record: `{s['record']}`")
        lines.append("")
        for f in s.get("figures", []):
            fp = Path(f).resolve()
            rel = fp.relative_to(root.resolve()) if fp.is_relative_to(root.resolve()) else fp
            lines.append(f"![{fp.stem}]({rel})")
            lines.append("")
    report = root / "report.md"
    report.write_text("\n".join(lines) + "\n")
    combined = {"experiments": summaries, "checks": checks, "report": str(report), "log": str(root)}
    (root / "summary.json").write_text(json.dumps(combined, indent=2) + "\n")
    return combined
