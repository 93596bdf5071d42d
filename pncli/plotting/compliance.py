"""Fig. 10: the compliance display, one figure per K_d (the paper's columns (i), (ii))."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pncli.plotting.style import legend_outside, new_figure, save

__all__ = ["plot_fig10"]


def plot_fig10(d: dict, p, t_push: float, out_dir: Path, run: dict) -> list[Path]:
    t = d["t"] - t_push
    w = t >= -0.5
    fig, axs = new_figure(3, 1, w=8.4, h_per_row=2.0, sharex=True)
    ax = axs[0, 0]
    v = d["valid"] & w
    ax.plot(t[v], np.degrees(d["alpha"][v]), ".", ms=2.5, color="C0", label="α estimated (Eq. 8)")
    ax.plot(t[v], np.degrees(d["beta"][v]), ".", ms=2.5, color="C1", label="β estimated (Eq. 8)")
    ax.axhline(p.alpha_deg, color="C0", ls=":", lw=1.2, label=f"α true ({p.alpha_deg:g}°)")
    ax.axhline(p.beta_deg, color="C1", ls=":", lw=1.2, label=f"β true ({p.beta_deg:g}°)")
    ax.set_ylabel("contact point [deg]")
    ax.set_title(f"(b) contact point, estimated while |f| > {p.threshold_N:g} N", fontsize=8, loc="left")
    legend_outside(ax)
    ax = axs[1, 0]
    we = t >= 0  # the estimate is tared at the start of the push
    ax.plot(t[we], d["norm"][we], "-", lw=1.3, label="|f| estimated (Eq. 7), tared at t = 0")
    ax.plot(t[w], d["sensor"][w], ":", lw=1.6, color="k", label="force sensor")
    ax.set_ylabel("force [N]")
    ax.set_title("(c) contact force", fontsize=8, loc="left")
    legend_outside(ax)
    ax = axs[2, 0]
    kd = p.kd_N_per_mm * 1e3
    ax.plot(t[w], kd * d["disp"][w], "-", lw=1.3, label=f"desired K_d |H_r − H|, K_d = {p.kd_N_per_mm:g} N/mm")
    ax.plot(t[w], d["sensor"][w], ":", lw=1.6, color="k", label="force sensor")
    ax.set_ylabel("force [N]")
    ax.set_xlabel("time from the start of the push [s]")
    ax.set_title("(d) realised compliance", fontsize=8, loc="left")
    legend_outside(ax)
    tag = f"fig10_kd{p.kd_N_per_mm:g}".replace(".", "p")
    fig.suptitle(f"Fig. 10 compliance display, K_d = {p.kd_N_per_mm:g} N/mm, contact α = {p.alpha_deg:g}°, "
                 f"β = {p.beta_deg:g}° — backend {run.get('backend', '?')}", fontsize=9)
    return [Path(save(fig, Path(out_dir) / f"{tag}.png"))]
