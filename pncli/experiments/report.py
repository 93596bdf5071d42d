"""``pncli run all``: every experiment in order, and ``report.md`` beside the paper's numbers."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

from pncli.experiments.registry import RUN_ALL_ORDER

__all__ = ["run_all"]


def run_all(run_one, out: Path | None = None) -> dict:
    """Run :data:`RUN_ALL_ORDER` with ``run_one(name, out_dir) -> summary``; write report.md."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    root = Path(out) if out else Path("logs") / f"{stamp}-all"
    root.mkdir(parents=True, exist_ok=True)
    summaries = []
    for name in RUN_ALL_ORDER:
        summaries.append(run_one(name, root / name))
    checks = [dict(c, name=f"{s['experiment']}.{c['name']}") for s in summaries for c in s["checks"]]
    lines = ["# pncli: the paper's experiments", "",
             f"Run {stamp}; every figure below was made from its run's MCAP record.", "",
             "| quantity | paper | pncli | difference | check |", "|---|---|---|---|---|"]
    for s in summaries:
        if s["experiment"] == "step-response":
            for ax, m in s["metrics"].items():
                ok = all(c["passed"] for c in s["checks"] if c["name"].startswith(ax + "."))
                lines.append(f"| step response {ax}: RMS deviation from Eq. 1 | \"almost the same\" | "
                             f"{m['rms_dev_pct']:.2f} % of step | — | {'pass' if ok else 'FAIL'} |")
    lines.append("")
    for s in summaries:
        lines.append(f"## {s['experiment']} ({s['status']})")
        lines.append("")
        for f in s.get("figures", []):
            rel = Path(f).resolve().relative_to(root.resolve()) if Path(f).resolve().is_relative_to(root.resolve()) else f
            lines.append(f"![{Path(f).stem}]({rel})")
        lines.append("")
    report = root / "report.md"
    report.write_text("\n".join(lines) + "\n")
    combined = {"experiments": summaries, "checks": checks, "report": str(report)}
    (root / "summary.json").write_text(json.dumps(combined, indent=2) + "\n")
    return combined
