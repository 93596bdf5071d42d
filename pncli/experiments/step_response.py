"""``pncli run step-response``: Fig. 8, positioning step responses on the six axes.

The platform lifts from rest to home, settles, then each axis in turn steps by its
amplitude, holds, and returns.  The measured hand vector (forward kinematics of the
potentiometers, what a real rig has) is compared with the Eq. 1 model ``G_r H_d``.

Metrics per axis (``x, y, z, roll, pitch, yaw``), over the response window after the step:

- ``rms_dev_pct``: RMS of measured minus model, % of the step;
- ``steady_state_err_pct``: |mean over the window's last 0.5 s - step|, % of the step;
- ``max_cross_coupling_pct``: largest excursion of each other axis from its value at the
  step, as % of *that* axis' own step amplitude (so that mm and rad compare), max over
  the five.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pncli.compliance.servo import tracking_lag_s
from pncli.config.schema import param
from pncli.control.params import AXES
from pncli.errors import PncliError
from pncli.experiments.base import Check, Experiment, LinkChecks
from pncli.experiments.phases import lift_reference, use_reference_model

__all__ = ["StepResponse"]


@dataclass(frozen=True)
class StepParams:
    amplitudes: tuple[float, ...] = param(help="step per axis: x, y, z m; roll, pitch, yaw rad")
    wn_rad_per_s: tuple[float, ...] = param(unit="rad/s", positive=True)
    zeta: tuple[float, ...] = param(unit="1", positive=True)
    axes: tuple[str, ...] = param(("x", "y", "z", "roll", "pitch", "yaw"))
    lift_s: float = param(1.5, unit="s", positive=True)
    settle_s: float = param(1.5, unit="s", positive=True)
    hold_s: float = param(3.0, unit="s", positive=True)
    return_s: float = param(2.0, unit="s", positive=True)
    window_s: float = param(3.0, unit="s", positive=True)


@dataclass(frozen=True)
class StepChecks(LinkChecks):
    """``[checks]`` of step-response: limits per axis, % of the step."""

    rms_dev_pct: float = param(unit="%", positive=True, max=100.0, help="RMS of measured - Eq. 1 model")
    steady_state_err_pct: float = param(unit="%", positive=True, max=100.0)
    max_cross_coupling_pct: float = param(unit="%", positive=True, max=100.0)


class StepResponse(Experiment):
    name = "step-response"
    #: figures(..., others=[(label, reader)]) overlays further runs (``pncli compare``)
    overlays = True
    title = "Fig. 8: positioning step responses"
    Params = StepParams
    Checks = StepChecks
    #: a sweep plots each axis's checked deviation and cross-coupling (of 48 numeric metrics)
    sweep_metrics = tuple(f"{a}.{m}" for m in ("rms_dev_pct", "max_cross_coupling_pct") for a in AXES)

    def validate(self, ctx) -> None:
        p = self.p
        if len(p.amplitudes) != 6:
            raise PncliError(f"{self.file.path}: 'parameters.amplitudes' needs 6 entries ({', '.join(AXES)})")
        use_reference_model(ctx, p.wn_rad_per_s, p.zeta, self.file.path)
        for a in p.axes:
            if a not in AXES:
                raise PncliError(f"unknown axis {a!r}; allowed: {', '.join(AXES)}")
        if p.window_s > p.hold_s:
            raise PncliError(f"{self.file.path}: 'parameters.window_s' = {p.window_s} exceeds hold_s = {p.hold_s}")
        geo, m = ctx.geometry, ctx.cp.stroke_margin_m
        for a in p.axes:
            i = AXES.index(a)
            amp = p.amplitudes[i]
            lo, hi = geo.axis_range(i, m)
            unit = "m" if i < 3 else "rad"
            if amp == 0 or not (lo < amp < hi):
                raise PncliError(f"step on {a} = {amp:g} {unit} is outside the workspace: allowed "
                                 f"{lo:.4g} .. {hi:.4g} {unit} (non-zero, rods {m * 1e3:g} mm inside the stroke)")

    def _schedule(self):
        p = self.p
        t = p.lift_s + p.settle_s
        out = []
        for a in p.axes:
            out.append((a, t))
            t += p.hold_s + p.return_s
        return out, t

    def total_ticks(self) -> int:
        _, t_end = self._schedule()
        return int(round(t_end / 0.01))

    def execute(self, ctx) -> None:
        s = ctx.session
        first = s.first()
        h0 = ctx.geometry.forward(first.rod_m).h
        lift = lift_reference(h0, self.p.lift_s)
        sched, t_end = self._schedule()
        p = self.p

        def ref(t):
            if t < p.lift_s:
                return lift(t)
            h = np.zeros(6)
            for a, ts in sched:
                if ts <= t < ts + p.hold_s:
                    h[AXES.index(a)] = p.amplitudes[AXES.index(a)]
            return h

        s.rec.event(0.0, "lift to home")
        n = int(round(t_end / ctx.cp.period_s))
        s.run(n, ref)

    # -- analysis (from the record) -----------------------------------------------------
    def _segments(self, reader):
        c = reader.table("/controller")
        t = c["t_s"].to_numpy()
        h = reader.array("/controller", "h")
        hm = reader.array("/controller", "h_model")
        sched, _ = self._schedule()
        segs = {}
        for a, ts in sched:
            i = AXES.index(a)
            w = (t >= ts - 1e-9) & (t < ts + self.p.window_s - 1e-9)
            k0 = np.searchsorted(t, ts - 1e-9)
            segs[a] = dict(t=t[w] - ts, h=h[w], hm=hm[w], h_before=h[max(k0 - 1, 0)], amp=self.p.amplitudes[i], i=i)
        return segs

    def analyse(self, reader):
        segs = self._segments(reader)
        amps = np.abs(np.asarray(self.p.amplitudes, float))
        metrics, checks = {}, []
        lim = self.file.checks
        for a, sg in segs.items():
            i, amp = sg["i"], sg["amp"]
            dev = sg["h"][:, i] - sg["hm"][:, i]
            rms = float(np.sqrt(np.mean(dev ** 2)) / abs(amp) * 100)
            tail = sg["t"] >= self.p.window_s - 0.5
            sse = float(abs(np.mean(sg["h"][tail, i]) - amp) / abs(amp) * 100)
            others = [j for j in range(6) if j != i]
            exc = np.abs(sg["h"][:, others] - sg["h_before"][others]).max(axis=0) / amps[others] * 100
            cross = float(exc.max())
            metrics[a] = {"rms_dev_pct": rms, "steady_state_err_pct": sse, "max_cross_coupling_pct": cross,
                          "lag_behind_model_s": tracking_lag_s(sg["t"], sg["h"][:, i], sg["hm"][:, i]),
                          "step": float(amp), "unit": "m" if i < 3 else "rad"}
            checks.append(Check(f"{a}.rms_dev_pct", rms, lim.rms_dev_pct))
            checks.append(Check(f"{a}.steady_state_err_pct", sse, lim.steady_state_err_pct))
            checks.append(Check(f"{a}.max_cross_coupling_pct", cross, lim.max_cross_coupling_pct))
        return metrics, checks

    def figures(self, reader, out_dir: Path, others=(), label=None):
        """Fig. 8 from the record; ``others`` = ``[(label, reader)]`` overlays further runs,
        ``label`` names this one."""
        from pncli.plotting.step_response import plot_fig8  # matplotlib (slow to import): on the first figure
        segs_o = [(lab, self._segments(rd)) for lab, rd in others]
        return plot_fig8(self._segments(reader), self.p, Path(out_dir), reader.metadata.get("run", {}),
                         segs_o, prefix="compare_" if others else "", label=label)
