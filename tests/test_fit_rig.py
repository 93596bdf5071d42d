"""pncli fit-rig: a small round trip (simulator and emulator records), identifiability, bad input.

Short records (2.5 s of open loop) and two parameters each, in this process (--workers 0),
so the file takes seconds; the full round trip with four 30 s records is
benchmarks/fit_rig/run.py (docs/fit-rig.md).
"""

import dataclasses
import json
import re

import pytest

from pncli.app.cli import main
from pncli.experiments.registry import get_experiment
from pncli.experiments.runner import RunOptions, run_experiment
from pncli.fitrig.params import get_value, parse_names, with_values
from pncli.fitrig.target import rig_to_toml
from pncli.plant.params import load_rig

OL = {"duration_s": 2.5}


def run_cli(args, capsys):
    with pytest.raises(SystemExit) as e:
        main(args)
    out, err = capsys.readouterr()
    return e.value.code, out, err


def _rig_file(tmp_path, name, rig):
    p = tmp_path / f"{name}.toml"
    p.write_text(rig_to_toml(dataclasses.replace(rig, name=name)))
    return p


@pytest.fixture(scope="module")
def truth_and_record(tmp_path_factory):
    """A rig 30 % heavier with 25 % smaller valves than the paper preset, and 2.5 s of open loop on it."""
    d = tmp_path_factory.mktemp("fitrig")
    paper = load_rig("paper")
    truth = with_values(paper, ["mass", "conductance"], [1.3 * 1.33, 0.75 * 4.0e-10])
    rf = _rig_file(d, "truth", truth)
    s = run_experiment(get_experiment("open-loop"), RunOptions("open-loop", overrides=OL, rig=rf, seed=3,
                                                               out=d / "ol", progress=False))
    assert s["status"] == "completed"
    return d, truth, d / "ol" / "record.mcap"


def test_round_trip_recovers_mass_and_conductance(truth_and_record, capsys):
    d, truth, rec = truth_and_record
    out = d / "fitted.toml"
    code, stdout, err = run_cli(["fit-rig", str(rec), "--params", "mass,conductance", "--workers", "0",
                                 "--out", str(out), "--json"], capsys)
    assert code == 0, err
    s = json.loads(stdout)
    assert s["unidentified"] == {}
    for n in ("mass", "conductance"):
        assert s["value"][n] == pytest.approx(get_value(truth, n), rel=0.03), n
        assert s["prior"][n] == pytest.approx(get_value(load_rig("paper"), n))
    assert s["records"][0]["fitted_rms_sigma"] < 0.2 * s["records"][0]["start_rms_sigma"]
    fitted = load_rig(out)   # the presets' format, loadable as --rig
    assert fitted.platform.mass_kg == pytest.approx(s["value"]["mass"])
    # the inertias scale with the mass
    assert fitted.platform.inertia_xx_kg_m2 / fitted.platform.mass_kg == pytest.approx(2.49e-3 / 1.33)
    text = out.read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("mass_kg"))
    assert "fitted by pncli fit-rig from ol: mass = " in line and "standard error" in line
    assert re.search(r'^bore_m = \{ value = 0.010, source = "paper §2" \}', text, re.M)   # the rest untouched
    assert all(f.endswith(".png") for f in s["figures"]) and len(s["figures"]) == 1


def test_a_parameter_the_record_cannot_see_is_named_and_kept(tmp_path, capsys):
    """The platform never leaves its end stops (duty 0.3, 27 kPa): its viscous damping has no effect."""
    rec_dir = tmp_path / "low"
    s = run_experiment(get_experiment("open-loop"),
                       RunOptions("open-loop", overrides={"times_s": [0.0, 0.3], "duties": [0.0, 0.3],
                                                          "duration_s": 1.5}, out=rec_dir, progress=False))
    assert s["status"] == "completed" and s["metrics"]["rod_max_m"] < 1e-4
    out = tmp_path / "fit.toml"
    start = _rig_file(tmp_path, "start", with_values(load_rig("paper"), ["conductance"], [3.0e-10]))
    code, stdout, err = run_cli(["fit-rig", str(rec_dir), "--params", "viscous,conductance", "--rig", str(start),
                                 "--workers", "0", "--out", str(out), "--json"], capsys)
    s = json.loads(stdout)
    assert "viscous" in s["unidentified"] and s["fitted"] == ["conductance"], s["unidentified"]
    assert s["value"]["viscous"] == s["prior"]["viscous"] == 23.0
    assert s["value"]["conductance"] == pytest.approx(4.0e-10, rel=0.05)   # the record's own rig (paper)
    line = next(ln for ln in out.read_text().splitlines() if ln.startswith("viscous_N_s_per_m"))
    assert "value = 23.0" in line and "viscous not identifiable" in line


