"""Position control on the simulated rig (Fig. 8) and the run contract."""

import json

import numpy as np
import pytest

from pncli.app.cli import main


def run_cli(args, capsys):
    with pytest.raises(SystemExit) as e:
        main(args)
    out, err = capsys.readouterr()
    return e.value.code, out, err


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    from pncli.experiments.registry import get_experiment
    from pncli.experiments.runner import RunOptions, run_experiment
    out = tmp_path_factory.mktemp("run") / "step"
    return run_experiment(get_experiment("step-response"), RunOptions("step-response", out=out, progress=False))


def test_every_axis_tracks_eq1(full_run):
    s = full_run
    assert s["status"] == "completed"
    assert set(s["metrics"]) == {"x", "y", "z", "roll", "pitch", "yaw"}
    for ax, m in s["metrics"].items():
        assert m["rms_dev_pct"] < 5, (ax, m)
        assert m["steady_state_err_pct"] < 2, (ax, m)
        assert m["max_cross_coupling_pct"] < 5, (ax, m)
    assert s["checks"] and all(c["passed"] for c in s["checks"])


def test_run_folder_holds_record_figures_summary(full_run):
    from pathlib import Path
    from pncli.recorder import open_record
    d = Path(full_run["log"])
    assert (d / "record.mcap").is_file() and (d / "summary.json").is_file()
    assert [Path(f).name for f in full_run["figures"]] == ["fig8a_translation.png", "fig8b_rotation.png"]
    on_disk = json.loads((d / "summary.json").read_text())
    for key in ("experiment", "backend", "log", "figures", "metrics", "checks"):
        assert key in on_disk
    rd = open_record(d / "record.mcap")
    assert rd.status == "completed" and not rd.truncated
    assert rd.summary["metrics"]["z"]["rms_dev_pct"] == pytest.approx(full_run["metrics"]["z"]["rms_dev_pct"])
    # the controller only ever converged its forward kinematics
    it = rd.array("/controller", "fk_iterations")
    assert it.max() <= 10 and rd.array("/controller", "fk_residual_m").max() < 1e-9


def test_model_dots_are_eq1(full_run):
    """The recorded model response equals Eq. 1 driven by the recorded H_d (ZOH)."""
    from scipy import signal
    from pncli.recorder import open_record
    from pathlib import Path
    rd = open_record(Path(full_run["log"]) / "record.mcap")
    hd = rd.array("/controller", "h_d")[:, 2]
    hm = rd.array("/controller", "h_model")[:, 2]
    sysd = signal.cont2discrete(signal.tf2ss([64.0], [1, 16.0, 64.0]), 0.01, method="zoh")
    y = signal.dlsim(sysd[:4] + (0.01,), hd - hd[0])[1][:, 0] + hd[0]
    np.testing.assert_allclose(hm[200:], y[200:], atol=1e-8)


def test_json_output_and_single_axis(tmp_path, capsys):
    code, out, err = run_cli(["run", "step-response", "--axis", "z", "--json", "--out", str(tmp_path / "r")], capsys)
    assert code == 0
    s = json.loads(out)
    assert list(s["metrics"]) == ["z"] and s["backend"] == "sim"
    assert all(c["passed"] for c in s["checks"])


@pytest.mark.parametrize("args,needle", [
    (["run", "step-response", "--axis", "w"], "unknown axis 'w'"),
    (["run", "step-response", "--backend", "usb"], "unknown backend 'usb'"),
])
def test_bad_input_one_line_exit_2(tmp_path, capsys, args, needle):
    code, out, err = run_cli(args + ["--out", str(tmp_path / "x")], capsys)
    assert code == 2
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("old,new,needle", [
    ("amplitudes = [0.003,", "amplitudes = [0.03,", "outside the workspace"),
    ("zeta = [1.0, 2.0,", "zeta = [0.0, 2.0,", "must be > 0"),
    ("wn_rad_per_s = [8.0,", "wn_rad_per_s = [-8.0,", "must be > 0"),
])
def test_bad_experiment_file(tmp_path, capsys, old, new, needle):
    from pncli.experiments.base import experiments_dir
    text = (experiments_dir() / "step-response.toml").read_text()
    assert old in text
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text.replace(old, new, 1))
    code, out, err = run_cli(["run", "step-response", "--config", str(cfg), "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and needle in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_geometry_json(capsys):
    code, out, err = run_cli(["geometry", "--json"], capsys)
    assert code == 0
    s = json.loads(out)
    assert len(s["jtj_diag"]) == 6 and len(s["paper_jtj_diag"]) == 6
    assert s["max_offdiag_ratio"] < 0.01
    assert abs(s["compliance_center_mm"][2] - 4.6) < 0.3


def test_open_loop_run(tmp_path, capsys):
    code, out, err = run_cli(["run", "open-loop", "--json", "--out", str(tmp_path / "ol")], capsys)
    assert code == 0
    s = json.loads(out)
    assert s["status"] == "completed" and (tmp_path / "ol" / "open_loop.png").is_file()
    assert s["metrics"]["rod_max_m"] > 0.01  # duty 0.6 extends the rods toward the stop


def test_plot_from_the_record_reproduces_the_run_figures(full_run, tmp_path, capsys):
    import matplotlib.image as mpimg
    from pathlib import Path
    code, out, err = run_cli(["plot", full_run["log"], "--out", str(tmp_path)], capsys)
    assert code == 0
    for f in full_run["figures"]:
        a = mpimg.imread(f)
        b = mpimg.imread(tmp_path / Path(f).name)
        assert a.shape == b.shape and np.array_equal(a, b)


def test_compare_overlays_two_runs(full_run, tmp_path, capsys):
    code, out, err = run_cli(["compare", full_run["log"], full_run["log"], "--out", str(tmp_path)], capsys)
    assert code == 0 and (tmp_path / "compare_fig8a_translation.png").is_file()


def test_plot_refuses_what_is_not_a_record(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap at all")
    code, out, err = run_cli(["plot", str(bad)], capsys)
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1
