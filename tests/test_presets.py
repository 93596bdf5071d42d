"""Rig presets: resolution of --rig, sources of every value, shipped calibrations that are not stale."""

import json

import pytest
from click.testing import CliRunner

from pncli.config.presets import PRESETS, preset_paths, resolve_rig
from pncli.config.schema import load_toml
from pncli.control.params import load_controller
from pncli.errors import ConfigError
from pncli.estimation.calibration import (controller_fingerprint, geometry_fingerprint, load_calibration,
                                          rig_fingerprint)
from pncli.kinematics import StewartGeometry
from pncli.plant.params import load_rig


def test_resolve_rig_names_paths_and_bad_values(tmp_path):
    assert resolve_rig(None).preset == "paper"
    for name in PRESETS:
        c = resolve_rig(name)
        assert c.preset == name and c.rig.is_file() and c.controller.is_file() and c.calibration.is_file()
        assert load_rig(name).name == name
    own = tmp_path / "my-rig.toml"
    own.write_text(preset_paths("light").rig.read_text())
    c = resolve_rig(str(own))
    assert c.preset is None and c.rig == own and c.calibration is None
    assert c.controller == preset_paths("paper").controller
    with pytest.raises(ConfigError, match="no such file, and not a preset"):
        resolve_rig("heavy")


@pytest.mark.parametrize("name", PRESETS)
def test_every_value_of_a_preset_has_a_source(name):
    """Every parameter of the rig and controller files is written with its provenance."""
    c = preset_paths(name)
    for path in (c.rig, c.controller):
        raw = load_toml(path)

        def walk(t, where):
            for k, v in t.items():
                if isinstance(v, dict) and "value" not in v:
                    walk(v, f"{where}{k}.")
                elif k != "name":
                    assert isinstance(v, dict) and v.get("source"), f"{path.name}: {where}{k} has no source"
        walk(raw, "")


def test_paper_preset_sources_name_the_paper_datum():
    """The inferred values say which of the paper's measurements they were read from."""
    src = load_rig("paper").sources()
    for key in ("platform.mass_kg", "friction.viscous_N_s_per_m", "friction.coulomb_N"):
        assert src[key].startswith("inferred from "), key
    assert "Eq. 17" in src["platform.mass_kg"] and "Eq. 17" in src["friction.viscous_N_s_per_m"]
    assert "Fig. 8" in src["friction.coulomb_N"]


@pytest.mark.parametrize("name", PRESETS)
def test_shipped_calibration_is_not_stale(name):
    """Regenerate with `pncli identify --rig NAME --save pncli/data/rigs/NAME-calibration.toml`."""
    c = preset_paths(name)
    rig, cp = load_rig(name), load_controller(c.controller)
    geo = StewartGeometry(rig.geometry, rig.cylinder.stroke_m)
    cal = load_calibration(c.calibration, geo, cp)  # refuses another geometry or controller
    assert cal.controller_fingerprint == controller_fingerprint(cp)
    assert cal.geometry_fingerprint == geometry_fingerprint(geo)
    assert load_toml(c.calibration)["rig"]["fingerprint"] == rig_fingerprint(rig), \
        f"{c.calibration.name} was identified on other rig parameters: regenerate it"


def test_record_names_the_preset_and_light_runs(tmp_path):
    from pncli.app.cli import cli
    from pncli.recorder import open_record
    r = CliRunner().invoke(cli, ["run", "step-response", "--axis", "z", "--rig", "light", "--json",
                                 "--out", str(tmp_path / "run")])
    assert r.exit_code in (0, 1), r.output
    s = json.loads(r.output)
    assert s["status"] == "completed" and s["rig_preset"] == "light"
    rd = open_record(s["record"])
    assert rd.metadata["run"]["rig_preset"] == "light" and rd.metadata["rig"]["name"] == "light"
    assert rd.metadata["controller"]["m_n_kg"] == load_controller(preset_paths("light").controller).m_n_kg


def _main(args, capsys):
    from pncli.app.cli import main
    with pytest.raises(SystemExit) as e:
        main(args)
    return e.value.code, capsys.readouterr().err


def test_bad_rig_value_is_one_error_line(tmp_path, capsys):
    code, err = _main(["run", "step-response", "--rig", "heavy", "--out", str(tmp_path / "run")], capsys)
    assert code == 2 and err.startswith("error: ") and "no such file, and not a preset" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


def test_servo_compensation_refuses_an_unidentified_impedance(tmp_path, capsys):
    """A compensated display on Eq. 4's model resonates when the rig is not the model: refused."""
    own = tmp_path / "rig.toml"
    own.write_text(preset_paths("paper").rig.read_text())
    code, err = _main(["run", "compliance-display", "--rig", str(own), "--out", str(tmp_path / "run")], capsys)
    assert code == 2 and "needs an identified link impedance" in err
    assert not (tmp_path / "run").exists()


def test_paper_rig_is_stable_with_a_tenth_of_its_friction(tmp_path):
    """No divergence that the friction hides (issue 12): the Coulomb friction at a tenth."""
    import re
    from pncli.experiments.registry import get_experiment
    from pncli.experiments.runner import RunOptions, run_experiment
    text = preset_paths("paper").rig.read_text()
    text = re.sub(r"^(coulomb_N = \{ value = )[^,]+,", r"\g<1>0.005,", text, flags=re.M)
    text = re.sub(r"^(coulomb_per_pressure_N_per_Pa = \{ value = )[^,]+,", r"\g<1>0.015e-6,", text, flags=re.M)
    rig = tmp_path / "tenth.toml"
    rig.write_text(text)
    assert load_rig(rig).friction.coulomb_N == 0.005
    s = run_experiment(get_experiment("step-response"),
                       RunOptions("step-response", rig=str(rig), controller=str(preset_paths("paper").controller),
                                  out=tmp_path / "run", progress=False))
    assert s["status"] == "completed", s["reason"]
    assert max(m["rms_dev_pct"] for m in s["metrics"].values() if isinstance(m, dict)) < 4.0
