"""The README's promise for every command: bad input ends with one ``error:`` line on
stderr, exit code 2, no traceback and nothing left behind (issue 14, classes A-J).

Every case runs ``pncli.app.cli.main`` in-process (fast: no interpreter start-up, no run).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pncli.app.cli import main

EXP = Path(__file__).resolve().parents[1] / "pncli" / "data" / "experiments"


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def run_main(args, capsys):
    """Run ``pncli ARGS``; return (exit code, stdout, stderr)."""
    capsys.readouterr()
    try:
        main([str(a) for a in args])
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def area(tmp_path, monkeypatch):
    """A working folder with a few bad input files; the cwd of the command."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00\x81 not text")
    (tmp_path / "a_dir").mkdir()
    step = (EXP / "step-response.toml").read_text()
    (tmp_path / "hold1e9.toml").write_text(step.replace("hold_s = 3.0", "hold_s = 1e9"))
    (tmp_path / "checktypo.toml").write_text(step.replace("rms_dev_pct = 5.0", "rms_dev_pc = 1.0"))
    from pncli.plant.params import default_rig_path
    rig = default_rig_path().read_text()
    import re
    (tmp_path / "bore.toml").write_text(re.sub(r"(?m)^bore_m = [^\n]*", "bore_m = 1e300", rig, count=1))
    (tmp_path / "stroke.toml").write_text(re.sub(r"(?m)^stroke_m = [^\n]*", "stroke_m = 1e300", rig, count=1))
    return tmp_path


@pytest.fixture(scope="module")
def empty_record(tmp_path_factory):
    """A record of a step-response run that aborted before its first tick."""
    from pncli.recorder import Recorder
    d = tmp_path_factory.mktemp("empty") / "run"
    d.mkdir()
    rec = Recorder(d / "record.mcap", {"run": {"experiment": "step-response", "backend": "sim"}})
    rec.finish(status="aborted", reason="link lost before the first sample")
    return d


BAD = [
    # B: a negative seed
    ["run", "step-response", "--seed", "-1"],
    ["identify", "--seed", "-1"],
    ["emulate", "--seed", "-1"],
    ["run", "all", "--seed", "-1"],
    ["sweep", "step-response", "--grid", "hold_s=3", "--seed", "-1"],
    # A: unwritable outputs
    ["run", "step-response", "--out", "/dev/null/run"],
    ["run", "step-response", "--out", "a_file"],
    ["run", "all", "--out", "/dev/null/run"],
    ["sweep", "step-response", "--grid", "hold_s=3", "--out", "/dev/null/sw"],
    ["sweep", "step-response", "--grid", "hold_s=3", "--out", "a_file"],
    ["identify", "--save", "/dev/null/cal.toml"],
    ["identify", "--save", "a_dir"],
    ["emulate", "--fault-log", "/dev/null/f.jsonl"],
    ["emulate", "--stats", "/dev/null/s.json"],
    ["emulate", "--stats", "a_dir"],
    ["calibrate-sensors", "--port", "/dev/nonexistent", "--out", "/dev/null/s.toml"],
    # C: --calibration read before anything exists, also where it is not used
    ["run", "open-loop", "--calibration", "missing.toml"],
    ["run", "open-loop", "--calibration", "binary.toml"],
    ["run", "step-response", "--calibration", "a_dir"],
    # D: a port that cannot be opened; an experiment that cannot run on a rig
    ["run", "step-response", "--backend", "serial", "--port", "/dev/nonexistent-tty"],
    ["run", "step-response", "--backend", "serial"],
    ["run", "step-response", "--backend", "serial", "--port", "socket://127.0.0.1:9"],
    ["identify", "--backend", "serial", "--port", "socket://127.0.0.1:9"],
    ["run", "compliance-frequency", "--backend", "serial", "--port", "/dev/nonexistent-tty"],
    # E: run all validates first
    ["run", "all", "--backend", "hardware"],
    ["run", "all", "--config", "missing.toml"],
    ["run", "all", "--rig", "missing.toml"],
    # F: sweep validates every point before a cluster
    ["sweep", "compliance-display", "--grid", "kd=abc"],
    ["sweep", "compliance-display", "--grid", "kd=-1,0"],
    ["sweep", "compliance-display", "--grid", "nosuchparam=1,2"],
    ["sweep", "compliance-display", "--grid", "kd=1", "--config", "missing.toml"],
    ["sweep", "compliance-display", "--grid", "kd=1", "--scheduler", "not a url"],
    ["sweep", "compliance-display", "--grid", "kd=1", "--workers", "-1"],
    # I: timeouts
    ["calibrate-sensors", "--port", "/dev/nonexistent", "--out", "s.toml", "--timeout", "nan"],
    ["calibrate-sensors", "--port", "/dev/nonexistent", "--out", "s.toml", "--timeout", "-1"],
    # J: physically absurd values
    ["run", "step-response", "--config", "hold1e9.toml"],
    ["run", "step-response", "--rig", "bore.toml"],
    ["geometry", "--rig", "stroke.toml"],
    # [checks] typed
    ["run", "step-response", "--config", "checktypo.toml"],
    # the rest
    ["run", "step-response", "--axis", "w"],
    ["run", "nosuch"],
    ["geometry", "--rig", "missing.toml"],
    ["plot", "missing.mcap"],
    ["plot", "a_file"],
    ["compare", "a_file", "a_file"],
    ["export", "missing.mcap"],
    ["logs", "recover", "a_file"],
    ["replay", "missing.mcap", "--save", "x.rrd"],
]


