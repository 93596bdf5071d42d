"""Fig. 9: (a) the link impedance I_mp against frequency, (b) force estimation on a link."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pncli.estimation.impedance import PAPER_K_I, PAPER_T2_S, eq4_impedance, eq17_impedance
from pncli.plotting.style import legend_outside, new_figure, plt, save

__all__ = ["plot_fig9a", "plot_fig9b"]


def plot_fig9a(r: dict, out_dir: Path, run: dict, p) -> Path:
    """Write ``fig9a_impedance.png``: gain (N s/m) and phase of I_mp, and the coherence.

    Identified lines as dots, Eq. 4 of the controller dotted, the fitted Eq. 17 solid,
    the paper's Eq. 17 (K_i = 4.6e2, T_2 = 0.047 s) dashed.
    """
    f = r["f"]
    fd = np.geomspace(f.min() / 1.5, f.max() * 1.5, 300)
    fit = r["fit"]
    curves = [
        (eq4_impedance(fd, r["cp"]), "k:", 1.6,
         f"Eq. 4 (controller: m_n {r['cp'].m_n_kg:g} kg, b_n {r['cp'].b_n_N_s_per_m:g} N s/m, "
         f"T_q {r['cp'].T_q_s:g} s, T_p {r['cp'].T_p_s:g} s)"),
        (eq17_impedance(fd, fit.K_i, fit.T2_s, fit.T1_s), "C0-", 1.6,
         f"Eq. 17 fitted {f.min():g}-{f.max():g} Hz: K_i {fit.K_i:.3g}, T_2 {fit.T2_s:.3g} s "
         f"({fit.rms_db:.2g} dB rms)"),
        (eq17_impedance(fd, PAPER_K_I, PAPER_T2_S, fit.T1_s), "C3--", 1.2,
         f"Eq. 17 paper: K_i {PAPER_K_I:.3g}, T_2 {PAPER_T2_S:g} s"),
    ]
    cal = r.get("calfit")
    if cal is not None:
        curves.insert(2, (eq17_impedance(fd, cal.K_i, cal.T2_s, cal.T1_s), "C2-", 0.9,
                          f"Eq. 17 fitted {f.min():g}-{p.cal_fmax_hz:g} Hz (calibration): K_i {cal.K_i:.3g}, "
                          f"T_2 {cal.T2_s:.3g} s ({cal.rms_db:.2g} dB rms)"))
    fig, axs = plt.subplots(3, 1, figsize=(9.6, 7.0), sharex=True, gridspec_kw={"height_ratios": [3, 2, 1]},
                            layout="constrained")
    for I, style, lw, lab in curves:
        axs[0].loglog(fd, np.abs(I), style, lw=lw, label=lab)
        axs[1].semilogx(fd, np.degrees(np.angle(I)), style, lw=lw)
    axs[0].loglog(f, np.abs(r["I_id"]), "ko", ms=4.5, mfc="k", label=f"identified (link {p.link}, H1)")
    axs[1].semilogx(f, np.degrees(np.angle(r["I_id"])), "ko", ms=4.5)
    if "I4_gp" in r:
        axs[0].loglog(f, np.abs(r["I4_gp"]), "+", color="0.45", ms=6, label="diagnostic: Eq. 4 with G_p as measured")
        axs[1].semilogx(f, np.degrees(np.angle(r["I4_gp"])), "+", color="0.45", ms=6)
    axs[1].axvline(r["f_dob"], color="0.5", lw=0.8, ls="-.")
    axs[0].axvline(r["f_dob"], color="0.5", lw=0.8, ls="-.", label=f"|Q| = 0.9 ({r['f_dob']:.2g} Hz)")
    axs[0].set_ylabel("|I_mp| [N s/m]")
    axs[1].set_ylabel("phase [deg]")
    axs[1].set_ylim(-100, 100)
    axs[1].set_yticks([-90, -45, 0, 45, 90])
    axs[2].semilogx(f, r["coh"], "ko-", ms=3, lw=0.8)
    axs[2].set_ylim(min(0.8, float(np.min(r["coh"])) - 0.02), 1.01)
    axs[2].set_ylabel("coherence")
    axs[2].set_xlabel("frequency [Hz]")
    legend_outside(axs[0], fontsize=6.5)
    fig.suptitle(f"Fig. 9(a) impedance of link {p.link}: multisine {p.rms_N:g} N rms, {r['F'].size * r['dt']:.0f} s "
                 f"analysed — backend {run.get('backend', '?')}, seed {run.get('seed', '?')}", fontsize=8.5)
    return Path(save(fig, Path(out_dir) / "fig9a_impedance.png"))


def plot_fig9b(segs: dict, out_dir: Path, run: dict, cal: dict, link: str) -> Path:
    """Write ``fig9b_force_estimation.png``: Eq. 3 estimate (solid) vs the sensor (dotted)."""
    names = [n for n in ("push", "sine") if n in segs]
    fig, axs = new_figure(len(names), 1, w=7.6, h_per_row=2.3)
    for ax, n in zip(axs[:, 0], names):
        s = segs[n]
        ax.plot(s["t"], s["sensor"], "k:", lw=1.6, label="force sensor")
        ax.plot(s["t"], s["estimate"], "C0-", lw=1.2, label="estimate, Eq. 3")
        ax.set_ylabel(f"force on link {link} [N]")
        ax.set_title(f"{s['title']}: rms error {s['rms_err_pct_of_peak']:.3g} % of peak, lag {s['lag_ms']:.3g} ms",
                     fontsize=8, loc="left")
    axs[-1, 0].set_xlabel("time [s]")
    legend_outside(axs[0, 0], fontsize=8)
    src = "calibration " + Path(cal.get("path") or "").name if cal.get("source") == "identified" else \
        "Eq. 17 fitted to Eq. 4 of the controller"
    fig.suptitle(f"Fig. 9(b) force estimation — I_mp: {src} (K_i {cal['K_i']:.3g}, T_2 {cal['T2_s']:.3g} s, "
                 f"T_1 {cal['T1_s']:g} s); backend {run.get('backend', '?')}", fontsize=8)
    return Path(save(fig, Path(out_dir) / "fig9b_force_estimation.png"))
