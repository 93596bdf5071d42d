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
        # streamed a chunk at a time: the same memory for a run of an hour as of a minute
        rod_max, rod_min, p_max = -np.inf, np.inf, -np.inf
        for a in reader.iter_arrays("/sensors", ("rod_m", "pressure_Pa")):
            if len(a["rod_m"]):
                rod_max = max(rod_max, float(a["rod_m"].max()))
                rod_min = min(rod_min, float(a["rod_m"].min()))
                p_max = max(p_max, float(a["pressure_Pa"].max()))
        if rod_max == -np.inf:
            rod_max = rod_min = p_max = float("nan")
        return {"rod_max_m": rod_max, "rod_min_m": rod_min, "pressure_max_Pa": p_max}, []

    def figures(self, reader, out_dir: Path, others=(), label=None):
        from pncli.plotting.decimate import MinMaxDecimator, bucket_size  # matplotlib-free, but the plotting floor: beside it
        from pncli.plotting.style import legend_outside, new_figure, save  # matplotlib (slow to import): on the first figure
        # a long run is drawn from the min and max per bucket of samples (as many points
        # as the figure has pixels), read a chunk at a time
        sensors = MinMaxDecimator(bucket_size(reader.message_count("/sensors")))
        for a in reader.iter_arrays("/sensors", ("t_s", "rod_m", "pressure_Pa")):
            sensors.add(a["t_s"], np.hstack([a["rod_m"] * 1e3, a["pressure_Pa"] / 1e3]))
        t, y = sensors.result(12)
        rods, pr = y[:, :6], y[:, 6:12]
        command = MinMaxDecimator(bucket_size(reader.message_count("/command")))
        for a in reader.iter_arrays("/command", ("t_s", "duties")):
            command.add(a["t_s"], a["duties"])
        tc, du = command.result(6)
        fig, axs = new_figure(3, 1, w=7.2, h_per_row=1.9, sharex=True)
        for k, name in enumerate("abcdef"):
            axs[0, 0].plot(t, rods[:, k], lw=1, label=name)
            axs[1, 0].plot(t, pr[:, k], lw=1)
            if du.shape[1] > k:
                axs[2, 0].step(tc, du[:, k], where="post", lw=1)
        axs[0, 0].set_ylabel("rod displacement [mm]")
        legend_outside(axs[0, 0], title="link")
        axs[1, 0].set_ylabel("pressure, gauge [kPa]")
        axs[2, 0].set_ylabel("duty ratio [-]")
        axs[2, 0].set_xlabel("time [s]")
        fig.suptitle("Open loop: every valve driven with the same duty pattern (raw sensor readings)", fontsize=9)
        return [Path(save(fig, Path(out_dir) / "open_loop.png"))]
