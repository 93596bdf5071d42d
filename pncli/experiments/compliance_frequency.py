"""``pncli run compliance-frequency``: Fig. 7, |R| of Eq. 12.b normalised by its static gain.

The paper only predicted it; pncli computes the model (x, y, z) from the calibration's I_mp
and measures the same response on the rig: for each axis a finger pushes along that axis
with a multisine on a steady push (so it never leaves the shell), K fixed at the display's
value, and ``R = −F_m G_r / H`` is read at the excited frequencies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pncli.backends.base import require_pusher
from pncli.compliance.frequency import r_model
from pncli.compliance.loop import ComplianceLoop, SensorForce
from pncli.compliance.stiffness import STIFFNESS_RULES, axis_stiffness
from pncli.config.schema import param
from pncli.errors import PncliError
from pncli.estimation.calibration import resolve_calibration
from pncli.experiments.base import Check, Experiment, LinkChecks
from pncli.experiments.phases import (DisplayLawParams, lift_reference, use_servo_compensation,
                                     validate_display_law)

__all__ = ["ComplianceFrequency"]

_DIRS = {"x": (0.0, 0.0), "y": (90.0, 0.0), "z": (0.0, 90.0)}  # (alpha, beta) deg of the push


@dataclass(frozen=True)
class FreqParams(DisplayLawParams):
    kd_N_per_mm: float = param(5.0, unit="N/mm", positive=True)
    beta_for_K_deg: float = param(60.0, unit="deg", min=0.0, max=90.0, help="beta that sets K (Eq. 14-16)")
    stiffness_rule: str = param("displacement-norm", choices=STIFFNESS_RULES)
    freqs_hz: tuple[float, ...] = param((0.05, 0.1, 0.2, 0.4, 0.8, 1.6), help="excited frequencies, multiples of 1/period_s")
    period_s: float = param(20.0, unit="s", positive=True)
    periods: int = param(2, positive=True)
    bias_N: float = param(5.0, unit="N", positive=True)
    tone_N: float = param(0.6, unit="N", positive=True)
    lift_s: float = param(1.5, unit="s", positive=True)
    settle_s: float = param(1.5, unit="s", positive=True)
    axes: tuple[str, ...] = param(("x", "y", "z"))
    check_fmax_hz: float = param(0.8, unit="Hz", positive=True,
                                 help="the measured |R| is checked against its model up to this frequency")


@dataclass(frozen=True)
class ComplianceFrequencyChecks(LinkChecks):
    """``[checks]`` of compliance-frequency."""

    model_xyz_spread_db: float = param(unit="dB", positive=True, max=60.0,
                                       help="spread of the x, y, z model curves of |R| (Eq. 13)")
    measured_vs_model_db: float = param(unit="dB", positive=True, max=60.0,
                                        help="measured |R| against its model, each axis, up to check_fmax_hz")


class ComplianceFrequency(Experiment):
    name = "compliance-frequency"
    title = "Fig. 7: frequency characteristic of R"
    Params = FreqParams
    uses_calibration = True
    Checks = ComplianceFrequencyChecks
    needs_pushing = "it pushes with the simulated finger (a person cannot push a multisine)"

    def validate(self, ctx) -> None:
        p = self.p
        validate_display_law(ctx, p, self.file.path)
        ctx.calibration = resolve_calibration(ctx.calibration_path, ctx.geometry, ctx.cp).to_dict()
        for a in p.axes:
            if a not in _DIRS:
                raise PncliError(f"unknown axis {a!r}; allowed: x, y, z")
        for f in p.freqs_hz:
            k = f * p.period_s
            if abs(k - round(k)) > 1e-6 or f <= 0 or f >= 0.5 / ctx.cp.period_s:
                raise PncliError(f"frequency {f:g} Hz must be a positive multiple of 1/period_s below Nyquist")
        if not any(f <= p.check_fmax_hz + 1e-9 for f in p.freqs_hz):
            raise PncliError(f"check_fmax_hz {p.check_fmax_hz:g} Hz is below every excited frequency")
        if p.bias_N - len(p.freqs_hz) * p.tone_N <= 0.5:
            raise PncliError("bias_N must exceed the sum of the tones by 0.5 N so that the finger keeps contact")

    def _seg_s(self) -> float:
        return self.p.period_s * (self.p.periods + 1)

    def total_ticks(self) -> int:
        p = self.p
        return int(round((p.lift_s + p.settle_s + len(p.axes) * (self._seg_s() + 2.0)) / 0.01))

    def _K(self):
        return axis_stiffness(self.p.kd_N_per_mm * 1e3, math.radians(self.p.beta_for_K_deg), self.p.stiffness_rule)

    def _push(self, t0: float):
        p = self.p
        ph = [-math.pi * k * (k + 1) / len(p.freqs_hz) for k in range(len(p.freqs_hz))]  # Schroeder phases

        def f(t):
            u = t - t0
            if u <= 0:
                return 0.0
            ramp = min(u / 1.0, 1.0)
            return ramp * p.bias_N + min(u / 2.0, 1.0) * p.tone_N * sum(
                math.sin(2 * math.pi * fk * u + pk) for fk, pk in zip(p.freqs_hz, ph))
        return f

    def execute(self, ctx) -> None:
        p = self.p
        s = ctx.session
        first = s.first()
        lift = lift_reference(ctx.geometry.forward(first.rod_m).h, p.lift_s)
        ref = lambda t: lift(t) if t < p.lift_s else np.zeros(6)
        finger = require_pusher(ctx.backend, self.name, self.needs_pushing)
        # Fig. 6 with K fixed and no estimator: Eq. 11 is fed the finger's sensor reading
        loop = ComplianceLoop(ctx.cp.period_s)
        s.run(int(round((p.lift_s + p.settle_s) / ctx.cp.period_s)), ref, loop)
        loop.set_stiffness(self._K())
        use_servo_compensation(loop, ctx, p.servo_compensation, p.compensation_filter_s, ctx.calibration["K_i"],
                               p.reference_lead, p.servo_lag_s)
        for a in p.axes:
            al, be = _DIRS[a]
            t0 = s.t_s
            s.rec.event(t0, f"multisine push along {a}")
            finger.set_finger(math.radians(al), math.radians(be), self._push(t0))
            u = (math.cos(math.radians(al)) * math.cos(math.radians(be)),
                 math.sin(math.radians(al)) * math.cos(math.radians(be)), math.sin(math.radians(be)))
            # the *true* force at the origin is for evaluation: Eq. 11 uses the sensor-free estimate
            # in the display; here R is measured as the paper defines it, with K fixed and the
            # force fed back from the finger's sensor reading (the rig's evaluation sensor).
            loop.feed(SensorForce(u))
            s.run(int(round(self._seg_s() / ctx.cp.period_s)), ref, loop)
            finger.remove_finger()
            loop.feed(None)
            s.run(200, ref, loop)

    # -- analysis -----------------------------------------------------------------------
    def _measured(self, reader):
        p = self.p
        ev = reader.table("/events")
        t = reader.array("/controller", "t_s")[:, 0]
        h = reader.array("/controller", "h")
        f = reader.array("/sensors", "force_N")[:, 0]
        dt = t[1] - t[0]
        out = {}
        starts = {row.text.split()[-1]: row.t_s for row in ev.itertuples() if str(row.text).startswith("multisine")}
        cp = reader.metadata.get("controller", {})
        wn = np.asarray(cp.get("wn_rad_per_s", [8.0] * 6), float)
        zeta = np.asarray(cp.get("zeta", [1.0] * 6), float)
        for a, t0 in starts.items():
            i = "xyz".index(a)
            k0 = int(np.searchsorted(t, t0 + p.period_s - 1e-9))
            n = int(round(p.period_s / dt))
            F, H = [], []
            for k in range(p.periods):
                seg = slice(k0 + k * n, k0 + (k + 1) * n)
                F.append(np.fft.rfft(f[seg]))
                H.append(np.fft.rfft(h[seg, i]))
            F, H = np.mean(F, 0), np.mean(H, 0)
            idx = np.round(np.asarray(p.freqs_hz) * p.period_s).astype(int)
            s = 2j * np.pi * np.asarray(p.freqs_hz)
            Gr = wn[i] ** 2 / (s * s + 2 * zeta[i] * wn[i] * s + wn[i] ** 2)
            out[a] = -F[idx] * Gr / H[idx]
        return out

    def _model(self, reader, f_hz, gamma=None, rho=None):
        cal = reader.metadata.get("calibration") or {}
        cp = reader.metadata.get("controller", {})
        Tq, Tp, bn = cp["T_q_s"], cp["T_p_s"], cp["b_n_N_s_per_m"]
        imp = (cal.get("K_i", bn / (Tq + Tp)), cal.get("T2_s", Tq), cal.get("T1_s", Tq * Tp / (Tq + Tp)))
        jtj = np.asarray(reader.metadata["geometry"].get("jtj_diag", [0.955, 0.955, 4.09]), float)
        K = self._K()
        wn = cp["wn_rad_per_s"]
        zeta = cp["zeta"]
        g = self.p.servo_compensation if gamma is None else gamma
        rho = self.p.reference_lead if rho is None else rho
        T_f = self.p.compensation_filter_s
        T_d = self.p.servo_lag_s
        return {a: r_model(f_hz, imp, jtj[i], wn[i], zeta[i], K[i], g, T_f, rho, T_d[i])
                for i, a in enumerate("xyz")}, K

    def analyse(self, reader):
        meas = self._measured(reader)
        f = np.asarray(self.p.freqs_hz)
        model, K = self._model(reader, f)
        metrics, checks = {}, []
        for i, a in enumerate("xyz"):
            if a not in meas:
                continue
            mm = np.abs(model[a]) / K[i]
            me = np.abs(meas[a]) / K[i]
            err_db = 20 * np.log10(me / mm)
            band = f <= self.p.check_fmax_hz + 1e-9
            metrics[a] = {"freqs_hz": f.tolist(), "model_norm": mm.tolist(), "measured_norm": me.tolist(),
                          "max_abs_err_db": float(np.max(np.abs(err_db))), "static_gain_N_per_m": float(K[i]),
                          "max_abs_err_db_in_band": float(np.max(np.abs(err_db[band])))}
            # Fig. 7's model is a claim about the rig: the measured |R| must follow it
            checks.append(Check(f"{a}.measured_vs_model_db", metrics[a]["max_abs_err_db_in_band"],
                                self.file.checks.measured_vs_model_db))
        spread = [np.max(np.abs(20 * np.log10((np.abs(model[a]) / K[i]) / (np.abs(model["x"]) / K[0]))))
                  for i, a in enumerate("xyz")]
        metrics["model_xyz_spread_db"] = float(max(spread))
        checks.append(Check("model_xyz_spread_db", metrics["model_xyz_spread_db"],
                            self.file.checks.model_xyz_spread_db))
        return metrics, checks

    def figures(self, reader, out_dir: Path, others=(), label=None):
        from pncli.plotting.style import legend_outside, measured_on, new_figure, save  # matplotlib (slow to import): on the first figure
        meas = self._measured(reader)
        f = np.logspace(-2, np.log10(5.0), 300)
        model, K = self._model(reader, f)
        fig, axs = new_figure(1, 1, w=8.4, h_per_row=3.6)
        measured = measured_on(reader.metadata.get("run", {}))
        ax = axs[0, 0]
        g, rho = self.p.servo_compensation, self.p.reference_lead
        ours = g > 0 or rho > 0
        paper = self._model(reader, f, gamma=0.0, rho=0.0)[0] if ours else {}
        for i, a in enumerate("xyz"):
            ax.semilogx(f, 20 * np.log10(np.abs(model[a]) / K[i]), "-", color=f"C{i}",
                        label=f"{a}: model, Eq. 12.b" + (f" + compensation γ {g:g}, ρ {rho:g}" if ours else ""))
            if a in paper:
                ax.semilogx(f, 20 * np.log10(np.abs(paper[a]) / K[i]), ":", color=f"C{i}", lw=1.2,
                            label=f"{a}: the paper's Eq. 11 (model)")
            if a in meas:
                ax.semilogx(self.p.freqs_hz, 20 * np.log10(np.abs(meas[a]) / K[i]), "o", color=f"C{i}", ms=5,
                            label=f"{a}: {measured}")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("|R| / static gain [dB]")
        ax.set_title(f"Fig. 7: frequency characteristic of R, K_d = {self.p.kd_N_per_mm:g} N/mm, "
                     f"K_x:K_y:K_z = 1:1:4 (K_x = {K[0] / 1e3:.2f} N/mm)", fontsize=8)
        legend_outside(ax)
        return [Path(save(fig, Path(out_dir) / "fig7_R_frequency.png"))]
