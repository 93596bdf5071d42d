"""``pncli run open-loop``: a first run for a newcomer.

Applies a duty pattern to the valves (no controller), records the raw response and
plots rods, pressures and duties.  On the simulator it shows the valve delay, the
PWM ripple and the end stops; on a rig it is the first check of the wiring.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pncli.config.schema import param
from pncli.errors import PncliError
from pncli.experiments.base import Experiment

__all__ = ["OpenLoop"]


@dataclass(frozen=True)
class OpenLoopParams:
    times_s: tuple[float, ...] = param(help="start time of each duty level, s (increasing, from 0)")
    duties: tuple[float, ...] = param(help="duty of every valve from the matching time on, 0..1")
    duration_s: float = param(unit="s", positive=True)


class OpenLoop(Experiment):
    name = "open-loop"
    title = "Open-loop duty pattern, raw response"
    Params = OpenLoopParams

    def validate(self, ctx) -> None:
        p = self.p
        if len(p.times_s) != len(p.duties) or not p.times_s:
            raise PncliError(f"{self.file.path}: 'parameters.times_s' and 'parameters.duties' need the same, non-zero length")
        if any(b <= a for a, b in zip(p.times_s, p.times_s[1:])) or p.times_s[0] != 0:
            raise PncliError(f"{self.file.path}: 'parameters.times_s' must start at 0 and increase")
        for d in p.duties:
            if not 0.0 <= d <= 1.0:
                raise PncliError(f"{self.file.path}: duty {d:g} outside 0..1")

    def total_ticks(self) -> int:
        return int(round(self.p.duration_s / 0.01))

    def execute(self, ctx) -> None:
        p = self.p
        times = np.asarray(p.times_s)
        duties = np.asarray(p.duties)

        def pattern(t):
            return np.full(6, duties[np.searchsorted(times, t + 1e-9, side="right") - 1])

        ctx.session.run_duties(int(round(p.duration_s / ctx.cp.period_s)), pattern)

    def analyse(self, reader):
        rods = reader.array("/sensors", "rod_m")
        pr = reader.array("/sensors", "pressure_Pa")
        return {"rod_max_m": float(rods.max()), "rod_min_m": float(rods.min()),
                "pressure_max_Pa": float(pr.max())}, []

    def figures(self, reader, out_dir: Path, others=(), label=None):
        from pncli.plotting.style import legend_outside, new_figure, save  # matplotlib (slow to import): on the first figure
        s = reader.table("/sensors")
        t = s["t_s"].to_numpy()
        rods = reader.array("/sensors", "rod_m") * 1e3
        pr = reader.array("/sensors", "pressure_Pa") / 1e3
        du = reader.array("/command", "duties")
        fig, axs = new_figure(3, 1, w=7.2, h_per_row=1.9, sharex=True)
        for k, name in enumerate("abcdef"):
            axs[0, 0].plot(t, rods[:, k], lw=1, label=name)
            axs[1, 0].plot(t, pr[:, k], lw=1)
            axs[2, 0].step(t, du[:, k], where="post", lw=1)
        axs[0, 0].set_ylabel("rod displacement [mm]")
        legend_outside(axs[0, 0], title="link")
        axs[1, 0].set_ylabel("pressure, gauge [kPa]")
        axs[2, 0].set_ylabel("duty ratio [-]")
        axs[2, 0].set_xlabel("time [s]")
        fig.suptitle("Open loop: every valve driven with the same duty pattern (raw sensor readings)", fontsize=9)
        return [Path(save(fig, Path(out_dir) / "open_loop.png"))]
