"""Click commands: ``pncli identify`` (Fig. 9a) and ``pncli run force-estimation`` (Fig. 9b).

Register them in ``pncli/app/cli.py``::

    from pncli.app.cli_estimation import identify, run_force_estimation
    cli.add_command(identify)
    run.add_command(run_force_estimation)

The run options, the progress display and the report are the shared ones of
:mod:`pncli.app.cli_common`, so these are the same run contract as every ``pncli run``.
"""

from __future__ import annotations

from pathlib import Path

import click

from pncli.app.cli_common import common_run_options, execute_run, report_run
from pncli.errors import PncliError
from pncli.validate import check_output_file

__all__ = ["identify", "run_force_estimation", "save_from_summary"]

_LINKS = ("a", "b", "c", "d", "e", "f")


def _check_link(link):
    if link is not None and link not in _LINKS:
        raise PncliError(f"unknown link {link!r}; allowed: {', '.join(_LINKS)}")


def _execute(cls, as_json: bool, overrides: dict, **kw) -> dict:
    return execute_run(cls.name, as_json, overrides, **kw)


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
    return check_output_file(p, "--save")   # writable: refused now, not after the whole run


def save_from_summary(summary: dict, path: Path, coherence_min: float) -> Path:
    """Write the calibration of a completed identify run (its ``K_i_cal``, ``T2_cal``).

    Refuses (:class:`PncliError`, nothing written) when the run did not complete or
    the coherence over the calibration band is not above ``coherence_min``.
    """
    from pncli.estimation.calibration import Calibration, save_calibration  # slow (numba): on use, so `pncli --help` is fast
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
                      rig_fingerprint=fp.get("rig", ""), record=str(summary.get("record", "")))
    return save_calibration(path, cal)


@click.command("identify", short_help="Fig. 9(a): identify the link impedance I_mp; --save a calibration.")
@click.option("--link", default=None, help="Excited link: a, b, c, d, e or f (default: the experiment file's).")
@click.option("--fmin-hz", type=float, default=None, help="Lowest excited frequency, Hz (default 0.2).")
@click.option("--fmax-hz", type=float, default=None, help="Highest excited frequency, Hz (default 10).")
@click.option("--save", type=click.Path(), default=None,
              help="Write the identified Eq. 17 as a calibration TOML here (used by --calibration).")
@common_run_options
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
    from pncli.experiments.identify import Identify  # slow (numba): on use, so `pncli --help` is fast
    _check_link(link)
    path = _check_save_path(save)
    overrides = {k: v for k, v in (("link", link), ("fmin_hz", fmin_hz), ("fmax_hz", fmax_hz)) if v is not None}
    summary = _execute(Identify, as_json, overrides, **kw)
    if path is not None and summary.get("status") == "completed":
        from pncli.experiments.base import experiments_dir, load_experiment_file  # slow (numba): on use, so `pncli --help` is fast
        cfg = Path(kw["config"]) if kw.get("config") else experiments_dir() / "identify.toml"
        thr = float(load_experiment_file(cfg, Identify.Params, overrides, Identify.Checks).checks.coherence_min)
        summary["calibration"] = str(save_from_summary(summary, path, thr))
        if not as_json:
            click.echo(f"calibration: {summary['calibration']}")
    report_run(summary, as_json)


@click.command("force-estimation", short_help="Fig. 9(b): force on a link by Eq. 3 against the sensor.")
@click.option("--link", default=None, help="Loaded link: a..f (default: the experiment file's).")
@common_run_options
def run_force_estimation(link, as_json, **kw):
    """Fig. 9(b): force on a link by Eq. 3 against the force sensor (push-release, 1 Hz sine)."""
    from pncli.experiments.force_estimation import ForceEstimation  # slow (numba): on use, so `pncli --help` is fast
    _check_link(link)
    overrides = {"link": link} if link is not None else {}
    report_run(_execute(ForceEstimation, as_json, overrides, **kw), as_json)
