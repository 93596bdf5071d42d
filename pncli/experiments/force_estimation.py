"""``pncli run force-estimation``: Fig. 9(b), Eq. 3 against the force sensor on one link.

The platform lifts to home and settles; the Eq. 3 estimator
(:class:`~pncli.estimation.link_force.LinkForceEstimator`) is tared at rest; then one
link receives a slow push-and-release (cosine ramps up, hold, down) and, after a rest,
a 1 Hz sinusoid.  ``I_mp`` comes from the calibration file given with
``--calibration`` (Eq. 17 identified by ``pncli identify --save``) or, without it, from
Eq. 17 fitted to Eq. 4 of the controller's parameters.

Metrics per segment (``push``, ``sine``), from the record only (``/estimate`` against
``/sensors`` ``force_N``):

- ``rms_err_pct_of_peak``: RMS of estimate minus sensor over the segment, % of the
  sensor's peak |force| in it;
- ``lag_ms``: the delay of the estimate behind the sensor at the maximum of their
  cross-correlation (parabolic interpolation between samples; > 0: the estimate lags);
- ``crosstalk_pct_of_peak``: the largest |estimate| on the five other links, % of peak.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pncli.compliance.loop import ComplianceLoop
from pncli.config.schema import param
from pncli.errors import PncliError
from pncli.estimation.calibration import LINKS, resolve_calibration
from pncli.estimation.link_force import DISCRETISATION, LinkForceEstimator
from pncli.experiments.base import Check, Experiment, LinkChecks
from pncli.experiments.identify import apply_link_force, check_link
from pncli.experiments.phases import lift_reference

__all__ = ["ForceEstimation", "ForceEstimationParams", "cross_correlation_lag"]


def cross_correlation_lag(ref, sig, dt: float, max_lag_s: float = 0.25) -> float:
    """Delay of ``sig`` behind ``ref`` (s) at the peak of their cross-correlation.

    Both are demeaned; the peak is refined by a parabola through the three samples
    around it.  Positive: ``sig`` lags ``ref``.
    """
    a = np.asarray(ref, float) - np.mean(ref)
    b = np.asarray(sig, float) - np.mean(sig)
    n = len(a)
    m = min(int(round(max_lag_s / dt)), n - 2)
    lags = np.arange(-m, m + 1)
    c = np.array([np.dot(a[max(0, -k):n - max(0, k)], b[max(0, k):n - max(0, -k)]) for k in lags])
    j = int(np.argmax(c))
    frac = 0.0
    if 0 < j < len(c) - 1:
        y0, y1, y2 = c[j - 1], c[j], c[j + 1]
        den = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return float((lags[j] + frac) * dt)


@dataclass(frozen=True)
class ForceEstimationParams:
    link: str = param("a", choices=LINKS, help="loaded link")
    lift_s: float = param(1.5, unit="s", positive=True)
    settle_s: float = param(2.0, unit="s", positive=True, help="at home before the tare")
    pre_s: float = param(0.5, unit="s", positive=True, help="tared, no force")
    push_peak_N: float = param(3.0, unit="N", positive=True)
    push_ramp_s: float = param(2.0, unit="s", positive=True, help="cosine ramp up, and again down")
    push_hold_s: float = param(2.0, unit="s", min=0.0)
    rest_s: float = param(1.5, unit="s", positive=True, help="no force after each segment")
    sine_amp_N: float = param(2.0, unit="N", positive=True)
    sine_freq_hz: float = param(1.0, unit="Hz", positive=True)
    sine_cycles: int = param(6, unit="1", positive=True)
    model_fmin_hz: float = param(0.2, unit="Hz", positive=True, help="band of Eq. 17 fitted to Eq. 4 (no calibration)")
    model_fmax_hz: float = param(10.0, unit="Hz", positive=True)
    T1_s: float = param(0.005, unit="s", positive=True, help="Eq. 17 T_1 without a calibration")


@dataclass(frozen=True)
class ForceEstimationChecks(LinkChecks):
    """``[checks]`` of force-estimation."""

    rms_err_pct_of_peak: float = param(unit="%", positive=True, max=100.0,
                                       help="per segment: RMS(estimate - sensor), % of the peak force")


class ForceEstimation(Experiment):
    name = "force-estimation"
    title = "Fig. 9(b): estimation of the force applied on a link"
    Params = ForceEstimationParams
    uses_calibration = True
    Checks = ForceEstimationChecks

    # -- schedule ------------------------------------------------------------------------
    def _times(self) -> dict:
        p = self.p
        t_tare = p.lift_s + p.settle_s
        t_push = t_tare + p.pre_s
        push_len = 2 * p.push_ramp_s + p.push_hold_s
        t_sine = t_push + push_len + p.rest_s
        sine_len = p.sine_cycles / p.sine_freq_hz
        t_end = t_sine + sine_len + p.rest_s
        return dict(tare=t_tare, push=t_push, push_end=t_push + push_len, sine=t_sine, sine_end=t_sine + sine_len,
                    end=t_end)

    def total_ticks(self) -> int:
        return int(round(self._times()["end"] / 0.01))

    def force_profile(self):
        """``F(t)``, N, against session time (the schedule of the loaded link)."""
        p, T = self.p, self._times()
        r, h = p.push_ramp_s, p.push_hold_s

        def F(t):
            u = t - T["push"]
            if 0 <= u < r:
                return p.push_peak_N * 0.5 * (1 - math.cos(math.pi * u / r))
            if r <= u < r + h:
                return p.push_peak_N
            if r + h <= u < 2 * r + h:
                return p.push_peak_N * 0.5 * (1 + math.cos(math.pi * (u - r - h) / r))
            v = t - T["sine"]
            if 0 <= v < p.sine_cycles / p.sine_freq_hz:
                return p.sine_amp_N * math.sin(2 * math.pi * p.sine_freq_hz * v)
            return 0.0

        return F

    # -- lifecycle -------------------------------------------------------------------------
    def validate(self, ctx) -> None:
        p = self.p
        check_link(p.link)
        if p.model_fmin_hz >= p.model_fmax_hz:
            raise PncliError(f"model_fmin_hz {p.model_fmin_hz:g} must be below model_fmax_hz {p.model_fmax_hz:g}")
        nyq = 0.5 / ctx.cp.period_s
        if p.sine_freq_hz >= nyq or p.model_fmax_hz >= nyq:
            raise PncliError(f"frequencies must be below the Nyquist frequency {nyq:g} Hz")
        cal = resolve_calibration(ctx.calibration_path, ctx.geometry, ctx.cp, p.model_fmin_hz, p.model_fmax_hz,
                                  p.T1_s)
        d = cal.to_dict()
        d["discretisation"] = DISCRETISATION
        ctx.calibration = d
        self._cal = cal

    def execute(self, ctx) -> None:
        s = ctx.session
        p, T = self.p, self._times()
        first = s.first()
        h0 = ctx.geometry.forward(first.rod_m).h
        lift = lift_reference(h0, p.lift_s)
        cal = self._cal
        est = LinkForceEstimator(cal.K_i, cal.T2_s, cal.T1_s, ctx.cp.period_s, ctx.geometry)
        loop = ComplianceLoop(ctx.cp.period_s, est)   # the estimate is recorded; position control (no Eq. 11)
        dt = ctx.cp.period_s
        s.rec.event(0.0, "lift to home")
        n_tare = int(round(T["tare"] / dt))
        s.run(n_tare, lift, loop)
        est.tare()
        s.rec.event(s.t_s, f"tare; I_mp = Eq. 17 K_i {cal.K_i:.4g} N/m, T_2 {cal.T2_s:.4g} s, T_1 {cal.T1_s:g} s "
                           f"({cal.source})")
        apply_link_force(ctx, LINKS.index(p.link), self.force_profile(), first.t_s,
                         f"push {p.push_peak_N:g} N at t = {T['push']:g} s, "
                         f"sine {p.sine_amp_N:g} N {p.sine_freq_hz:g} Hz at t = {T['sine']:g} s")
        s.run(self.total_ticks() - n_tare, lambda t: np.zeros(6), loop)
        apply_link_force(ctx, LINKS.index(p.link), lambda t: 0.0, 0.0, "load off")

    # -- analysis (record only) ------------------------------------------------------------
    def segments(self, reader) -> dict:
        i = LINKS.index(self.p.link)
        sens = reader.table("/sensors")
        t = sens["t_s"].to_numpy()
        dt = float(np.median(np.diff(t)))
        F = sens["force_N"].to_numpy()
        est_t = reader.table("/estimate")["t_s"].to_numpy()
        fl = reader.array("/estimate", "f_link_N")
        if len(est_t) != len(t):
            raise PncliError("record: /estimate and /sensors differ in length")
        T = self._times()
        out = {}
        for name, a, b, title in (("push", T["push"], T["push_end"] + self.p.rest_s, "slow push and release"),
                                  ("sine", T["sine"], T["end"], f"{self.p.sine_freq_hz:g} Hz sinusoid")):
            w = (t >= a - 1e-9) & (t < b - 1e-9)
            sensor, estimate = F[w], fl[w, i]
            peak = float(np.max(np.abs(sensor)))
            others = np.delete(fl[w], i, axis=1)
            out[name] = dict(t=t[w], sensor=sensor, estimate=estimate, title=title,
                             rms_err_pct_of_peak=float(np.sqrt(np.mean((estimate - sensor) ** 2)) / peak * 100),
                             lag_ms=1e3 * cross_correlation_lag(sensor, estimate, dt),
                             crosstalk_pct_of_peak=float(np.max(np.abs(others)) / peak * 100),
                             peak_N=peak, gain=float(np.dot(estimate, sensor) / np.dot(sensor, sensor)))
        return out

    def analyse(self, reader):
        segs = self.segments(reader)
        cal = reader.metadata.get("calibration", {})
        metrics = {n: {k: v for k, v in s.items() if k in ("rms_err_pct_of_peak", "lag_ms", "crosstalk_pct_of_peak",
                                                          "peak_N", "gain")} for n, s in segs.items()}
        metrics["impedance"] = {k: cal.get(k) for k in ("source", "K_i", "T2_s", "T1_s", "path", "fmin_hz",
                                                        "fmax_hz")}
        # over the whole run (both segments), as the issue defines them; the checks stay per segment
        sensor = np.concatenate([s["sensor"] for s in segs.values()])
        estimate = np.concatenate([s["estimate"] for s in segs.values()])
        t_all = np.concatenate([s["t"] for s in segs.values()])
        metrics["rms_err_pct_of_peak"] = float(np.sqrt(np.mean((estimate - sensor) ** 2))
                                               / np.max(np.abs(sensor)) * 100)
        metrics["lag_ms"] = 1e3 * cross_correlation_lag(sensor, estimate, float(np.median(np.diff(t_all))))
        lim = self.file.checks
        checks = [Check(f"{n}.rms_err_pct_of_peak", s["rms_err_pct_of_peak"], lim.rms_err_pct_of_peak)
                  for n, s in segs.items()]
        return metrics, checks

    def figures(self, reader, out_dir: Path, others=(), label=None):
        from pncli.plotting.fig9 import plot_fig9b  # matplotlib (slow to import): on the first figure
        return [plot_fig9b(self.segments(reader), Path(out_dir), reader.metadata.get("run", {}),
                           reader.metadata.get("calibration", {}), self.p.link)]
