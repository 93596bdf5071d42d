"""Compliance display: the contact point and force from the servo alone, at several contact points."""

import math
import re

import numpy as np
import pytest

from pncli.compliance.contact import contact_from_wrench
from pncli.compliance.stiffness import axis_stiffness, compliance_matrix, unit_vector
from pncli.experiments.registry import get_experiment
from pncli.experiments.runner import RunOptions, run_experiment


def test_eq8_recovers_the_contact_point_from_a_pure_normal_force():
    for a_deg in (-180, -120, -30, 0, 45, 170):
        for b_deg in (5, 30, 60, 89):
            u = unit_vector(math.radians(a_deg), math.radians(b_deg))
            norm, a, b = contact_from_wrench(7.0 * u)
            assert norm == pytest.approx(7.0)
            assert math.degrees(a) == pytest.approx(a_deg if a_deg != -180 else 180, abs=1e-9) or \
                abs(abs(math.degrees(a)) - 180) < 1e-9
            assert math.degrees(b) == pytest.approx(b_deg, abs=1e-9)


@pytest.mark.parametrize("beta_deg", [10.0, 45.0, 60.0, 85.0])
def test_stiffness_rules_keep_eq13_and_their_definition(beta_deg):
    b = math.radians(beta_deg)
    kd = 5000.0
    u = unit_vector(0.3, b)
    k14 = axis_stiffness(kd, b, "paper-eq14")
    assert k14[2] / k14[0] == pytest.approx(4.0) and k14[1] == k14[0]          # Eq. 13
    assert np.linalg.norm(k14 * u) == pytest.approx(kd)                          # Eq. 10: |K u| = K_d
    kdn = axis_stiffness(kd, b, "displacement-norm")
    Kinv = compliance_matrix(kdn)[:3, :3]
    assert kdn[2] / kdn[0] == pytest.approx(4.0)
    assert 1.0 / np.linalg.norm(Kinv @ u) == pytest.approx(kd)                   # |f| / |K^-1 f| = K_d


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """Identify first, as a user does on a rig, and keep its calibration."""
    from pncli.app.cli_estimation import save_from_summary
    d = tmp_path_factory.mktemp("cal")
    s = run_experiment(get_experiment("identify"), RunOptions("identify", out=d / "identify", progress=False))
    return str(save_from_summary(s, d / "calibration.toml", 0.9))


@pytest.mark.parametrize("alpha_deg,beta_deg", [(-120.0, 60.0), (30.0, 35.0), (150.0, 80.0)])
def test_contact_point_and_force_at_several_points(calibration, tmp_path, alpha_deg, beta_deg):
    s = run_experiment(get_experiment("compliance-display"),
                       RunOptions("compliance-display", overrides={"alpha_deg": alpha_deg, "beta_deg": beta_deg},
                                  calibration=calibration, out=tmp_path / "cd", progress=False))
    assert s["status"] == "completed", s["reason"]
    m = s["metrics"]
    assert m["alpha_err_deg"] < 5 and m["beta_err_deg"] < 5
    assert m["force_rms_err_pct"] < 10
    assert m["valid_fraction_of_contact"] > 0.7
    # the stiffness held while the finger holds is the one asked for (the loading slope is
    # bounded by the display's bandwidth, docs/compliance.md).  On the paper preset the held
    # stiffness reads 5.0-5.35 N/mm: the static force estimate is 3-5 % low (the calibration's
    # K_i 458 N/m, fitted over 0.2-2 Hz, against the rig's 470 N/m at 0.2 Hz), so the bound is the
    # force estimate's own (10 %), not the 5 % the light rig met with its 2 %
    assert m["hold_stiffness_N_per_mm"] == pytest.approx(5.0, rel=0.10)
    # and while loading, at low, middle and high contact points alike (the compensation's two terms)
    assert m["stiffness_err_pct"] < 15


def test_servo_compensation_renders_kd_while_loading(calibration, tmp_path):
    """At K_d = 5 N/mm the paper's Eq. 11 alone is soft while the force rises (the servo's own
    compliance, Eq. 12.b); the experiment file's compensation brings the loading slope to K_d."""
    err = {}
    for g in (0.0, None):
        over = {} if g is None else {"servo_compensation": g, "reference_lead": g}
        s = run_experiment(get_experiment("compliance-display"),
                           RunOptions("compliance-display", overrides=over, calibration=calibration,
                                      out=tmp_path / f"cd{g}", progress=False))
        assert s["status"] == "completed", s["reason"]
        err[g] = s["metrics"]["stiffness_err_pct"]
    assert err[None] < 15            # the check at the default contact point
    assert err[0.0] > 2 * err[None]  # and it is the compensation that does it


def test_a_push_beyond_the_stroke_ends_safely(calibration, tmp_path):
    s = run_experiment(get_experiment("compliance-display"),
                       RunOptions("compliance-display", overrides={"kd_N_per_mm": 1.0}, calibration=calibration,
                                  out=tmp_path / "cd", progress=False))
    assert s["status"] == "aborted" and "exceeds the rig's stroke" in s["reason"]
    from pncli.recorder import open_record
    rd = open_record(tmp_path / "cd" / "record.mcap")
    assert not rd.truncated and rd.status == "aborted"
    duties = rd.array("/command", "duties")
    assert duties.shape[0] > 100


@pytest.mark.parametrize("args,needle", [
    (["--kd", "0"], "K_d = 0 N/mm"),
    (["--kd", "nan"], "is nan; a finite number is required"),
    (["--beta", "-10"], "off the shell"),
    (["--beta", "120"], "off the shell"),
    (["--alpha", "400"], "above the allowed maximum"),
])
def test_bad_compliance_input(tmp_path, capsys, args, needle):
    from pncli.app.cli import main
    with pytest.raises(SystemExit) as e:
        main(["run", "compliance-display", *args, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and needle in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("experiment", ["compliance-display", "compliance-frequency"])
def test_servo_lag_needs_three_axes(tmp_path, capsys, experiment):
    from pncli.app.cli import main
    from pncli.experiments.base import experiments_dir
    text = (experiments_dir() / f"{experiment}.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(re.sub(r"(?m)^servo_lag_s = .*$", "servo_lag_s = [0.03, 0.03]", text))
    with pytest.raises(SystemExit) as e:
        main(["run", experiment, "--config", str(bad), "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1
    assert "'parameters.servo_lag_s' needs 3 entries (x, y, z), got 2" in err
    assert not (tmp_path / "x").exists()