@pytest.mark.parametrize("args", BAD, ids=[" ".join(a) for a in BAD])
def test_bad_input_one_line_exit_2_nothing_left(args, area, capsys):
    before = _tree(area)
    code, out, err = run_main(args, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, (code, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err + out
    assert _tree(area) == before, "something was left behind"


def test_empty_record_plot_and_compare(empty_record, tmp_path, capsys, monkeypatch):
    """G: a run that aborted before its first tick: one line, no IndexError."""
    monkeypatch.chdir(tmp_path)
    for args in (["plot", empty_record], ["compare", empty_record, empty_record, "--out", "cmp"]):
        code, out, err = run_main(args, capsys)
        assert code == 2 and err.startswith("error: ") and len(err.splitlines()) == 1, err
        assert "no samples" in err
    assert not (tmp_path / "cmp").exists()


def test_bad_output_of_record_commands(empty_record, tmp_path, capsys, monkeypatch):
    """A, H: unusable output targets of plot, compare, export, recover, replay."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "f").write_text("x")
    cases = [["plot", empty_record, "--out", "/dev/null/x"], ["plot", empty_record, "--out", "f"],
             ["compare", empty_record, empty_record, "--out", "/dev/null/x"],
             ["export", empty_record, "--out", "/dev/null/x"], ["export", empty_record, "--out", "f"],
             ["logs", "recover", empty_record, "--out", "/dev/null/x.mcap"],
             ["replay", empty_record, "--save", "/dev/null/x.rrd"], ["replay", empty_record, "--save", "x.txt"],
             ["replay", empty_record, "--connect", "not a url"]]
    before = _tree(empty_record.parent)
    for args in cases:
        code, out, err = run_main(args, capsys)
        lines = err.splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (args, err)
        assert "WARN" not in err
    assert _tree(empty_record.parent) == before


def test_out_holding_a_run_is_refused_unless_force(tmp_path):
    from pncli.errors import PncliError
    from pncli.validate import check_output_dir, claim_run_dir
    d = tmp_path / "run"
    lk = claim_run_dir(d)
    (d / "record.mcap").write_bytes(b"x")
    # a live lock refuses even with --force
    with pytest.raises(PncliError, match="in use by a live run"):
        check_output_dir(d, force=True)
    with pytest.raises(PncliError, match="in use by a live run"):
        claim_run_dir(d, force=True)
    lk.release()
    assert not (d / ".pncli.lock").exists()
    with pytest.raises(PncliError, match="already holds a run"):
        check_output_dir(d)
    with pytest.raises(PncliError, match="already holds a run"):
        claim_run_dir(d)
    assert check_output_dir(d, force=True) == d
    lk = claim_run_dir(d, force=True)
    assert not (d / "record.mcap").exists()  # the previous run is replaced
    lk.release()


def test_new_run_dirs_are_unique_in_the_same_second(tmp_path):
    from pncli.validate import claim_new_dir
    locks = [claim_new_dir(tmp_path, "sweep-x") for _ in range(3)]
    names = {lk.folder.name for lk in locks}
    assert len(names) == 3
    for lk in locks:
        lk.release()


def test_refused_claim_removes_only_its_own_folder(tmp_path):
    from pncli.errors import PncliError
    from pncli.validate import claim_run_dir
    d = tmp_path / "new" / "run"
    first = claim_run_dir(d)
    with pytest.raises(PncliError):
        claim_run_dir(d)
    assert d.is_dir()  # the first run's folder stays
    first.abandon()
    assert not d.exists()


def test_readonly_and_unwritable_outputs(tmp_path):
    from pncli.errors import PncliError
    from pncli.validate import check_output_dir, check_output_file
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    try:
        if os.access(d, os.W_OK):
            pytest.skip("running as root: permissions do not apply")
        with pytest.raises(PncliError, match="no permission"):
            check_output_dir(d / "run")
        with pytest.raises(PncliError, match="no permission"):
            check_output_file(d / "x.toml", "--save")
    finally:
        d.chmod(0o755)


def test_atomic_summary_leaves_no_partial_file(tmp_path, monkeypatch):
    from pncli.validate import atomic_write_text
    p = tmp_path / "summary.json"
    atomic_write_text(p, "old")

    def full(fd, *a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError):
        atomic_write_text(p, "new")
    assert p.read_text() == "old"
    assert [x.name for x in tmp_path.iterdir()] == ["summary.json"]


def test_scheduler_url_check():
    from pncli.errors import PncliError
    from pncli.validate import check_scheduler_url
    assert check_scheduler_url("tcp://127.0.0.1:8786")
    for bad in ("not a url", "tcp://host", "http://h:1", "tcp://:80"):
        with pytest.raises(PncliError):
            check_scheduler_url(bad)


def test_exit_codes_of_summaries():
    from pncli.app.cli_common import exit_code_of, worst_exit_code
    ok = {"status": "completed", "checks": [{"passed": True}]}
    failed = {"status": "completed", "checks": [{"passed": True}, {"passed": False}]}
    assert exit_code_of(ok) == 0 and exit_code_of(failed) == 1
    assert exit_code_of({"status": "aborted"}) == 3
    assert exit_code_of({"status": "interrupted"}) == 130
    assert worst_exit_code([0, 1, 3]) == 3 and worst_exit_code([0, 1]) == 1 and worst_exit_code([]) == 0
    assert worst_exit_code([3, 130]) == 130


def test_help_documents_exit_codes(capsys):
    code, out, err = run_main(["--help"], capsys)
    assert code == 0
    for line in ("0    completed, every check passed", "1    completed, a check failed",
                 "2    bad input", "3    stopped for safety", "130  interrupted"):
        assert line in out
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert "## Exit codes" in readme


def test_no_swallowed_import_error():
    import inspect
    import pncli.app.cli as c
    src = inspect.getsource(c)
    assert "except ImportError" not in src
    names = {cmd for cmd in c.cli.commands}
    assert {"identify", "logs", "replay", "export", "emulate", "calibrate-sensors"} <= names
    assert "force-estimation" in c.run.commands


def test_port_that_does_not_answer(area, capsys):
    """D: a device that accepts the connection and never answers HELLO: one line, exit 2,
    no run folder (the connection is made before the folder exists)."""
    import socket
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    try:
        port = srv.getsockname()[1]
        before = _tree(area)
        code, out, err = run_main(["run", "step-response", "--backend", "serial", "--port",
                                   f"socket://127.0.0.1:{port}", "--out", "run"], capsys)
        assert code == 2 and err.startswith("error: ") and len(err.splitlines()) == 1, err
        assert "no answer" in err
        assert _tree(area) == before
    finally:
        srv.close()
