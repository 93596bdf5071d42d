"""Faults beyond bad input (issue 14): a full disk, a diverging simulation, damaged records,
the exit codes of finished runs, the typed ``[checks]`` and the packaged experiment files."""

from __future__ import annotations

import dataclasses
import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pncli.app.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _run_main(args, capsys):
    capsys.readouterr()
    try:
        main([str(a) for a in args])
        code = 0
    except SystemExit as e:
        code = e.code
    return code, *capsys.readouterr()


# -- a full disk --------------------------------------------------------------------------
def _small_files(limit_bytes: int):
    def pre():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # a write beyond the limit fails (EFBIG)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return pre


def test_failed_write_stops_the_run_exit_3_record_recoverable(tmp_path):
    """The record cannot grow beyond 200 KB (RLIMIT_FSIZE: the same failed write as a full
    disk, without needing root): the run stops at the first failed write, one error line,
    exit 3, and what was written is recovered whole."""
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "pncli.app.cli", "run", "step-response", "--axis", "z", "--json",
                        "--out", str(out)], cwd=tmp_path, env=env, capture_output=True, text=True,
                       preexec_fn=_small_files(200_000), timeout=300)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 3, p.stderr
    assert len(lines) == 1 and lines[0].startswith("error: writing the record failed"), p.stderr
    assert "Traceback" not in p.stderr and "AttemptedWriteAfterFailure" not in p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "aborted" and "record write failed" in s["reason"]
    assert 0 < s["simulated_s"] < 9.0   # stopped early, not simulated to the end
    from pncli.recorder import open_record
    from pncli.recorder.recover import recover
    rd = open_record(out / "record.mcap")
    assert rd.truncated
    fixed = recover(out / "record.mcap", tmp_path / "fixed.mcap")
    rd2 = open_record(fixed)
    assert not rd2.truncated and rd2.message_count("/sensors") > 100
    assert not (out / ".pncli.lock").exists()


def test_nan_state_aborts_for_safety():
    from pncli.errors import RunAborted, SimulationDiverged
    from pncli.plant.params import load_rig
    from pncli.plant.rig import SimulatedRig
    rig = SimulatedRig(load_rig(), seed=0, initial="home")
    rig.step(np.full(6, 0.3))
    rig.x[14] = np.nan   # an air mass: the integration can only spread it
    with pytest.raises(SimulationDiverged, match="diverged"):
        rig.step(np.full(6, 0.3))
    assert issubclass(SimulationDiverged, RunAborted) and SimulationDiverged.exit_code == 3


