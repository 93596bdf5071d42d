"""``pncli identify``: the link impedance ``I_mp`` of Eq. 3 (Fig. 9a).

The platform lifts to home and the position servo holds it there.  One link is
excited by a periodic multisine force along its axis; after ``settle_periods`` whole
periods (transients, the fade-in) the next ``n_periods`` are analysed.  From the record
only (the force sensor, the rods, the controller's ``sL_d``):

- H1 estimate of the admittance ``(sL_d - sL) / F_e`` and its coherence at the excited
  lines (:func:`pncli.estimation.frf.h1_periodic`); ``I_mp = 1 / H1``;
- Eq. 17 fitted to it (``K_i``, ``T_2``; ``T_1`` fixed) on the complex logarithm;
- Eq. 4 from the controller's parameters at the same lines, and Eq. 17 fitted to it over
  the same band (``K_i_model``, ``T2_model``), with the closed form
  ``b_n/(T_q + T_p)`` and ``T_q`` beside it.

On the simulator the force is applied by the rig (``SimulatedRig.set_link_force``).
On a real rig an external exciter must apply the schedule written to ``/events``;
the analysis needs only the force sensor to read it.
"""

from __future__ import annotations

import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pncli.backends.base import pusher
from pncli.config.schema import param
from pncli.errors import PncliError
from pncli.estimation.calibration import LINKS, controller_fingerprint, geometry_fingerprint, rig_fingerprint
from pncli.estimation.frf import design_multisine, h1_periodic
from pncli.estimation.impedance import PAPER_K_I, PAPER_T2_S, eq4_analytic, eq4_impedance, fit_eq17
from pncli.estimation.link_force import link_velocity_error
from pncli.experiments.base import Check, Experiment, LinkChecks
from pncli.experiments.phases import lift_reference

__all__ = ["Identify", "IdentifyParams", "apply_link_force", "check_link"]


def check_link(link: str) -> int:
    """Index of link ``link`` (``a``..``f``); :class:`PncliError` otherwise."""
    if link not in LINKS:
        raise PncliError(f"unknown link {link!r}; allowed: {', '.join(LINKS)}")
    return LINKS.index(link)


def apply_link_force(ctx, link_index: int, force, t0_s: float, description: str) -> None:
    """Have the rig apply ``force(t)`` (N, compressive, session time) along one link.

    On the simulator the rig applies it (:class:`~pncli.backends.base.PushCapable`); on
    hardware the schedule goes to ``/events`` for the external exciter (pncli has no exciter
    interface).
    """
    rig = pusher(ctx.backend)
    ctx.session.rec.event(ctx.session.t_s, f"link {LINKS[link_index]}: {description}")
    if rig is None:
        return
    e = np.eye(6)[link_index]
    rig.set_link_force(lambda t: e * float(force(t - t0_s)))


@dataclass(frozen=True)
class IdentifyParams:
    link: str = param("a", choices=LINKS, help="excited link")
    fmin_hz: float = param(0.2, unit="Hz", positive=True)
    fmax_hz: float = param(10.0, unit="Hz", positive=True)
    n_lines: int = param(16, unit="1", positive=True, help="log-spaced lines over the band")
    period_s: float = param(10.0, unit="s", positive=True, help="multisine period (resolution 1/period)")
    settle_periods: int = param(1, unit="1", positive=True, help="periods discarded (fade-in, transients)")
    n_periods: int = param(4, unit="1", positive=True, help="periods averaged by H1")
    rms_N: float = param(1.5, unit="N", positive=True, help="RMS of the multisine force")
    fade_s: float = param(1.0, unit="s", positive=True, help="linear fade-in at the start")
    lift_s: float = param(1.5, unit="s", positive=True)
    settle_s: float = param(1.5, unit="s", positive=True)
    T1_s: float = param(0.005, unit="s", positive=True, help="fixed small pole of Eq. 17")
    cal_fmax_hz: float = param(2.0, unit="Hz", positive=True,
                               help="the calibration's Eq. 17 is fitted over fmin_hz..cal_fmax_hz")


@dataclass(frozen=True)
class IdentifyChecks(LinkChecks):
    """``[checks]`` of identify."""

    fit_vs_model_pct: float = param(unit="%", positive=True, max=100.0,
                                    help="identified K_i and T_2 against Eq. 17 fitted to Eq. 4")
    model_vs_paper_pct: float = param(unit="%", positive=True, max=100.0,
                                      help="Eq. 4's K_i and T_2 against the paper's Eq. 17")
    coherence_min: float = param(unit="1", min=0.0, max=1.0,
                                 help="lowest coherence over the band; also the bar `--save` needs")


