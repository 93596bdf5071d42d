"""Click commands: ``pncli identify`` (Fig. 9a) and ``pncli run force-estimation`` (Fig. 9b).

Register them in ``pncli/cli.py``::

    from pncli.estimation.cli import identify, run_force_estimation
    cli.add_command(identify)
    run.add_command(run_force_estimation)

The module does not import :mod:`pncli.cli` at import time (no import cycle); the run
options are the same as every ``pncli run`` (``_run_options`` mirrors
``pncli.cli._common_run_options``, plus ``--calibration`` where it applies).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from pncli.errors import PncliError

__all__ = ["identify", "run_force_estimation", "save_from_summary"]

_LINKS = ("a", "b", "c", "d", "e", "f")


def _run_options(f):
    opts = [
        click.option("--backend", default="sim", show_default=True, metavar="sim|serial",
                     help="Where to run: the simulated rig or a rig on a serial port."),
        click.option("--port", default=None, help="Serial device path or socket://host:port (serial backend)."),
        click.option("--seed", type=int, default=0, show_default=True, help="Seed of the simulator's sensor noise."),
        click.option("--out", type=click.Path(), default=None, help="Run folder (default: logs/<time>-<experiment>)."),
        click.option("--config", type=click.Path(), default=None,
                     help="Experiment file (default: experiments/<experiment>.toml)."),
        click.option("--rig", type=click.Path(), default=None, help="Rig parameter file."),
        click.option("--controller", type=click.Path(), default=None, help="Controller parameter file."),
        click.option("--sensor-calibration", type=click.Path(), default=None,
                     help="Serial backend: counts -> SI calibration file."),
        click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout (quiet)."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _check_link(link):
    if link is not None and link not in _LINKS:
        raise PncliError(f"unknown link {link!r}; allowed: {', '.join(_LINKS)}")


def _execute(cls, as_json: bool, overrides: dict, calibration=None, **kw) -> dict:
    from pncli.experiments.runner import RunOptions, run_experiment
    opts = RunOptions(experiment=cls.name, config=kw.get("config"), overrides=overrides,
                      backend=kw.get("backend", "sim"), port=kw.get("port"), seed=kw.get("seed", 0),
                      out=kw.get("out"), rig=kw.get("rig"), controller=kw.get("controller"),
                      calibration=calibration, sensor_calibration=kw.get("sensor_calibration"),
                      progress=not as_json)
    try:
        from pncli.cli import _progress_factory
        progress = _progress_factory(f"{cls.name:>18s}")
    except ImportError:  # pragma: no cover
        progress = None
    return run_experiment(cls, opts, progress)


def _emit(summary: dict, as_json: bool) -> None:
    try:
        from pncli.cli import _report
    except ImportError:  # pragma: no cover
        _report = None
    if _report is not None:
        _report(summary, as_json)
        return
    click.echo(json.dumps(summary, indent=2))  # pragma: no cover
    if summary.get("status") != "completed":  # pragma: no cover
        sys.exit(2)


def _check_save_path(save) -> Path | None:
    """Refuse an unusable ``--save`` target before anything runs."""
    if save is None:
        return None
    p = Path(save)
    if p.is_dir():
        raise PncliError(f"--save {p}: is a directory; give a file path (e.g. {p / 'calibration.toml'})")
    if not p.parent.is_dir():
        raise PncliError(f"--save {p}: folder {p.parent} does not exist")
    if p.suffix != ".toml":
        raise PncliError(f"--save {p}: the calibration file must end in .toml")
    return p


def save_from_summary(summary: dict, path: Path, coherence_min: float) -> Path:
    """Write the calibration of a completed identify run (its ``K_i_cal``, ``T2_cal``).

    Refuses (:class:`PncliError`, nothing written) when the run did not complete or
    the coherence over the calibration band is not above ``coherence_min``.
    """
    from pncli.estimation.calibration import Calibration, save_calibration
    if summary.get("status") != "completed":
        raise PncliError(f"identify did not complete ({summary.get('reason', '')}); calibration not saved")
    m = summary["metrics"]
    if not m.get("cal_coherence_min", 0.0) > coherence_min:
        raise PncliError(f"coherence {m.get('cal_coherence_min', 0.0):.3f} over the calibration band is not above "
                         f"{coherence_min:g}: calibration not saved (record {summary.get('record')})")
    fp = summary.get("fingerprints", {})
    cal = Calibration(K_i=m["K_i_cal"], T2_s=m["T2_cal"], T1_s=m["T1"], link=m["link"],
                      fmin_hz=m["cal_fmin_hz"], fmax_hz=m["cal_fmax_hz"], fit_rms_db=m["cal_fit_rms_db"],
                      fit_rms_deg=m["cal_fit_rms_deg"], coherence_min=m["cal_coherence_min"],
                      geometry_fingerprint=fp.get("geometry", ""), controller_fingerprint=fp.get("controller", ""),
                      record=str(summary.get("record", "")))
    return save_calibration(path, cal)


@click.command("identify")
@click.option("--link", default=None, help="Excited link: a, b, c, d, e or f (default: the experiment file's).")
@click.option("--fmin-hz", type=float, default=None, help="Lowest excited frequency, Hz (default 0.2).")
@click.option("--fmax-hz", type=float, default=None, help="Highest excited frequency, Hz (default 10).")
@click.option("--save", type=click.Path(), default=None,
              help="Write the identified Eq. 17 as a calibration TOML here (used by --calibration).")
@_run_options
def identify(link, fmin_hz, fmax_hz, save, as_json, **kw):
    """Fig. 9(a): identify the link impedance I_mp of Eq. 3 (multisine, H1, Eq. 17 fit).

    The servo holds home while one link is pushed along its axis by a multisine force
    (experiments/identify.toml: 0.2-10 Hz, 1.5 N rms, 4 analysed periods of 10 s).  The
    admittance (sL_d - sL)/F_e is estimated by H1 with its coherence from the force
    sensor, the rods and the controller's sL_d; Eq. 17 is fitted to its inverse and
    compared with Eq. 4 of the controller and with the paper's Eq. 17.  --save writes
    the Eq. 17 fitted over the calibration band (fmin .. cal_fmax_hz) for later runs'
    --calibration.
    """
    from pncli.experiments.identify import Identify
    _check_link(link)
    path = _check_save_path(save)
    overrides = {k: v for k, v in (("link", link), ("fmin_hz", fmin_hz), ("fmax_hz", fmax_hz)) if v is not None}
    summary = _execute(Identify, as_json, overrides, **kw)
    if path is not None and summary.get("status") == "completed":
        from pncli.experiments.base import experiments_dir, load_experiment_file
        cfg = Path(kw["config"]) if kw.get("config") else experiments_dir() / "identify.toml"
        thr = float(load_experiment_file(cfg, Identify.Params, overrides).checks.get("coherence_min", 0.9))
        summary["calibration"] = str(save_from_summary(summary, path, thr))
        if not as_json:
            click.echo(f"calibration: {summary['calibration']}")
    _emit(summary, as_json)


@click.command("force-estimation")
@click.option("--link", default=None, help="Loaded link: a..f (default: the experiment file's).")
@click.option("--calibration", type=click.Path(), default=None,
              help="Calibration from `pncli identify --save` (default: Eq. 17 fitted to Eq. 4 of the controller).")
@_run_options
def run_force_estimation(link, calibration, as_json, **kw):
    """Fig. 9(b): force on a link by Eq. 3 against the force sensor (push-release, 1 Hz sine)."""
    from pncli.experiments.force_estimation import ForceEstimation
    _check_link(link)
    overrides = {"link": link} if link is not None else {}
    _emit(_execute(ForceEstimation, as_json, overrides, calibration=calibration, **kw), as_json)


def _standalone(argv=None) -> None:  # pragma: no cover - until pncli/cli.py registers the commands
    """``python -m pncli.estimation.cli identify|force-estimation ...`` with one-line errors."""
    group = click.Group("pncli-estimation", commands={"identify": identify, "force-estimation": run_force_estimation})
    try:
        group.main(args=argv, prog_name="python -m pncli.estimation.cli", standalone_mode=False)
    except click.ClickException as e:
        click.echo(f"error: {e.format_message()}", err=True)
        sys.exit(2)
    except PncliError as e:
        click.echo(f"error: {e}", err=True)
        sys.exit(e.exit_code)


if __name__ == "__main__":  # pragma: no cover
    _standalone()
