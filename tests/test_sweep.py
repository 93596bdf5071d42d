"""pncli sweep: grids, a small sweep on a Dask cluster through --scheduler, resume, bad input."""

import json
import time

import pandas as pd
import pytest

from pncli.app.cli import main
from pncli.app.sweep.grid import parse_values, resolve_name
from pncli.errors import PncliError


def run_cli(args, capsys):
    with pytest.raises(SystemExit) as e:
        main(args)
    out, err = capsys.readouterr()
    return e.value.code, out, err


def test_grid_values():
    assert parse_values("1,2,5", "k") == [1.0, 2.0, 5.0]
    assert parse_values("1:8:1", "k") == [float(i) for i in range(1, 9)]
    assert parse_values("0:1:0.25", "k") == [0.0, 0.25, 0.5, 0.75, 1.0]
    for bad in ("1:8", "8:1:1", "1:8:0", "a:b:c"):
        with pytest.raises(PncliError, match="malformed range"):
            parse_values(bad, "k")


def test_names_resolve_by_prefix_or_dotted():
    from pncli.experiments.compliance_display import ComplianceParams
    assert resolve_name("kd", ComplianceParams) == "kd_N_per_mm"
    assert resolve_name("parameters.alpha_deg", ComplianceParams) == "alpha_deg"
    with pytest.raises(PncliError, match="not a parameter"):
        resolve_name("stiffness_N", ComplianceParams)


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import LocalCluster
    c = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None)
    yield c
    c.close()


def test_small_sweep_on_a_cluster_through_scheduler_and_resume(cluster, tmp_path, capsys):
    out = tmp_path / "sw"
    args = ["sweep", "open-loop", "--grid", "duration_s=0.5,1.0", "--scheduler", cluster.scheduler_address,
            "--out", str(out), "--json"]
    code, stdout, err = run_cli(args, capsys)
    assert code == 0
    rows = json.loads(stdout)
    assert [r["duration_s"] for r in rows] == [0.5, 1.0]
    assert all(r["status"] == "completed" for r in rows)
    t = pd.read_parquet(out / "sweep.parquet")
    assert len(t) == 2 and "rod_max_m" in t.columns and t["record"].str.endswith("record.mcap").all()
    assert (out / "duration_s=0.5" / "record.mcap").is_file()
    # started again: the points already done are skipped, the table is the same
    code, stdout, err = run_cli(args, capsys)
    assert code == 0 and json.loads(stdout) == rows
    assert json.loads((out / "sweep.json").read_text())["skipped"] == 2


def test_bad_point_is_refused_before_the_cluster(tmp_path, capsys):
    """Every point is checked against the experiment's schema before a cluster or a folder
    exists (issue 14): one error line naming the point, exit 2, nothing created."""
    out = tmp_path / "sw"
    code, stdout, err = run_cli(["sweep", "open-loop", "--grid", "duration_s=0.5,-1", "--out", str(out),
                                 "--json"], capsys)
    assert code == 2 and err.count("\n") == 1
    assert "sweep point duration_s=-1" in err and "must be > 0" in err
    assert not out.exists()


def test_sweep_exit_code_is_its_worst_point():
    import pandas as pd
    from pncli.app.cli_common import sweep_exit_code
    t = pd.DataFrame({"status": ["completed", "completed"], "checks_passed": [2, 2], "checks_total": [2, 2]})
    assert sweep_exit_code(t) == 0
    t.loc[1, "checks_passed"] = 1
    assert sweep_exit_code(t) == 1
    t.loc[0, "status"] = "failed"
    assert sweep_exit_code(t) == 3
    t.loc[1, "status"] = "interrupted"
    assert sweep_exit_code(t) == 130


@pytest.mark.parametrize("args,needle", [
    (["sweep", "open-loop", "--grid", "nope=1,2"], "not a parameter"),
    (["sweep", "open-loop", "--grid", "duration_s=1:0:1"], "malformed range"),
    (["sweep", "nothing", "--grid", "a=1"], "unknown experiment"),
])
def test_bad_sweep_input(tmp_path, capsys, args, needle):
    code, out, err = run_cli(args + ["--out", str(tmp_path / "x")], capsys)
    assert code == 2 and needle in err and err.count("\n") == 1


def test_unreachable_scheduler_fails_fast(tmp_path, capsys):
    t0 = time.time()
    code, out, err = run_cli(["sweep", "open-loop", "--grid", "duration_s=0.5", "--scheduler",
                              "tcp://127.0.0.1:9", "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and "cannot reach the Dask scheduler" in err
    assert time.time() - t0 < 15


def _wait_for_interrupt(seconds):
    """A pool task: sleeps until interrupted; says how it ended."""
    import time as _time
    try:
        _time.sleep(seconds)
        return "slept"
    except KeyboardInterrupt:
        return "interrupted"


def test_run_pool_interrupt_reaches_the_running_task_only():
    """RunPool (pncli run all's workers): an interrupt reaches the task that runs, as a
    KeyboardInterrupt in its process (a run then vents and finalises), not the idle worker,
    and the pool stays usable until it is closed; tasks not started are cancelled."""
    from pncli.app.sweep.pool import RunPool
    with RunPool(workers=2, warm=False) as pool:
        assert pool.submit(_wait_for_interrupt, 0.0).result() == "slept"   # both workers are up
        busy = pool.submit(_wait_for_interrupt, 60.0)
        time.sleep(1.0)
        pool.interrupt()
        assert busy.result(timeout=20) == "interrupted"
        later = pool.submit(_wait_for_interrupt, 0.0)   # no worker died: the pool is not broken
        assert later.result(timeout=20) == "slept"


def test_sweep_points_draw_no_figures_unless_asked(tmp_path):
    from pncli.app.sweep import Grid, run_sweep
    from pncli.app.sweep.pool import RunPool
    with RunPool(workers=1, warm=False) as pool:
        res = run_sweep("open-loop", Grid({"duration_s": [0.3]}), tmp_path / "a", pool=pool)
        assert (res.table["status"] == "completed").all()
        assert not list((tmp_path / "a").glob("*/*.png")) and (tmp_path / "a" / "sweep.parquet").is_file()
        run_sweep("open-loop", Grid({"duration_s": [0.3]}), tmp_path / "b", pool=pool, figures=True)
        assert list((tmp_path / "b").glob("*/open_loop.png"))