class Identify(Experiment):
    name = "identify"
    title = "Fig. 9(a): mechanical impedance of a link"
    Params = IdentifyParams
    Checks = IdentifyChecks

    # -- schedule ----------------------------------------------------------------------
    @property
    def t_exc_s(self) -> float:
        """Session time at which the multisine starts."""
        return self.p.lift_s + self.p.settle_s

    @property
    def t_meas_s(self) -> float:
        """Session time of the first analysed period."""
        return self.t_exc_s + self.p.settle_periods * self.p.period_s

    def total_ticks(self) -> int:
        p = self.p
        return int(round((self.t_meas_s + p.n_periods * p.period_s) / 0.01))

    def multisine(self):
        p = self.p
        return design_multisine(p.fmin_hz, p.fmax_hz, p.n_lines, p.period_s, p.rms_N)

    # -- lifecycle ---------------------------------------------------------------------
    def validate(self, ctx) -> None:
        p = self.p
        check_link(p.link)
        nyq = 0.5 / ctx.cp.period_s
        if p.fmin_hz >= p.fmax_hz:
            raise PncliError(f"fmin {p.fmin_hz:g} Hz must be below fmax {p.fmax_hz:g} Hz")
        if p.fmax_hz >= nyq:
            raise PncliError(f"fmax {p.fmax_hz:g} Hz is at or beyond the Nyquist frequency {nyq:g} Hz "
                             f"of the {ctx.cp.period_s * 1e3:g} ms control period")
        if abs(p.period_s / ctx.cp.period_s - round(p.period_s / ctx.cp.period_s)) > 1e-9:
            raise PncliError(f"period_s = {p.period_s:g} s must be a whole number of control periods")
        if p.fmin_hz < 1.0 / p.period_s:
            raise PncliError(f"fmin {p.fmin_hz:g} Hz is below the resolution 1/period_s = {1 / p.period_s:g} Hz; "
                             "lengthen period_s")
        if p.fade_s > p.settle_periods * p.period_s:
            raise PncliError("fade_s must end within the discarded settle periods")
        ms = self.multisine()
        if len(ms.freqs_hz) < 3:
            raise PncliError(f"only {len(ms.freqs_hz)} distinct lines between {p.fmin_hz:g} and {p.fmax_hz:g} Hz; "
                             "raise n_lines or period_s")
        if not (p.fmin_hz < p.cal_fmax_hz <= p.fmax_hz):
            raise PncliError(f"cal_fmax_hz {p.cal_fmax_hz:g} Hz must lie in ({p.fmin_hz:g}, {p.fmax_hz:g}] Hz")
        if np.sum(ms.freqs_hz <= p.cal_fmax_hz + 1e-9) < 3:
            raise PncliError(f"fewer than 3 lines up to cal_fmax_hz {p.cal_fmax_hz:g} Hz; raise it or n_lines")
        if p.n_periods < 2:
            raise PncliError("n_periods must be >= 2 (H1 and coherence average over periods)")
        ctx.notes["fingerprints"] = {"geometry": geometry_fingerprint(ctx.geometry),
                                     "controller": controller_fingerprint(ctx.cp)}
        if ctx.opts.backend == "sim":  # the simulated rig's parameters are known: a preset's calibration
            ctx.notes["fingerprints"]["rig"] = rig_fingerprint(ctx.rig)

    def execute(self, ctx) -> None:
        s = ctx.session
        first = s.first()
        h0 = ctx.geometry.forward(first.rod_m).h
        lift = lift_reference(h0, self.p.lift_s)
        p = self.p
        ms = self.multisine()
        fade = p.fade_s

        def force(t):  # t since the start of the excitation
            if t < 0:
                return 0.0
            return float(ms(t)) * min(t / fade, 1.0)

        s.rec.event(0.0, "lift to home")
        n_lift = int(round(self.t_exc_s / ctx.cp.period_s))
        s.run(n_lift, lift)
        apply_link_force(ctx, self.link_index, force, self.t_exc_s + first.t_s,
                         f"multisine {ms.rms_N:.3g} N rms, {len(ms.freqs_hz)} lines "
                         f"{ms.freqs_hz[0]:g}..{ms.freqs_hz[-1]:g} Hz, period {p.period_s:g} s, "
                         f"from t = {self.t_exc_s:g} s")
        s.run(self.total_ticks() - n_lift, lambda t: np.zeros(6))
        apply_link_force(ctx, self.link_index, lambda t: 0.0, 0.0, "excitation off")

    @property
    def link_index(self) -> int:
        return LINKS.index(self.p.link)

    # -- analysis (record only) ----------------------------------------------------------
    def identify(self, reader) -> dict:
        """Everything of Fig. 9(a) from the record: FRF, fits, models."""
        p = self.p
        i = self.link_index
        sens = reader.table("/sensors")
        t = sens["t_s"].to_numpy()
        dt = float(np.median(np.diff(t)))
        F = sens["force_N"].to_numpy()
        rod = reader.array("/sensors", "rod_m")
        sld = reader.array("/controller", "sl_d_m_per_s")
        err = link_velocity_error(sld, rod, dt)[:, i]
        k0 = int(np.searchsorted(t, self.t_meas_s - 1e-9))
        ms = self.multisine()
        frf = h1_periodic(F, err, dt, p.period_s, ms.freqs_hz, start_index=k0, n_periods=p.n_periods)
        f = frf.freqs_hz
        I_id = 1.0 / frf.H1
        fit = fit_eq17(f, I_id, p.T1_s)
        cp = types.SimpleNamespace(**reader.metadata["controller"])
        I4 = eq4_impedance(f, cp)
        # diagnostic: the pressure loop G_p = P / P_cmd as it ran (the force is the instrument
        # variable, so the loop's own noise does not bias it), and Eq. 4 with it
        P = reader.array("/sensors", "pressure_Pa")[:, i]
        Pc = reader.array("/controller", "p_cmd_Pa")[:, i]
        kw = dict(start_index=k0, n_periods=p.n_periods)
        Gp = (h1_periodic(F, P, dt, p.period_s, f, **kw).H1 / h1_periodic(F, Pc, dt, p.period_s, f, **kw).H1)
        I4_gp = eq4_impedance(f, cp, Gp)
        # the loop's lag as the link moves: G_p = 1/(1 + T s) fitted to the phase over the calibration
        # band, tan(-phase) = w T in least squares (C2's lead and Eq. 4's T_p, docs/control.md)
        wb = 2 * np.pi * f[f <= p.cal_fmax_hz + 1e-9]
        tp_moving = float(np.sum(wb * np.tan(-np.angle(Gp[:len(wb)]))) / np.sum(wb ** 2))
        mfit = fit_eq17(f, I4, p.T1_s)
        an = eq4_analytic(cp)
        # the band where the observer imposes the nominal model: |Q| >= 0.9, f <= 0.484 / (2 pi T_q)
        f_dob = np.sqrt(1 / 0.9 ** 2 - 1) / (2 * np.pi * cp.T_q_s)
        cb = f <= p.cal_fmax_hz + 1e-9
        calfit = fit_eq17(f[cb], I_id[cb], p.T1_s)
        seg = slice(k0, k0 + p.n_periods * int(round(p.period_s / dt)))
        home = float(reader.metadata["geometry"]["stroke_m"]) / 2
        dev = lambda I: float(100 * np.max(np.abs(I[cb] / I_id[cb] - 1)))  # noqa: E731
        return dict(f=f, I_id=I_id, coh=frf.coherence, I4=I4, Gp=Gp, I4_gp=I4_gp, fit=fit, mfit=mfit,
                    analytic=an, cp=cp, f_dob=f_dob, T_p_moving_s=tp_moving, calfit=calfit, cal_coh_min=float(np.min(frf.coherence[cb])),
                    dev_eq4_pct=dev(I4), dev_eq4_gp_pct=dev(I4_gp), F=F[seg],
                    rod_excursion_m=float(np.max(np.abs(rod[seg, i] - home))),
                    rod_all_excursion_m=float(np.max(np.abs(rod[seg] - home))), dt=dt)

    def analyse(self, reader):
        r = self.identify(reader)
        fit, mfit, an = r["fit"], r["mfit"], r["analytic"]
        pct = lambda a, b: 100.0 * abs(a - b) / abs(b)  # noqa: E731
        m = {
            "link": self.p.link,
            "K_i": fit.K_i, "T2": fit.T2_s, "T1": fit.T1_s, "fit_rms_db": fit.rms_db, "fit_rms_deg": fit.rms_deg,
            "K_i_model": mfit.K_i, "T2_model": mfit.T2_s, "model_fit_rms_db": mfit.rms_db,
            "K_i_analytic": an["K_i"], "T_q": an["T_q_s"], "T_mech": an["T_mech_s"], "T_1_eq4": an["T_1_s"],
            "K_i_paper": PAPER_K_I, "T2_paper": PAPER_T2_S,
            "mass_hf_fit_kg": fit.K_i * fit.T2_s ** 2, "mass_hf_model_kg": mfit.K_i * mfit.T2_s ** 2,
            "mass_hf_paper_kg": PAPER_K_I * PAPER_T2_S ** 2, "m_n_kg": an["m_n_kg"],
            "coherence_min": float(np.min(r["coh"])),
            "K_i_fit_vs_model_pct": pct(fit.K_i, mfit.K_i), "T2_fit_vs_model_pct": pct(fit.T2_s, mfit.T2_s),
            "K_i_model_vs_paper_pct": pct(mfit.K_i, PAPER_K_I), "T2_model_vs_paper_pct": pct(mfit.T2_s, PAPER_T2_S),
            "K_i_cal": r["calfit"].K_i, "T2_cal": r["calfit"].T2_s, "cal_fit_rms_db": r["calfit"].rms_db,
            "cal_fit_rms_deg": r["calfit"].rms_deg, "cal_fmin_hz": self.p.fmin_hz, "cal_fmax_hz": self.p.cal_fmax_hz,
            "cal_coherence_min": r["cal_coh_min"],
            "dob_band_hz": r["f_dob"],
            "T_p_moving_s": r["T_p_moving_s"], "T_p_controller_s": float(r["cp"].T_p_s),
            # diagnostics over the calibration band: max |I / I_id - 1| (complex), % of Eq. 4 with the
            # design G_p = 1/(1 + T_p s) and of Eq. 4 with G_p as measured in this run
            "eq4_vs_id_cal_band_pct": r["dev_eq4_pct"], "eq4_measured_Gp_vs_id_cal_band_pct": r["dev_eq4_gp_pct"],
            "force_rms_N": float(np.std(r["F"])), "force_peak_N": float(np.max(np.abs(r["F"]))),
            "rod_excursion_mm": 1e3 * r["rod_excursion_m"], "rod_excursion_all_mm": 1e3 * r["rod_all_excursion_m"],
            "lines": {"f_hz": r["f"].tolist(), "gain_id_N_s_per_m": np.abs(r["I_id"]).tolist(),
                      "phase_id_deg": np.degrees(np.angle(r["I_id"])).tolist(),
                      "gain_eq4_N_s_per_m": np.abs(r["I4"]).tolist(),
                      "phase_eq4_deg": np.degrees(np.angle(r["I4"])).tolist(),
                      "coherence": r["coh"].tolist(),
                      "gain_Gp_measured": np.abs(r["Gp"]).tolist(),
                      "phase_Gp_measured_deg": np.degrees(np.angle(r["Gp"])).tolist(),
                      "gain_eq4_Gp_measured_N_s_per_m": np.abs(r["I4_gp"]).tolist(),
                      "phase_eq4_Gp_measured_deg": np.degrees(np.angle(r["I4_gp"])).tolist()},
        }
        lim = self.file.checks
        checks = [
            Check("K_i_fit_vs_model_pct", m["K_i_fit_vs_model_pct"], lim.fit_vs_model_pct),
            Check("T2_fit_vs_model_pct", m["T2_fit_vs_model_pct"], lim.fit_vs_model_pct),
            Check("K_i_model_vs_paper_pct", m["K_i_model_vs_paper_pct"], lim.model_vs_paper_pct),
            Check("T2_model_vs_paper_pct", m["T2_model_vs_paper_pct"], lim.model_vs_paper_pct),
            Check("coherence_min", m["coherence_min"], lim.coherence_min, ">"),
        ]
        return m, checks

    def figures(self, reader, out_dir: Path, others=(), label=None):
        from pncli.plotting.fig9 import plot_fig9a  # matplotlib (slow to import): on the first figure
        r = self.identify(reader)
        return [plot_fig9a(r, Path(out_dir), reader.metadata.get("run", {}), self.p)]

