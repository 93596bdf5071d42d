"""pncli info, plot --format, compare --json on real runs (one axis of step-response)."""

from __future__ import annotations

import datetime as dt
import json

import pytest

from pncli.app.cli import main
from pncli.recorder import open_record


def _run(tmp_path_factory, seed):
    from pncli.experiments.registry import get_experiment
    from pncli.experiments.runner import RunOptions, run_experiment
    out = tmp_path_factory.mktemp(f"run{seed}")
    return run_experiment(get_experiment("step-response"),
                          RunOptions("step-response", out=out, seed=seed, progress=False, overrides={"axes": ["z"]}))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return _run(tmp_path_factory, 0), _run(tmp_path_factory, 1)


def _cli(capsys, *args):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    out, err = capsys.readouterr()
    return e.value.code, out, err


def test_info_json_of_a_run(runs, capsys):
    a, _ = runs
    code, out, _ = _cli(capsys, "info", a["log"], "--json")
    assert code == 0
    info = json.loads(out)
    rd = open_record(a["record"])
    assert {t["topic"]: t["count"] for t in info["topics"]} == {t: rd.message_count(t) for t in rd.topics()}
    assert {"/legs", "/scene", "/events"} <= {t["topic"] for t in info["topics"]}
    run = info["run"]
    assert run["experiment"] == "step-response" and run["backend"] == "sim" and run["seed"] == 0
    assert run["git_dirty"] in (True, False) and len(run["git_sha"]) == 40
    assert run["dependencies"]["numpy"] and run["dependencies"]["foxglove-sdk"]
    assert isinstance(run["command_line"], list) and run["rig_preset"]
    assert info["checks_total"] == len(a["checks"]) > 0
    assert info["duration_s"] == pytest.approx(a["simulated_s"], abs=0.05)
    # the first message's log time is the run's wall-clock start, within a minute
    start = dt.datetime.fromisoformat(info["start_utc"])
    assert abs((start - dt.datetime.fromisoformat(a["start_utc"])).total_seconds()) < 60


def test_plot_writes_pdf_and_svg(runs, capsys, tmp_path):
    a, _ = runs
    code, out, _ = _cli(capsys, "plot", a["log"], "--format", "pdf", "--out", tmp_path / "p")
    assert code == 0
    pdfs = sorted((tmp_path / "p").glob("*.pdf"))
    assert pdfs and all(p.read_bytes()[:5] == b"%PDF-" for p in pdfs)
    assert not list((tmp_path / "p").glob("*.png"))
    code, out, _ = _cli(capsys, "plot", a["log"], "--format", "svg", "--out", tmp_path / "s")
    assert code == 0 and b"<svg" in next((tmp_path / "s").glob("*.svg")).read_bytes()[:500]
    code, out, err = _cli(capsys, "plot", a["log"], "--format", "gif")
    assert code == 2 and err.startswith("error: ")


def test_compare_json_both_runs_and_differences(runs, capsys, tmp_path):
    a, b = runs
    code, out, _ = _cli(capsys, "compare", a["log"], b["log"], "--json", "--out", tmp_path)
    assert code == 0
    doc = json.loads(out)
    assert doc["a"]["metrics"] == a["metrics"] and doc["b"]["metrics"] == b["metrics"]
    assert doc["a"]["label"] != doc["b"]["label"]
    d = doc["differences"]["z.rms_dev_pct"]
    assert d["a"] == a["metrics"]["z"]["rms_dev_pct"] and d["b"] == b["metrics"]["z"]["rms_dev_pct"]
    assert d["b_minus_a"] == pytest.approx(d["b"] - d["a"])
    assert doc["a"]["checks_total"] == len(a["checks"])
    assert doc["figures"] and all(f.endswith(".png") for f in doc["figures"])
    code, out, _ = _cli(capsys, "compare", a["log"], b["log"], "--out", tmp_path)
    assert code == 0 and "z.rms_dev_pct" in out and "B - A" in out


def test_shell_completion_of_axis_backend_and_log(tmp_path):
    import os
    import subprocess
    import sys
    (tmp_path / "run1").mkdir()

    def complete(words, cword):
        env = dict(os.environ, _PNCLI_COMPLETE="bash_complete", COMP_WORDS=" ".join(words), COMP_CWORD=str(cword))
        out = subprocess.run([sys.executable, "-c", "from pncli.app.cli import main; main()"], env=env, cwd=tmp_path,
                             capture_output=True, text=True, timeout=60).stdout
        return [ln.split(",", 1)[1] for ln in out.splitlines() if "," in ln]
    assert complete(["pncli", "run", "step-response", "--axis", "r"], 4) == ["roll"]
    assert complete(["pncli", "run", "step-response", "--backend", "s"], 4) == ["sim", "serial"]
    assert "file" in subprocess.run(
        [sys.executable, "-c", "from pncli.app.cli import main; main()"],
        env=dict(os.environ, _PNCLI_COMPLETE="bash_complete", COMP_WORDS="pncli info ru", COMP_CWORD="2"),
        cwd=tmp_path, capture_output=True, text=True, timeout=60).stdout  # paths completed by the shell
