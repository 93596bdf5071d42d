"""Least squares on scaled, bounded rig parameters, its Jacobian spread over Dask.

The unknowns are ``theta_i = log(p_i / prior_i)``: 0 at the start rig, one unit a
factor e, so a Jacobian column is the residual's sensitivity to a relative change and
the columns are comparable.  :func:`scipy.optimize.least_squares` (``trf``, bounds
from :func:`pncli.fitrig.params.bounds`) gets the Jacobian from :class:`Evaluator`:
forward differences, one simulation per (parameter, record) pair, all submitted at
once to the Dask cluster (or run in this process with ``workers=0``).

Identifiability (docs/fit-rig.md):

1. at the start rig, the parameters whose columns make the Jacobian near singular
   (smallest singular value below ``rcond`` times the largest, the parameter with the
   largest share of that singular vector first) are named and left at their prior;
2. after the fit, ``cov = s^2 (J^T J)^-1`` (``s^2`` the residual mean square) gives
   each parameter's relative standard error ``se``, and its *resolution*: the relative
   change of it, the others refitted, whose effect on the readings is as large as the
   misfit left beyond the sensor noise (``sqrt(|r|^2 - m)``, ``r`` in sigmas, ``m``
   readings; zero when the fit is down to the noise the start rig declares).  A
   parameter with ``se > max_rel_se`` (10 %) or a resolution above ``max_resolution``
   (5 %) is put back to its prior, named, and the others refitted: its effect is
   smaller than what the model already gets wrong (a sensor offset, the replay), so its
   value would be that error's, not the rig's.  Pairs with ``|correlation| > 0.9`` are
   reported.

:func:`fit_rig` first fits the records cut to their first ``warm_s`` seconds (open-loop
records; a long replay from a far start has local minima), then the whole records.

The standard errors assume white residuals; model error and the replay's window
starts make them correlated, so they are lower bounds (docs/fit-rig.md).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from pncli.errors import PncliError
from pncli.fitrig.params import bounds, get_value, with_values
from pncli.fitrig.records import FitRecord
from pncli.fitrig.simulate import ReplayOptions, residual, rest_offsets, sensor_sigma, simulate_record
from pncli.plant.params import RigParams

__all__ = ["FitConfig", "FitResult", "Evaluator", "fit_rig", "fit_core", "check_priors", "identifiability", "record_residual", "rms_report"]


def record_residual(rig: RigParams, rec: FitRecord, opts: ReplayOptions, sigma, offsets) -> np.ndarray:
    """One simulation (a Dask task): the weighted residual of ``rec`` on ``rig``."""
    return residual(rig, rec, opts, sigma, offsets)


class Evaluator:
    """Runs the simulations of a batch of candidate rigs over every record.

    ``client`` is a :class:`dask.distributed.Client` (the records are scattered to its
    workers once) or None: everything in this process.
    """

    def __init__(self, records: list[FitRecord], opts: ReplayOptions, sigma, offsets, client=None):
        self.records = records
        self.opts = opts
        self.sigma = sigma
        self.offsets = offsets
        self.client = client
        self.simulations = 0
        self._recs = records
        if client is not None:
            self._recs = client.scatter(records, broadcast=True)

    def __call__(self, rigs: list[RigParams]) -> list[np.ndarray]:
        """One concatenated residual (over the records) per rig."""
        nr = len(self.records)
        self.simulations += nr * len(rigs)
        if self.client is None:
            flat = [record_residual(rg, rec, self.opts, self.sigma, off)
                    for rg in rigs for rec, off in zip(self.records, self.offsets)]
        else:
            futs = [self.client.submit(record_residual, rg, rec, self.opts, self.sigma, off, pure=False)
                    for rg in rigs for rec, off in zip(self._recs, self.offsets)]
            flat = self.client.gather(futs)
        return [np.concatenate(flat[i * nr:(i + 1) * nr]) for i in range(len(rigs))]


@dataclass(frozen=True)
class FitConfig:
    names: tuple[str, ...]
    opts: ReplayOptions = ReplayOptions()
    rel_step: float = 0.03        # forward-difference step in theta (3 %)
    rcond: float = 1e-3
    max_rel_se: float = 0.10
    max_resolution: float = 0.05
    corr_report: float = 0.9
    max_nfev: int = 60
    warm_s: float = 8.0           # warm-up stage: open-loop records cut to their first warm_s (0: none)
    unit_variance: bool = False   # the residuals are in known standard deviations: s^2 = 1 (--target)


@dataclass
class FitResult:
    names: tuple[str, ...]                # requested
    fitted: tuple[str, ...]               # estimated
    unidentified: dict[str, str]          # name -> why it was kept at its prior
    prior: dict[str, float]
    value: dict[str, float]
    rel_se: dict[str, float]              # standard error / value, fitted parameters
    resolution: dict[str, float]          # relative change whose effect equals the whole misfit
    correlations: list[tuple[str, str, float]]
    rms_before: float                     # residual RMS in sigmas, fit records
    rms_after: float
    rig: RigParams
    converged: bool = True
    nfev: int = 0
    simulations: int = 0
    wall_s: float = 0.0
    history: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"parameters": list(self.names), "fitted": list(self.fitted), "unidentified": self.unidentified,
                "prior": self.prior, "value": self.value, "rel_se": self.rel_se,
                "resolution": self.resolution,
                "correlations": [{"a": a, "b": b, "r": r} for a, b, r in self.correlations],
                "rms_before_sigma": self.rms_before, "rms_after_sigma": self.rms_after, "nfev": self.nfev,
                "converged": self.converged,
                "simulations": self.simulations, "wall_s": self.wall_s}


def _rms(r) -> float:
    return float(np.sqrt(np.mean(np.square(r)))) if len(r) else 0.0


def _cov(J, s2):
    JtJ = J.T @ J
    try:
        return s2 * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        return np.full_like(JtJ, np.inf)


def _resolution(se, r, s2):
    """Relative change of each parameter (others refitted) whose effect on the readings equals the
    misfit beyond the sensor noise, ``sqrt(max(|r|^2 - m, 0))`` (r in sigmas)."""
    excess = math.sqrt(max(float(r @ r) - r.size, 0.0))
    return se / math.sqrt(s2) * excess if s2 > 0 else np.zeros_like(se)


def _weak_by_svd(J, names, rcond) -> dict[str, str]:
    """Drop, one at a time, the parameter dominating the weakest direction while cond > 1/rcond."""
    active = list(range(len(names)))
    out = {}
    while active:
        Js = J[:, active]
        norms = np.linalg.norm(Js, axis=0)
        if np.any(norms == 0):
            k = int(np.argmin(norms))
            out[names[active[k]]] = "the records do not respond to it (zero Jacobian column)"
            active.pop(k)
            continue
        _, s, Vt = np.linalg.svd(Js / norms, full_matrices=True)
        s = np.concatenate([s, np.zeros(Vt.shape[0] - s.size)])   # fewer readings than parameters
        if s[-1] >= rcond * s[0] or len(active) == 1:
            break
        k = int(np.argmax(np.abs(Vt[-1])))
        partners = [names[active[i]] for i in np.argsort(-np.abs(Vt[-1])) if i != k][:2]
        out[names[active[k]]] = (f"near-singular Jacobian (singular value ratio {s[-1] / s[0]:.1e}); "
                                 f"confounded with {', '.join(partners)}")
        active.pop(k)
    return out


def fit_rig(records: list[FitRecord], rig0: RigParams, cfg: FitConfig, client=None, log=None) -> FitResult:
    """Fit ``cfg.names`` of ``rig0`` to ``records``; see the module docstring."""
    check_priors(rig0, cfg.names)
    sigma = sensor_sigma(rig0)
    offsets = [rest_offsets(r, rig0) for r in records]
    ev = Evaluator(records, cfg.opts, sigma, offsets, client)
    warm = None
    if cfg.warm_s > 0 and any(r.experiment == "open-loop" and r.duration_s > 1.5 * cfg.warm_s for r in records):
        warm = Evaluator(records, dataclasses.replace(cfg.opts, open_loop_horizon_s=cfg.warm_s), sigma, offsets,
                         client)
        warm._recs = ev._recs   # scattered once
    return fit_core(ev, rig0, cfg, log, warm_ev=warm)


def check_priors(rig0: RigParams, names) -> None:
    for n in names:
        if not get_value(rig0, n) > 0:
            raise PncliError(f"--params {n}: the start rig's value is {get_value(rig0, n):g}; the fit scales "
                             "from a positive prior (give a start rig with a positive value)")


def identifiability(records: list[FitRecord], rig0: RigParams, cfg: FitConfig, client=None) -> dict:
    """What the records can tell at the start rig, before any fit.

    Returns, per parameter, the relative standard error the records would give with
    white sensor noise only (``sqrt(diag (J^T J)^-1)``, a lower bound) and the
    parameters the SVD test of the module docstring names as not identifiable.
    """
    check_priors(rig0, cfg.names)
    sigma = sensor_sigma(rig0)
    ev = Evaluator(records, cfg.opts, sigma, [rest_offsets(r, rig0) for r in records], client)
    names = list(cfg.names)
    prior = np.array([get_value(rig0, n) for n in names])
    r0 = ev([rig0])[0]
    h = cfg.rel_step
    cols = ev([with_values(rig0, names, prior * np.exp(h * np.eye(len(names))[i])) for i in range(len(names))])
    J = np.column_stack([(c - r0) / h for c in cols])
    weak = _weak_by_svd(J, names, cfg.rcond)
    idx = [i for i, n in enumerate(names) if n not in weak]
    se = {}
    if idx:
        cov = _cov(J[:, idx], 1.0)
        se = {names[i]: float(np.sqrt(max(cov[a, a], 0.0))) for a, i in enumerate(idx)}
    return {"rel_se_noise_only": se, "unidentified": weak, "readings": int(r0.size)}


def fit_core(ev, rig0: RigParams, cfg: FitConfig, log=None, warm_ev=None) -> FitResult:
    """The least squares itself: ``ev(list of rigs) -> list of residual vectors``.

    ``warm_ev``: an evaluator of the same records cut shorter; a first fit on it gives the
    start of the real one (a long open-loop replay from a far start has local minima: the
    simulated platform reaches the end stops at other times than the recorded one).
    """
    t0 = time.perf_counter()
    names = tuple(cfg.names)
    prior = np.array([get_value(rig0, n) for n in names])
    lo, hi = bounds(rig0, names)
    say = log or (lambda s: None)

    def rig_at(theta_full):
        return with_values(rig0, names, prior * np.exp(theta_full))

    def jac_full(theta_full, idx, r0):
        h = cfg.rel_step
        rigs = []
        for i in idx:
            t = theta_full.copy()
            # step inside the bounds
            t[i] = t[i] + h if t[i] + h <= math.log(hi[i] / prior[i]) else t[i] - h
            rigs.append((rig_at(t), t[i] - theta_full[i]))
        cols = ev([r for r, _ in rigs])
        return np.column_stack([(c - r0) / d for c, (_, d) in zip(cols, rigs)])

    theta = np.zeros(len(names))
    r_prior = ev([rig0])[0]
    rms_before = _rms(r_prior)
    say(f"start rig: residual {rms_before:.3g} sigma RMS over {r_prior.size} readings")
    J0 = jac_full(theta, range(len(names)), r_prior)
    unident = _weak_by_svd(J0, list(names), cfg.rcond)
    for n, why in unident.items():
        say(f"{n}: not identifiable from these records ({why}); kept at its prior")
    nfev_total = 0
    res_jac = None
    r_best = r_prior
    if warm_ev is not None:
        idx = [i for i, n in enumerate(names) if n not in unident]
        wcache = {}

        def wfun(x):
            t = theta.copy()
            t[idx] = x
            key = x.tobytes()
            if key not in wcache:
                wcache[key] = warm_ev([rig_at(t)])[0]
            return wcache[key]

        def wjac(x):
            t = theta.copy()
            t[idx] = x
            h = cfg.rel_step
            steps = []
            rigs = []
            for i in idx:
                tt = t.copy()
                tt[i] = tt[i] + h if tt[i] + h <= math.log(hi[i] / prior[i]) else tt[i] - h
                rigs.append(rig_at(tt))
                steps.append(tt[i] - t[i])
            r0 = wfun(x)
            return np.column_stack([(c - r0) / d for c, d in zip(warm_ev(rigs), steps)])

        lb = np.array([math.log(lo[i] / prior[i]) for i in idx])
        ub = np.array([math.log(hi[i] / prior[i]) for i in idx])
        wsol = least_squares(wfun, np.clip(theta[idx], lb + 1e-9, ub - 1e-9), jac=wjac, bounds=(lb, ub),
                             method="trf", max_nfev=cfg.max_nfev, xtol=1e-4, ftol=1e-6)
        theta[idx] = wsol.x
        nfev_total += int(wsol.nfev)
        say(f"warm-up on the first {cfg.warm_s:g} s of the open-loop records: residual {_rms(wsol.fun):.3g} sigma "
            f"RMS, {wsol.nfev} steps")
    converged = True
    for _round in range(len(names) + 1):
        idx = [i for i, n in enumerate(names) if n not in unident]
        if not idx:
            break
        cache = {}

        def full(x):
            t = theta.copy()
            t[idx] = x
            return t

        def fun(x):
            key = x.tobytes()
            if key not in cache:
                cache[key] = ev([rig_at(full(x))])[0]
            return cache[key]

        def jac(x):
            return jac_full(full(x), idx, fun(x))

        lb = np.array([math.log(lo[i] / prior[i]) for i in idx])
        ub = np.array([math.log(hi[i] / prior[i]) for i in idx])
        x0 = np.clip(theta[idx], lb + 1e-9, ub - 1e-9)
        sol = least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", x_scale=1.0,
                            max_nfev=cfg.max_nfev, xtol=1e-6, ftol=1e-8, gtol=1e-10)
        nfev_total += int(sol.nfev)
        theta[idx] = sol.x
        r_best = sol.fun
        res_jac = sol.jac
        m, k = r_best.size, len(idx)
        s2 = 1.0 if cfg.unit_variance else float(r_best @ r_best) / max(1, m - k)
        cov = _cov(res_jac, s2)
        se = np.sqrt(np.clip(np.diag(cov), 0, np.inf))
        say(f"fit of {', '.join(names[i] for i in idx)}: residual {_rms(r_best):.3g} sigma RMS, {sol.nfev} steps")
        res_ = _resolution(se, r_best, s2)
        failing = int(np.sum((se > cfg.max_rel_se) | (res_ > cfg.max_resolution)))
        if failing > max(1, len(idx) // 2):
            say(f"{failing} of {len(idx)} parameters are not resolved by a misfit of {_rms(r_best):.3g} sigma RMS: "
                "the fit did not converge (a local minimum?); nothing is dropped, the values are reported as found")
            converged = False
            break
        worst = int(np.argmax(se / cfg.max_rel_se + res_ / cfg.max_resolution))
        if se[worst] > cfg.max_rel_se or res_[worst] > cfg.max_resolution:
            n = names[idx[worst]]
            if se[worst] > cfg.max_rel_se:
                unident[n] = (f"standard error {se[worst] * 100:.0f} % of its value after the fit "
                              f"(limit {cfg.max_rel_se * 100:.0f} %)")
            else:
                unident[n] = (f"a {res_[worst] * 100:.0f} % change of it, the others refitted, changes the readings "
                              f"no more than the misfit left after the fit (limit {cfg.max_resolution * 100:.0f} %)")
            say(f"{n}: {unident[n]}; kept at its prior, the others refitted")
            theta[idx[worst]] = 0.0
            continue
        break
    idx = [i for i, n in enumerate(names) if n not in unident]
    corr = []
    rel_se = {}
    resolution = {}
    if idx and res_jac is not None:
        m = r_best.size
        s2 = 1.0 if cfg.unit_variance else float(r_best @ r_best) / max(1, m - len(idx))
        cov = _cov(res_jac, s2)
        se = np.sqrt(np.clip(np.diag(cov), 0, np.inf))
        # theta is log(p): the standard error of theta is the relative standard error of p
        rel_se = {names[i]: float(se[a]) for a, i in enumerate(idx)}
        resolution = {names[i]: float(v) for i, v in zip(idx, _resolution(se, r_best, s2))}
        d = np.where(se > 0, se, 1.0)
        C = cov / np.outer(d, d)
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                if abs(C[a, b]) > cfg.corr_report:
                    corr.append((names[idx[a]], names[idx[b]], float(C[a, b])))
    value = prior * np.exp(theta)
    rig = rig_at(theta)
    return FitResult(names=names, fitted=tuple(names[i] for i in idx), unidentified=unident,
                     prior=dict(zip(names, map(float, prior))), value=dict(zip(names, map(float, value))),
                     rel_se=rel_se, resolution=resolution, correlations=corr, rms_before=rms_before, rms_after=_rms(r_best), rig=rig,
                     converged=converged, nfev=nfev_total, simulations=getattr(ev, "simulations", 0), wall_s=time.perf_counter() - t0)


def rms_report(rig: RigParams, records: list[FitRecord], opts: ReplayOptions, sigma=None, offsets_rig=None) -> list[dict]:
    """Per record: RMS of the rod (m) and pressure (Pa) errors and of the weighted residual (sigmas)."""
    sigma = sensor_sigma(rig) if sigma is None else sigma
    out = []
    for rec in records:
        off = rest_offsets(rec, offsets_rig or rig)
        p = simulate_record(rig, rec, opts, off)
        er = (p.rod_m - rec.rod_m)[p.used]
        ep = (p.pressure_Pa - rec.pressure_Pa)[p.used]
        w = np.concatenate([(er / sigma[0]).ravel(), (ep / sigma[1]).ravel()]) if opts.pressures else (er / sigma[0]).ravel()
        w[~np.isfinite(w)] = 1e3
        out.append({"record": str(rec.path), "label": rec.label, "rod_rms_m": _rms(er[np.isfinite(er)]),
                    "pressure_rms_Pa": _rms(ep[np.isfinite(ep)]), "residual_rms_sigma": _rms(w),
                    "diverged": bool(p.diverged)})
    return out
