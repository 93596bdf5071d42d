"""Two runs of one experiment side by side: their metrics, checks and the differences.

Used by ``pncli compare A B``: each record is analysed again (the experiment's
``analyse``, from the record alone), so both runs are measured by the same code.
"""

from __future__ import annotations

import math

__all__ = ["flatten", "metric_differences", "compare_summary"]


def _number(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v)


def flatten(metrics: dict, prefix: str = "") -> dict:
    """Nested metrics as one level, names joined with ``.`` (``{"z": {"rms": 1}}`` -> ``{"z.rms": 1}``)."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def metric_differences(a: dict, b: dict) -> dict:
    """``name -> {"a", "b", "b_minus_a", "b_over_a_pct"}`` for every metric of either run.

    ``b_minus_a`` is None unless both are numbers; ``b_over_a_pct`` = 100 (b - a) / |a|,
    None when ``a`` is 0 or not a number.  Non-numeric metrics are shown, not differenced;
    nested metrics are flattened (:func:`flatten`).
    """
    a, b = flatten(a), flatten(b)
    out = {}
    for name in list(a) + [k for k in b if k not in a]:
        va, vb = a.get(name), b.get(name)
        na, nb = _number(va), _number(vb)
        diff = nb - na if na is not None and nb is not None else None
        rel = 100.0 * diff / abs(na) if diff is not None and na and math.isfinite(na) else None
        out[name] = {"a": va, "b": vb, "b_minus_a": diff, "b_over_a_pct": rel}
    return out


def compare_summary(label_a: str, label_b: str, run_a: dict, run_b: dict, metrics_a: dict, metrics_b: dict,
                    checks_a: list, checks_b: list) -> dict:
    """The ``pncli compare --json`` document.

    Parameters
    ----------
    label_a, label_b : str
        The runs' names (backend and run folder).
    run_a, run_b : dict
        The records' ``run`` metadata.
    metrics_a, metrics_b : dict
    checks_a, checks_b : list of dict
        As in ``summary.json``: ``{"name", "value", "limit", "passed", ...}``.
    """
    ca, cb = {c["name"]: c for c in checks_a}, {c["name"]: c for c in checks_b}
    checks = {n: {"a_passed": ca.get(n, {}).get("passed"), "b_passed": cb.get(n, {}).get("passed"),
                  "limit": (ca.get(n) or cb.get(n) or {}).get("limit")} for n in list(ca) + [k for k in cb if k not in ca]}

    def run(label, r, m, c):
        return {"label": label, "experiment": r.get("experiment"), "backend": r.get("backend"),
                "seed": r.get("seed"), "created_utc": r.get("created_utc"), "metrics": m, "checks": c,
                "checks_passed": sum(bool(x.get("passed")) for x in c), "checks_total": len(c)}
    return {"a": run(label_a, run_a, metrics_a, checks_a), "b": run(label_b, run_b, metrics_b, checks_b),
            "differences": metric_differences(metrics_a, metrics_b), "checks": checks}