def test_serial_record_from_the_emulator(tmp_path, capsys):
    from pncli.emulator import DeviceModel, Emulator, PtyTransport
    truth = with_values(load_rig("paper"), ["mass"], [1.7])
    dev = DeviceModel(truth, seed=0, lockstep=True)
    tr = PtyTransport()
    emu = Emulator(dev, tr, mode="lockstep").start()
    try:
        s = run_experiment(get_experiment("open-loop"), RunOptions("open-loop", overrides=OL, backend="serial",
                                                                   port=tr.url, out=tmp_path / "ser", progress=False))
    finally:
        emu.stop()
        emu.join(2)
        tr.close()
    assert s["status"] == "completed"
    code, stdout, err = run_cli(["fit-rig", str(tmp_path / "ser"), "--params", "mass", "--workers", "0",
                                 "--out", str(tmp_path / "f.toml"), "--json"], capsys)
    assert code == 0, err
    assert json.loads(stdout)["value"]["mass"] == pytest.approx(1.7, rel=0.03)


def test_bad_input_is_one_line_and_exit_2(truth_and_record, tmp_path, capsys):
    d, truth, rec = truth_and_record
    other = _rig_file(tmp_path, "other", dataclasses.replace(
        truth, geometry=dataclasses.replace(truth.geometry, base_radius_m=0.06)))
    cases = [
        (["--params", "mass,wingspan"], "unknown parameter 'wingspan'"),
        (["--params", "conductance,supply_conductance"], "name either it or them"),
        (["--rig", str(other)], "recorded on another geometry"),
        (["--horizon", "-1"], "--horizon"),
    ]
    for extra, msg in cases:
        out = tmp_path / "x.toml"
        code, stdout, err = run_cli(["fit-rig", str(rec), "--workers", "0", "--out", str(out), *extra], capsys)
        assert code == 2 and msg in err and err.count("\n") == 1 and err.startswith("error: "), (extra, err)
        assert not out.exists()
    code, _, err = run_cli(["fit-rig", str(tmp_path / "none.mcap"), "--out", str(tmp_path / "x.toml")], capsys)
    assert code == 2 and "no such file" in err
    code, _, err = run_cli(["fit-rig", "--out", str(tmp_path / "x.toml")], capsys)
    assert code == 2 and "at least one LOG" in err


def test_a_record_with_no_commands_is_refused(tmp_path, capsys):
    from pncli.recorder.writer import Recorder
    p = tmp_path / "empty.mcap"
    rig = load_rig()
    r = Recorder(p, {"run": {"experiment": "open-loop", "backend": "sim", "seed": 0}, "rig": rig.to_dict()})
    for k in range(20):
        r.log("/sensors", k * 0.01, seq=k, rod_m=[0.0] * 6, pressure_Pa=[0.0] * 6, force_N=0.0,
              faults=0, applied_seq=-1)
    r.finish()
    r.close()
    code, _, err = run_cli(["fit-rig", str(p), "--workers", "0", "--out", str(tmp_path / "x.toml")], capsys)
    assert code == 2 and "no commands" in err and err.count("\n") == 1


def test_parse_names():
    assert parse_names("mass, viscous") == ("mass", "viscous")
    assert "mass" in parse_names(None)


def test_rig_to_toml_round_trips(tmp_path):
    """--target paper runs identify on candidate rigs written by rig_to_toml: nothing may be lost."""
    paper = load_rig("paper")
    p = _rig_file(tmp_path, "paper", paper)
    assert load_rig(p).to_dict() == paper.to_dict()


def test_near_singular_jacobian_names_the_confounded_parameter():
    import numpy as np
    from pncli.fitrig.fit import _weak_by_svd
    rng = np.random.default_rng(0)
    J = rng.normal(size=(200, 3))
    assert _weak_by_svd(J, ["a", "b", "c"], 1e-3) == {}
    J[:, 2] = 2.0 * J[:, 0] + 1e-6 * rng.normal(size=200)     # c only ever moves with a
    weak = _weak_by_svd(J, ["a", "b", "c"], 1e-3)
    assert len(weak) == 1 and set(weak) <= {"a", "c"} and "confounded with" in next(iter(weak.values()))
    J[:, 1] = 0.0                                              # b has no effect at all
    assert "zero Jacobian column" in _weak_by_svd(J, ["a", "b", "c"], 1e-3)["b"]
    # two numbers cannot fix three parameters (--target paper with a third)
    assert len(_weak_by_svd(rng.normal(size=(2, 3)), ["m", "v", "c"], 1e-3)) == 1
