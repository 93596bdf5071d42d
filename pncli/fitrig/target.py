"""``pncli fit-rig --target paper``: the estimator aimed at the paper's reported numbers.

The paper never states its platform's mass or its link damping; the paper preset infers
them from Eq. 17 (``K_i`` = 460 N/m, ``T_2`` = 0.047 s, shared/notes/paper-rig.md).
Here the same least squares (:func:`pncli.fitrig.fit.fit_core`) moves the start rig's
parameters until a *simulated* ``pncli identify`` (the whole experiment: multisine link
force, the Fig. 3 servo of the paper preset's controller file, the Eq. 17 fit) returns
the paper's ``K_i`` and ``T_2``.  The residuals are ``log(K_i / 460)`` and
``log(T_2 / 0.047)`` over a 1 % tolerance (the paper's two significant figures), taken
as their standard deviation, so the standard errors say how well 1 %-uncertain numbers
pin the parameters.  Two numbers identify two parameters: mass
and viscous damping; a third (Coulomb friction) is named as not identifiable by the
same SVD test as for records (the paper bounds it only through Fig. 8's tracking).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from pncli.experiments.registry import get_experiment
from pncli.experiments.runner import RunOptions, run_experiment
from pncli.fitrig.fit import FitConfig, check_priors, fit_core
from pncli.fitrig.params import PARAMETERS, get_value
from pncli.plant.params import RigParams, load_rig

__all__ = ["PAPER_TARGETS", "rig_to_toml", "identify_metrics", "fit_paper_target"]

#: paper Eq. 17: metric name of ``pncli identify`` -> the paper's value
PAPER_TARGETS = {"K_i": 460.0, "T2": 0.047}
_TOL = 0.01


def rig_to_toml(rig: RigParams) -> str:
    """A plain rig file (values only) of ``rig``."""
    d = rig.to_dict()
    lines = [f"name = {rig.name!r}".replace("'", '"')]
    for sec, vals in d.items():
        if isinstance(vals, dict):
            lines.append(f"\n[{sec}]")
            lines += [f"{k} = {float(v)!r}" for k, v in vals.items()]
    return "\n".join(lines) + "\n"


def identify_metrics(rig: RigParams, seed: int = 0) -> dict:
    """Run ``pncli identify`` on the simulator with ``rig`` (in a temporary folder); its metrics."""
    with tempfile.TemporaryDirectory(prefix="pncli-fit-target-") as d:
        p = Path(d) / "rig.toml"
        p.write_text(rig_to_toml(rig))
        opts = RunOptions(experiment="identify", rig=p, out=Path(d) / "run", seed=seed, progress=False,
                          logs_dir=Path(d))
        s = run_experiment(get_experiment("identify"), opts)
    return dict(s.get("metrics", {}), status=s.get("status"))


def _residual(rig: RigParams) -> np.ndarray:
    try:
        m = identify_metrics(rig)
        return np.array([math.log(float(m[k]) / v) / _TOL for k, v in PAPER_TARGETS.items()])
    except Exception:   # a candidate the experiment refuses or that stops for safety: far from the target
        return np.full(len(PAPER_TARGETS), 1e3)


class _TargetEvaluator:
    def __init__(self, client=None):
        self.client = client
        self.simulations = 0

    def __call__(self, rigs):
        self.simulations += len(rigs)
        if self.client is None:
            return [_residual(r) for r in rigs]
        return self.client.gather([self.client.submit(_residual, r, pure=False) for r in rigs])


def fit_paper_target(rig0: RigParams, names, client=None, log=None, max_nfev: int = 20) -> dict:
    """Fit ``names`` so that a simulated identify gives the paper's Eq. 17 numbers."""
    check_priors(rig0, names)
    cfg = FitConfig(names=tuple(names), rel_step=0.03, max_nfev=max_nfev, unit_variance=True)
    res = fit_core(_TargetEvaluator(client), rig0, cfg, log)
    m = identify_metrics(res.rig)
    preset = load_rig("paper")
    mp = identify_metrics(preset)
    return {"fit": res, "targets": {k: (float(m[k]), v) for k, v in PAPER_TARGETS.items()},
            "preset_identify": {k: float(mp[k]) for k in PAPER_TARGETS},
            "preset": {n: get_value(preset, n) for n in names},
            "units": {n: PARAMETERS[n].unit for n in names}}
