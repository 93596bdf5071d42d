"""``pncli run compliance-display``: Fig. 10, the compliance display (paper §4.3).

The platform lifts to home and holds ``H_r = 0`` under the compliance control of Eq. 11
(Fig. 6).  After a tare of the static load, a finger presses the shell at (α, β) along the
inward normal, through the evaluation force sensor and a fingertip pad, with a person's
push profile (rise, hold, release).  The device estimates the contact force and point from
its servo alone (Eq. 3, 5, 7, 8) and sets K from the estimated β (Eq. 13-16).

Before the first contact estimate (|f| below 2 N) no contact point is known; K is then the
one a finger on top of the shell would get (β = 90°: K_x = K_y, K_z = 4 K_x), so the law is
continuous when the estimate appears.  After release, K keeps the last estimate's β.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pncli.backends.base import pusher
from pncli.compliance.contact import ContactEstimator
from pncli.compliance.loop import ESTIMATE, ComplianceLoop, StiffnessLaw, StrokeGuard
from pncli.compliance.stiffness import STIFFNESS_RULES
from pncli.config.schema import param
from pncli.errors import PncliError
from pncli.estimation.calibration import resolve_calibration
from pncli.estimation.link_force import Eq17Filter
from pncli.experiments.base import Check, Experiment, LinkChecks
from pncli.experiments.phases import (DisplayLawParams, lift_reference, use_servo_compensation,
                                     validate_display_law)

__all__ = ["ComplianceDisplay", "push_profile"]


@dataclass(frozen=True)
class ComplianceParams(DisplayLawParams):
    kd_N_per_mm: float = param(5.0, unit="N/mm", help="desired stiffness K_d")
    alpha_deg: float = param(-120.0, unit="deg", min=-180.0, max=360.0)
    beta_deg: float = param(60.0, unit="deg", help="elevation of the contact point, 0 < beta <= 90")
    peak_N: float = param(10.0, unit="N", positive=True, help="peak of the push")
    rise_s: float = param(1.0, unit="s", positive=True)
    hold_s: float = param(2.0, unit="s", positive=True)
    release_s: float = param(1.0, unit="s", positive=True)
    lift_s: float = param(1.5, unit="s", positive=True)
    settle_s: float = param(1.5, unit="s", positive=True)
    tare_s: float = param(0.5, unit="s", positive=True)
    after_s: float = param(1.0, unit="s", positive=True)
    threshold_N: float = param(2.0, unit="N", positive=True)
    stiffness_rule: str = param("displacement-norm", choices=STIFFNESS_RULES)
    stop_margin_m: float = param(0.3e-3, unit="m", positive=True,
                                 help="abort when a rod comes this close to an end stop while pushed")


def push_profile(p, t0: float):
    """A person's push: cosine rise to ``peak_N``, hold, cosine release (N against time)."""

    def f(t: float) -> float:
        u = t - t0
        if u <= 0:
            return 0.0
        if u < p.rise_s:
            return p.peak_N * 0.5 * (1 - math.cos(math.pi * u / p.rise_s))
        u -= p.rise_s
        if u < p.hold_s:
            return p.peak_N
        u -= p.hold_s
        if u < p.release_s:
            return p.peak_N * 0.5 * (1 + math.cos(math.pi * u / p.release_s))
        return 0.0

    return f


@dataclass(frozen=True)
class ComplianceDisplayChecks(LinkChecks):
    """``[checks]`` of compliance-display."""

    alpha_err_deg: float = param(unit="deg", positive=True, max=180.0)
    beta_err_deg: float = param(unit="deg", positive=True, max=90.0)
    force_rms_err_pct: float = param(unit="%", positive=True, max=100.0)
    stiffness_err_pct: float = param(unit="%", positive=True, max=100.0)
    checked_from_kd_N_per_mm: float = param(unit="N/mm", min=0.0, max=100.0,
                                            help="below this K_d the metrics are reported, not checked")