# -- exit codes of finished runs ------------------------------------------------------------
def test_step_response_all_checks_pass_exits_0_failing_check_exits_1(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _run_main(["run", "step-response", "--axis", "z", "--json", "--out", "ok"], capsys)
    s = json.loads(out)
    assert code == 0 and s["status"] == "completed" and all(c["passed"] for c in s["checks"]), err
    text = (ROOT / "experiments" / "step-response.toml").read_text()
    (tmp_path / "strict.toml").write_text(text.replace("rms_dev_pct = 5.0", "rms_dev_pct = 0.001"))
    code, out, err = _run_main(["run", "step-response", "--axis", "z", "--json", "--out", "strict",
                                "--config", "strict.toml"], capsys)
    s = json.loads(out)
    assert code == 1 and s["status"] == "completed", err
    assert [c["name"] for c in s["checks"] if not c["passed"]] == ["z.rms_dev_pct"]
    # the same --out again: refused, the first record untouched
    before = (tmp_path / "ok" / "record.mcap").read_bytes()
    code, out, err = _run_main(["run", "step-response", "--axis", "z", "--out", "ok"], capsys)
    assert code == 2 and err.startswith("error: --out ok: already holds a run")
    assert (tmp_path / "ok" / "record.mcap").read_bytes() == before


def test_aborted_summary_exits_3(capsys):
    from pncli.app.cli_common import report_run
    with pytest.raises(SystemExit) as e:
        report_run({"experiment": "x", "status": "aborted", "reason": "rod reading outside the stroke",
                    "checks": [], "record": "r.mcap"}, as_json=True)
    assert e.value.code == 3
    err = capsys.readouterr().err
    assert err.count("error:") == 1 and "outside the stroke" in err


# -- damaged records ----------------------------------------------------------------------
def _records(data: bytes):
    """(opcode, start, end) of every top-level record of an MCAP file."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        op, n = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        out.append((op, pos, pos + 9 + n))
        pos += 9 + n
        if op == 0x02:  # footer
            break
    return out


def test_recover_keeps_the_summary_of_a_finished_run_that_lost_its_index(tmp_path):
    from pncli.recorder import open_record
    from pncli.recorder.recover import recover
    from pncli.recorder.synthetic import write_demo_record
    p = tmp_path / "r.mcap"
    write_demo_record(p, seconds=2.0)
    data = p.read_bytes()
    data_end = [s for op, s, e in _records(data) if op == 0x0F][0]   # DataEnd: the summary section follows
    p.write_bytes(data[:data_end + 5])   # index, summary section and footer lost
    rd = open_record(p)
    assert rd.truncated and rd.status == "completed"
    fixed = open_record(recover(p, tmp_path / "fixed.mcap"))
    assert fixed.status == "completed" and fixed.summary.get("recovered") is True
    assert fixed.message_count("/sensors") == rd.message_count("/sensors") == 200


def test_reader_reads_past_a_damaged_chunk(tmp_path):
    from pncli.recorder import open_record
    from pncli.recorder.recover import recover
    from pncli.recorder.synthetic import write_demo_record
    p = tmp_path / "r.mcap"
    write_demo_record(p, seconds=6.0, chunk_size=16 * 1024)
    n_all = open_record(p).message_count("/sensors")
    data = bytearray(p.read_bytes())
    chunks = [(s, e) for op, s, e in _records(bytes(data)) if op == 0x06]
    assert len(chunks) >= 5
    s, e = chunks[1]
    mid = (s + e) // 2
    data[mid:mid + 16] = bytes(b ^ 0xFF for b in data[mid:mid + 16])   # 16 flipped bytes
    p.write_bytes(bytes(data))
    rd = open_record(p)
    assert rd.truncated and "damaged chunk" in rd.warning
    n = rd.message_count("/sensors")
    assert 0.6 * n_all < n < n_all   # one chunk lost, every later one read
    t = rd.table("/sensors")["t_s"].to_numpy()
    assert t.max() == pytest.approx(5.99, abs=0.02)
    fixed = open_record(recover(p, tmp_path / "fixed.mcap"))
    assert not fixed.truncated and fixed.message_count("/sensors") == n


# -- typed [checks], bounds, package data -----------------------------------------------------
def test_checks_are_typed_one_default_in_the_file(tmp_path):
    from pncli.errors import ConfigError
    from pncli.experiments.base import experiments_dir, load_experiment_file
    from pncli.experiments.registry import EXPERIMENTS, get_experiment
    for name in EXPERIMENTS:
        cls = get_experiment(name)
        for f in dataclasses.fields(cls.Checks):   # the value lives in the file only
            assert f.default is dataclasses.MISSING, (name, f.name)
        ef = load_experiment_file(experiments_dir() / f"{name}.toml", cls.Params, {}, cls.Checks)
        assert isinstance(ef.checks, cls.Checks)   # typed: attributes, a typo in the code is an error too
        assert set(dataclasses.asdict(ef.checks)) == {f.name for f in dataclasses.fields(cls.Checks)}
    cls = get_experiment("step-response")
    text = (experiments_dir() / "step-response.toml").read_text()
    (tmp_path / "typo.toml").write_text(text.replace("rms_dev_pct = 5.0", "rms_dev_pc = 5.0"))
    with pytest.raises(ConfigError, match="unknown key 'checks.rms_dev_pc'"):
        load_experiment_file(tmp_path / "typo.toml", cls.Params, {}, cls.Checks)
    (tmp_path / "neg.toml").write_text(text.replace("rms_dev_pct = 5.0", "rms_dev_pct = -5.0"))
    with pytest.raises(ConfigError, match="must be > 0"):
        load_experiment_file(tmp_path / "neg.toml", cls.Params, {}, cls.Checks)
    src = (ROOT / "pncli" / "app" / "report.py").read_text()
    assert "coherence_threshold" not in src


def _schemas():
    from pncli.control.params import ControllerParams
    from pncli.experiments.registry import EXPERIMENTS, get_experiment
    from pncli.plant.params import RigParams
    out = [RigParams, ControllerParams]
    for n in EXPERIMENTS:
        out += [get_experiment(n).Params, get_experiment(n).Checks]
    return out


def test_every_number_of_every_schema_has_a_physical_bound():
    import typing
    from pncli.config.schema import Param, UNIT_MAX, magnitude_bound
    seen, todo = 0, list(_schemas())
    while todo:
        cls = todo.pop()
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            if dataclasses.is_dataclass(tp):
                todo.append(tp)
                continue
            args = typing.get_args(tp)
            if tp in (float, int) or (args and args[0] in (float, int)):
                meta = f.metadata.get("param", Param())
                assert meta.max is not None or meta.unit in UNIT_MAX or meta.unit == "", (cls.__name__, f.name, meta.unit)
                assert magnitude_bound(meta) <= 1e14
                seen += 1
    assert seen > 60


def test_experiment_files_are_package_data_one_copy():
    from pncli.experiments.base import experiments_dir
    import pncli
    d = experiments_dir()
    assert d.resolve().is_relative_to(Path(pncli.__file__).resolve().parent)
    # the clone's top-level folder is a link to the package's copy: one set of files
    assert (ROOT / "experiments").is_symlink()
    assert (ROOT / "experiments").resolve() == (ROOT / "pncli" / "data" / "experiments").resolve()
    assert {p.name for p in d.glob("*.toml")} >= {"step-response.toml", "identify.toml", "sweep-kd.toml"}
    text = (ROOT / "pyproject.toml").read_text()
    assert '"data/**/*.toml"' in text


@pytest.mark.parametrize("blocks", [False, True])
def test_diverging_run_aborts_exit_3_with_reason(tmp_path, capsys, monkeypatch, blocks):
    """A NaN in the simulator's state mid-run: a safety abort with a reason, not a LinAlgError;
    tick by tick (at tick 200) and in the compiled blocks (the block that starts after tick 100)."""
    from pncli.experiments.session import BLOCK_TICKS
    from pncli.experiments.sim_block import SimBlockRunner
    from pncli.plant.rig import SimulatedRig
    if blocks:
        orig_run = SimBlockRunner.run

        def run(self, *args):
            if self.rig.k >= 100:
                self.rig.x[14] = np.nan
            return orig_run(self, *args)
        monkeypatch.setattr(SimBlockRunner, "run", run)
    else:
        monkeypatch.setattr(SimBlockRunner, "applies", staticmethod(lambda *a: False))
        orig = SimulatedRig.step

        def step(self, duties):
            if self.k == 200:
                self.x[14] = np.nan
            return orig(self, duties)
        monkeypatch.setattr(SimulatedRig, "step", step)
    monkeypatch.chdir(tmp_path)
    code, out, err = _run_main(["run", "step-response", "--axis", "z", "--json", "--out", "d"], capsys)
    assert code == 3, err
    assert err.count("error:") == 1 and "diverged" in err and "Traceback" not in err
    s = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert s["status"] == "aborted" and f"diverged at t = {(1 + BLOCK_TICKS) * 0.01 if blocks else 2.0:.2f}" in s["reason"]
    from pncli.recorder import open_record
    rd = open_record(tmp_path / "d" / "record.mcap")
    assert not rd.truncated and rd.status == "aborted"


@pytest.mark.parametrize("stage", ["analyse", "figures"])
def test_ctrl_c_after_the_run_finalises_record_and_summary_exit_130(tmp_path, capsys, monkeypatch, stage):
    """A Ctrl-C while the run is analysed or drawn (after the session): exit 130, one error
    line, the record whole and summary.json saying what was cut (it was a traceback-less
    'error: aborted' with no summary)."""
    from pncli.experiments.step_response import StepResponse
    from pncli.recorder import open_record

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(StepResponse, stage, interrupted)
    monkeypatch.chdir(tmp_path)
    code, out, err = _run_main(["run", "step-response", "--axis", "z", "--json", "--out", "d"], capsys)
    assert code == 130, err
    assert err.count("error:") == 1 and "interrupted" in err and "Traceback" not in err
    s = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["exit_code"] == 130
    assert ("during the analysis" if stage == "analyse" else "while drawing the figures") in s["reason"]
    rd = open_record(tmp_path / "d" / "record.mcap")
    assert not rd.truncated and rd.message_count("/sensors") > 100
    assert rd.status == ("interrupted" if stage == "analyse" else "completed")
