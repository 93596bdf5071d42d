"""Link impedance identification (Fig. 9a), Eq. 3 force estimation (Fig. 9b), calibration files."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy import signal

from pncli.errors import PncliError
from pncli.estimation.calibration import (Calibration, controller_fingerprint, geometry_fingerprint,
                                          load_calibration, save_calibration)
from pncli.estimation.frf import design_multisine, h1_periodic
from pncli.estimation.impedance import eq4_analytic, eq4_impedance, eq17_impedance, fit_eq17, model_eq17
from pncli.estimation.link_force import (Eq17Filter, LinkForceEstimator, eq17_discrete, estimate_link_forces)


@pytest.fixture(scope="module")
def cp():
    from pncli.control.params import load_controller
    return load_controller()


# -- the estimator on a known linear system ------------------------------------------------
def _known_system(K, T2, T1, noise_E, seed=0, periods=5):
    """A continuous Eq. 17 link driven by a multisine force, simulated at 1 ms, sampled at 10 ms."""
    ms = design_multisine(0.2, 10.0, 16, 10.0, 1.5)
    t = np.arange(0, (periods + 1) * 10.0, 1e-3)
    F = ms(t)
    # E = F / I_mp: admittance s (1 + T1 s) / (K (1 + T2 s)^2), proper and stable
    num = np.polymul([1.0, 0.0], [T1, 1.0])
    den = K * np.polymul([T2, 1.0], [T2, 1.0])
    _, E, _ = signal.lsim((num, den), F, t)
    rng = np.random.default_rng(seed)
    Fs = F[::10] + 0.02 * rng.standard_normal(len(t[::10]))
    Es = E[::10] + noise_E * rng.standard_normal(len(t[::10]))
    return ms, Fs, Es


def test_h1_and_fit_recover_a_known_eq17_link():
    K, T2, T1 = 520.0, 0.035, 0.005
    ms, F, E = _known_system(K, T2, T1, noise_E=2e-4)  # 0.2 mm/s velocity noise, as the rig's
    frf = h1_periodic(F, E, 0.01, 10.0, ms.freqs_hz, start_index=1000)
    assert frf.n_periods == 5 and frf.coherence.min() > 0.99
    fit = fit_eq17(frf.freqs_hz, 1 / frf.H1, T1)
    assert fit.K_i == pytest.approx(K, rel=0.01)
    assert fit.T2_s == pytest.approx(T2, rel=0.01)
    assert fit.rms_db < 0.1


def test_coherence_drops_with_output_noise():
    ms, F, E = _known_system(520.0, 0.035, 0.005, noise_E=2e-2)
    frf = h1_periodic(F, E, 0.01, 10.0, ms.freqs_hz, start_index=1000)
    assert frf.coherence.min() < 0.9


def test_h1_refuses_bad_periods_and_lines():
    x = np.zeros(1500)
    with pytest.raises(PncliError, match="at least 2 whole periods"):
        h1_periodic(x, x, 0.01, 10.0, [0.2])
    with pytest.raises(PncliError, match="multiple of 1/period"):
        h1_periodic(np.zeros(3000), np.zeros(3000), 0.01, 10.0, [0.25])
    with pytest.raises(PncliError, match="Nyquist"):
        h1_periodic(np.zeros(3000), np.zeros(3000), 0.01, 10.0, [50.0])


def test_multisine_lines_rms_and_crest():
    ms = design_multisine(0.2, 10.0, 16, 10.0, 1.5)
    assert ms.freqs_hz[0] == pytest.approx(0.2) and ms.freqs_hz[-1] == pytest.approx(10.0)
    assert np.all(np.diff(ms.freqs_hz) > 0)
    t = np.arange(0, 10.0, 1e-3)
    assert np.std(ms(t)) == pytest.approx(1.5, rel=1e-3)
    assert ms.peak_N() / ms.rms_N < 2.5  # Schroeder alone gives ~3 for log-spaced lines


# -- Eq. 4 and Eq. 17 ------------------------------------------------------------------------
def test_eq4_closed_form_and_double_zero(cp):
    """With T_c -> 0, Eq. 4 is b_n/(T_q+T_p) (1+m_n/b_n s)(1+T_q s)(1+T_p s)/(s(1+T_1 s))."""
    c = dataclasses.replace(cp, T_c_s=1e-9)
    f = np.geomspace(0.1, 20, 30)
    s = 2j * np.pi * f
    an = eq4_analytic(c)
    closed = an["K_i"] * (1 + an["T_mech_s"] * s) * (1 + c.T_q_s * s) * (1 + c.T_p_s * s) / (s * (1 + an["T_1_s"] * s))
    np.testing.assert_allclose(eq4_impedance(f, c), closed, rtol=1e-6)
    # with m_n/b_n = T_q and a fast pressure loop Eq. 4 is Eq. 17 with K_i = b_n/(T_q+T_p), T_2 = T_q
    fast = dataclasses.replace(c, T_p_s=1e-4, b_n_N_s_per_m=25.0, m_n_kg=25.0 * c.T_q_s)
    fit = model_eq17(fast, 0.2, 10.0, 1e-4)
    assert fit.K_i == pytest.approx(25.0 / (c.T_q_s + 1e-4), rel=0.01)
    assert fit.T2_s == pytest.approx(c.T_q_s, rel=0.01)


# -- the discrete Eq. 3 estimator ------------------------------------------------------------
def test_estimator_online_equals_offline_and_follows_eq17():
    K, T2, T1, dt = 600.0, 0.04, 0.005, 0.01
    rng = np.random.default_rng(3)
    err = rng.standard_normal((400, 6)) * 1e-3
    filt = Eq17Filter(K, T2, T1, dt, 6)
    online = np.array([filt.step(e) for e in err])
    np.testing.assert_allclose(online, estimate_link_forces(err, K, T2, T1, dt), rtol=1e-10, atol=1e-12)
    b, a = eq17_discrete(K, T2, T1, dt)
    f = np.array([0.2, 1.0, 2.0])
    _, Hd = signal.freqz(b, a, worN=f, fs=1 / dt)
    # bilinear transform: the response is Eq. 17's at the warped frequency
    fw = np.tan(np.pi * f * dt) / (np.pi * dt)
    np.testing.assert_allclose(Hd, eq17_impedance(fw, K, T2, T1), rtol=1e-9)
    np.testing.assert_allclose(np.abs(Hd), np.abs(eq17_impedance(f, K, T2, T1)), rtol=0.01)


def test_estimator_is_zero_until_tared():
    class Out:
        sl_d_m_per_s = np.full(6, 1e-3)
        sl_m_per_s = np.zeros(6)
        h = np.zeros(6)
    est = LinkForceEstimator(600.0, 0.04, 0.005, 0.01)
    d = est.step(None, Out())
    assert not d["valid"] and np.all(d["f_link_N"] == 0)
    est.tare()
    f = np.array([est.step(None, Out())["f_link_N"] for _ in range(200)])
    # a constant velocity error integrates: slope K_i * 1 mm/s = 0.6 N/s once the lead has settled
    slope = (f[-1] - f[100]) / (99 * 0.01)
    np.testing.assert_allclose(slope, 0.6, rtol=1e-6)


# -- calibration files ---------------------------------------------------------------------------
def _cal(geometry, cp):
    return Calibration(K_i=600.0, T2_s=0.04, T1_s=0.005, link="a", fmin_hz=0.2, fmax_hz=2.0, fit_rms_db=0.5,
                       fit_rms_deg=3.0, coherence_min=0.999, geometry_fingerprint=geometry_fingerprint(geometry),
                       controller_fingerprint=controller_fingerprint(cp), record="x.mcap")


def test_calibration_round_trip(tmp_path, geometry, cp):
    p = save_calibration(tmp_path / "cal.toml", _cal(geometry, cp))
    c = load_calibration(p, geometry, cp)
    assert (c.K_i, c.T2_s, c.T1_s, c.link, c.fmax_hz) == (600.0, 0.04, 0.005, "a", 2.0)
    assert c.source == "identified" and c.path == str(p)


@pytest.mark.parametrize("edit,needle", [
    (None, "no such file"),
    (lambda t: t.replace("[impedance]", "[impedance"), "not valid TOML"),
    (lambda t: t.replace('format = "pncli-impedance-calibration/1"', 'format = "x"'), "not a pncli impedance"),
    (lambda t: t.replace("K_i_N_per_m = 600.0", "K_i_N_per_m = -600.0"), "must be > 0"),
    (lambda t: t.replace("T2_s = 0.04", 'T2_s = "fast"'), "'T2_s' must be a finite number"),
    (lambda t: t.replace('link = "a"', 'link = "g"'), "allowed: a..f"),
    (lambda t: t.replace("[geometry]", "[geometryX]"), "missing table [geometry]"),
])
def test_calibration_bad_files(tmp_path, geometry, cp, edit, needle):
    p = tmp_path / "cal.toml"
    if edit is not None:
        save_calibration(p, _cal(geometry, cp))
        p.write_text(edit(p.read_text()))
    with pytest.raises(PncliError, match=needle.replace("[", r"\[").replace("(", r"\(")):
        load_calibration(p, geometry, cp)


def test_calibration_other_geometry_or_controller_refused(tmp_path, rig, geometry, cp):
    from pncli.kinematics import StewartGeometry
    p = save_calibration(tmp_path / "cal.toml", _cal(geometry, cp))
    other = StewartGeometry(dataclasses.replace(rig.geometry, base_radius_m=rig.geometry.base_radius_m * 1.05),
                            rig.cylinder.stroke_m)
    with pytest.raises(PncliError, match="another geometry"):
        load_calibration(p, other)
    with pytest.raises(PncliError, match="other controller parameters"):
        load_calibration(p, geometry, dataclasses.replace(cp, T_q_s=0.03))


# -- command line: bad input refused before anything is created ----------------------------------
def _invoke(cmd, args):
    return CliRunner().invoke(cmd, args)


@pytest.mark.parametrize("args,needle", [
    (["--link", "g"], "unknown link 'g'"),
    (["--fmin-hz", "5", "--fmax-hz", "2"], "must be below fmax"),
    (["--fmin-hz", "2", "--fmax-hz", "2"], "must be below fmax"),
    (["--fmax-hz", "60"], "Nyquist"),
    (["--fmin-hz", "0.05"], "below the resolution"),
])
def test_identify_bad_input(tmp_path, args, needle):
    from pncli.app.cli_estimation import identify
    save = tmp_path / "cal.toml"
    save.write_text("keep me\n")
    r = _invoke(identify, args + ["--out", str(tmp_path / "run"), "--save", str(save)])
    assert isinstance(r.exception, PncliError) and needle in str(r.exception)
    assert "\n" not in str(r.exception)
    assert not (tmp_path / "run").exists() and save.read_text() == "keep me\n"


def test_identify_bad_save_path(tmp_path):
    from pncli.app.cli_estimation import identify
    r = _invoke(identify, ["--out", str(tmp_path / "run"), "--save", str(tmp_path / "nope" / "cal.toml")])
    assert isinstance(r.exception, PncliError) and "does not exist" in str(r.exception)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("make,needle", [
    (lambda p: None, "no such file"),
    (lambda p: p.write_text("K_i = [\n"), "not valid TOML"),
])
def test_force_estimation_bad_calibration(tmp_path, make, needle):
    from pncli.app.cli_estimation import run_force_estimation
    cal = tmp_path / "cal.toml"
    make(cal)
    r = _invoke(run_force_estimation, ["--calibration", str(cal), "--out", str(tmp_path / "run")])
    assert isinstance(r.exception, PncliError) and needle in str(r.exception)
    assert not (tmp_path / "run").exists()


# -- the runs on the simulated rig ---------------------------------------------------------------
@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    from pncli.app.cli_estimation import identify
    d = tmp_path_factory.mktemp("ident")
    r = CliRunner().invoke(identify, ["--json", "--out", str(d / "run"), "--save", str(d / "cal.toml")])
    s = json.loads(r.output)
    # exit 0 only when every check passed, 1 when the run completed with a failed check
    assert s["status"] == "completed" and r.exit_code == (0 if s["all_checks_passed"] else 1), r.output
    return s, d


def test_identify_run(identified, geometry, cp):
    s, d = identified
    m = s["metrics"]
    assert s["status"] == "completed"
    assert [Path(f).name for f in s["figures"]] == ["fig9a_impedance.png"]
    assert m["coherence_min"] > 0.9 and m["rod_excursion_mm"] < 7.0
    # Eq. 4 of the controller fitted by Eq. 17 is near the paper's Eq. 17 (reconstruction notes §2)
    assert m["K_i_model_vs_paper_pct"] < 15 and m["T2_model_vs_paper_pct"] < 15
    # on the paper preset the link is the observer's nominal model: the identified impedance follows
    # Eq. 4 and the paper's Eq. 17 within 10 % (the light preset's does not, docs/identify.md)
    assert m["K_i_fit_vs_model_pct"] < 10 and m["T2_fit_vs_model_pct"] < 10
    assert abs(m["K_i"] / 460 - 1) < 0.1 and abs(m["T2"] / 0.047 - 1) < 0.1
    # the loop's lag with the link moving is the controller's T_p (C2's lead, Eq. 4's G_p), and it is
    # not the blocked-rod step's (test_pressure_loop)
    assert m["T_p_moving_s"] == pytest.approx(cp.T_p_s, rel=0.5)
    assert m["T_p_moving_s"] < 0.5 * cp.T_p_blocked_s
    # the identified impedance is ~ K_i / s at the lowest line (phase near -90 deg)
    assert m["lines"]["phase_id_deg"][0] < -80
    cal = load_calibration(d / "cal.toml", geometry, cp)
    assert cal.K_i == pytest.approx(m["K_i_cal"]) and cal.fmax_hz == m["cal_fmax_hz"]
    names = {c["name"]: c for c in s["checks"]}
    assert set(names) == {"K_i_fit_vs_model_pct", "T2_fit_vs_model_pct", "K_i_model_vs_paper_pct",
                          "T2_model_vs_paper_pct", "coherence_min"}


def test_identify_analysis_from_record_alone(identified, tmp_path):
    """A fresh experiment object built from the record reproduces the metrics and the figure."""
    from pncli.experiments.base import experiment_file_of_record
    from pncli.experiments.identify import Identify
    from pncli.recorder import open_record
    s, d = identified
    rd = open_record(s["record"])
    text = rd.attachments["experiment.toml"].decode()
    exp = Identify(experiment_file_of_record(Identify, Path(s["record"]), rd.metadata, text))
    m, _ = exp.analyse(rd)
    assert m["K_i"] == pytest.approx(s["metrics"]["K_i"]) and m["T2"] == pytest.approx(s["metrics"]["T2"])
    assert exp.figures(rd, tmp_path)[0].is_file()


def test_force_estimation_on_the_paper_rig_and_the_light_contrast(identified, tmp_path):
    """Fig. 9(b): on the paper preset the estimate is within 10 % of peak with its shipped calibration
    and with a fresh identification; on the light preset Eq. 4's model misses and the identified
    calibration is what makes the push right (docs/identify.md)."""
    from pncli.config.presets import preset_paths
    from pncli.app.cli_estimation import run_force_estimation
    _, d = identified
    runs = {}
    light_cp = str(preset_paths("light").controller)
    for tag, extra in (("preset", []), ("cal", ["--calibration", str(d / "cal.toml")]),
                       ("light_model", ["--rig", "light", "--controller", light_cp]),
                       ("light_preset", ["--rig", "light"])):
        r = CliRunner().invoke(run_force_estimation, ["--json", "--out", str(tmp_path / tag)] + extra)
        runs[tag] = json.loads(r.output)
        assert r.exit_code == (0 if runs[tag]["all_checks_passed"] else 1), r.output
    assert [runs[t]["calibration_origin"] for t in runs] == ["preset", "file", "model", "preset"]
    assert runs["light_model"]["warnings"] and "no identified calibration" in runs["light_model"]["warnings"][0]
    assert "warnings" not in runs["preset"]
    for t in ("preset", "cal"):
        m = runs[t]["metrics"]
        assert m["push"]["rms_err_pct_of_peak"] < 10 and m["sine"]["rms_err_pct_of_peak"] < 10, t
        assert abs(m["push"]["lag_ms"]) < 10
    assert runs["cal"]["metrics"]["impedance"]["source"] == "identified"
    lm, lp = runs["light_model"]["metrics"], runs["light_preset"]["metrics"]
    assert lp["push"]["rms_err_pct_of_peak"] < 10 < lm["push"]["rms_err_pct_of_peak"]
    assert [Path(f).name for f in runs["cal"]["figures"]] == ["fig9b_force_estimation.png"]
    # the online estimate in the record is Eq. 3 recomputed offline from /controller and /sensors
    from pncli.estimation.link_force import link_velocity_error
    from pncli.recorder import open_record
    rd = open_record(runs["cal"]["record"])
    est = rd.array("/estimate", "f_link_N")
    k0 = int(np.argmax(rd.array("/estimate", "valid")[:, 0] > 0))
    err = link_velocity_error(rd.array("/controller", "sl_d_m_per_s"), rd.array("/sensors", "rod_m"), 0.01)
    c = rd.metadata["calibration"]
    np.testing.assert_allclose(est, estimate_link_forces(err, c["K_i"], c["T2_s"], c["T1_s"], 0.01, k0), atol=1e-9)