class ComplianceDisplay(Experiment):
    name = "compliance-display"
    sweep_metrics = ("alpha_err_deg", "beta_err_deg", "force_rms_err_pct", "stiffness_err_pct",
                     "displayed_stiffness_N_per_mm", "hold_stiffness_N_per_mm")
    title = "Fig. 10: compliance display"
    Params = ComplianceParams
    uses_calibration = True
    Checks = ComplianceDisplayChecks

    def validate(self, ctx) -> None:
        p = self.p
        self._cal = resolve_calibration(ctx.calibration_path, ctx.geometry, ctx.cp)
        ctx.calibration = self._cal.to_dict()
        validate_display_law(ctx, p, self.file.path)
        if not (0.0 < p.beta_deg <= 90.0):
            raise PncliError(f"beta = {p.beta_deg:g} deg is off the shell: allowed 0 < beta <= 90 deg (upper hemisphere)")
        if not (p.kd_N_per_mm > 0 and math.isfinite(p.kd_N_per_mm)):
            raise PncliError(f"K_d = {p.kd_N_per_mm:g} N/mm: a finite stiffness > 0 is required")
        if p.kd_N_per_mm > 100:
            raise PncliError(f"K_d = {p.kd_N_per_mm:g} N/mm: allowed up to 100 N/mm (give it in N/mm, not N/m)")

    @property
    def t_push(self) -> float:
        return self.p.lift_s + self.p.settle_s

    def total_ticks(self) -> int:
        p = self.p
        return int(round((self.t_push + p.rise_s + p.hold_s + p.release_s + p.after_s) / 0.01))

    def execute(self, ctx) -> None:
        p = self.p
        s = ctx.session
        first = s.first()
        lift = lift_reference(ctx.geometry.forward(first.rod_m).h, p.lift_s)
        cp = ctx.cp
        cal = self._cal
        eq3 = Eq17Filter(cal.K_i, cal.T2_s, cal.T1_s, cp.period_s)   # Eq. 3 with the calibration's Eq. 17
        est = ContactEstimator(ctx.geometry, lambda sample, servo: eq3.step(servo.sl_d_m_per_s - servo.sl_m_per_s),
                               p.threshold_N)
        law = StiffnessLaw(p.kd_N_per_mm * 1e3, p.stiffness_rule)
        # Fig. 6: the estimate (one tick late, ForceTiming's default) sets K(beta) and enters Eq. 11
        # from the push on; the stroke guard stops a push the rig cannot display
        loop = ComplianceLoop(cp.period_s, est, stiffness=law, shell_radius_m=ctx.rig.platform.shell_radius_m,
                              guard=StrokeGuard(ctx.geometry.stroke_m, p.stop_margin_m, self.t_push, p.kd_N_per_mm))
        loop.feed(ESTIMATE, from_s=self.t_push)

        def ref(t):
            return lift(t) if t < p.lift_s else np.zeros(6)

        n_settle = int(round((p.lift_s + p.settle_s - p.tare_s) / cp.period_s))
        s.rec.event(0.0, "lift to home")
        s.run(n_settle, ref, loop)
        est.start_tare()
        s.rec.event(s.t_s, "tare of the static load")
        s.run(int(round(p.tare_s / cp.period_s)), ref, loop)
        est.end_tare()
        s.rec.event(s.t_s, "tared: the estimate is the external force from here")
        loop.set_stiffness(law(math.pi / 2))
        use_servo_compensation(loop, ctx, p.servo_compensation, p.compensation_filter_s, self._cal.K_i,
                               p.reference_lead, p.servo_lag_s)
        finger = pusher(ctx.backend)
        if finger is not None:   # on the simulator the finger is part of the plant; on a rig it is a person
            finger.set_finger(math.radians(p.alpha_deg), math.radians(p.beta_deg),
                              push_profile(p, self.t_push + (first.t_s or 0.0)))
        s.rec.event(s.t_s, f"push at alpha = {p.alpha_deg:g} deg, beta = {p.beta_deg:g} deg")
        rest = self.total_ticks() - s.ticks
        s.run(rest, ref, loop)

    # -- analysis ---------------------------------------------------------------------
    def _data(self, reader):
        e = reader.table("/estimate")
        t = e["t_s"].to_numpy()
        return {
            "t": t,
            "alpha": e["alpha_rad"].to_numpy(),
            "beta": e["beta_rad"].to_numpy(),
            "norm": e["force_norm_N"].to_numpy(),
            "valid": e["valid"].to_numpy().astype(bool),
            "sensor": np.interp(t, reader.array("/sensors", "t_s")[:, 0], reader.array("/sensors", "force_N")[:, 0]),
            "disp": np.linalg.norm(reader.array("/controller", "h")[:, :3] - reader.array("/controller", "h_ref")[:, :3],
                                   axis=1)[-len(t):],
        }

    def analyse(self, reader):
        p = self.p
        d = self._data(reader)
        a0, b0 = math.radians(p.alpha_deg), math.radians(p.beta_deg)
        v = d["valid"]
        wrap = lambda x: (x + np.pi) % (2 * np.pi) - np.pi
        a_err = float(np.degrees(np.sqrt(np.mean(wrap(d["alpha"][v] - a0) ** 2)))) if v.any() else float("nan")
        b_err = float(np.degrees(np.sqrt(np.mean((d["beta"][v] - b0) ** 2)))) if v.any() else float("nan")
        contact = d["sensor"] > 0.2
        peak = float(d["sensor"].max())
        f_err = float(np.sqrt(np.mean((d["norm"][contact] - d["sensor"][contact]) ** 2)) / peak * 100)
        t_load = (d["t"] >= self.t_push) & (d["t"] <= self.t_push + p.rise_s)
        load = t_load & (d["sensor"] > 0.2 * peak) & (d["sensor"] < 0.9 * peak)
        x, y = d["disp"][load], d["sensor"][load]
        # secant stiffness: least squares F = k |H_r - H| through the origin (a line with an
        # intercept can hide a lagging or leading displacement behind a good slope)
        slope = float(x @ y / (x @ x)) if load.sum() > 3 else float("nan")
        slope_affine = float(np.polyfit(x, y, 1)[0]) if load.sum() > 3 else float("nan")
        hold = (d["t"] >= self.t_push + p.rise_s + 0.5 * p.hold_s) & (d["t"] <= self.t_push + p.rise_s + p.hold_s)
        k_hold = float(np.mean(d["sensor"][hold]) / np.mean(d["disp"][hold])) if hold.any() else float("nan")
        kd = p.kd_N_per_mm * 1e3
        k_err = abs(slope - kd) / kd * 100
        metrics = {"kd": p.kd_N_per_mm, "alpha_err_deg": a_err, "beta_err_deg": b_err,
                   "force_rms_err_pct": f_err, "stiffness_err_pct": k_err,
                   "displayed_stiffness_N_per_mm": slope / 1e3,
                   "loading_slope_affine_N_per_mm": slope_affine / 1e3,
                   "hold_stiffness_N_per_mm": k_hold / 1e3, "peak_sensor_force_N": peak,
                   "valid_fraction_of_contact": float(v[contact].mean()) if contact.any() else 0.0,
                   "stiffness_rule": p.stiffness_rule}
        c = self.file.checks
        checks = []
        if p.kd_N_per_mm >= c.checked_from_kd_N_per_mm:
            checks = [Check("alpha_err_deg", a_err, c.alpha_err_deg),
                      Check("beta_err_deg", b_err, c.beta_err_deg),
                      Check("force_rms_err_pct", f_err, c.force_rms_err_pct),
                      Check("stiffness_err_pct", k_err, c.stiffness_err_pct)]
        return metrics, checks

    def figures(self, reader, out_dir: Path, others=(), label=None):
        from pncli.plotting.compliance import plot_fig10  # matplotlib (slow to import): on the first figure
        return plot_fig10(self._data(reader), self.p, self.t_push, Path(out_dir), reader.metadata.get("run", {}))
