"""Name -> experiment class."""

from __future__ import annotations

from pncli.errors import PncliError
from pncli.experiments.compliance_display import ComplianceDisplay
from pncli.experiments.compliance_frequency import ComplianceFrequency
from pncli.experiments.force_estimation import ForceEstimation
from pncli.experiments.identify import Identify
from pncli.experiments.open_loop import OpenLoop
from pncli.experiments.step_response import StepResponse

__all__ = ["EXPERIMENTS", "get_experiment", "RUN_ALL_ORDER", "RUN_ALL_SWEEPS"]

EXPERIMENTS = {c.name: c for c in (OpenLoop, Identify, StepResponse, ForceEstimation, ComplianceDisplay,
                                          ComplianceFrequency)}
#: ``pncli run all``: (label, experiment, overrides, uses the calibration).  identify comes
#: first and saves the calibration that the estimating runs then load.
RUN_ALL_ORDER = (
    ("open-loop", "open-loop", {}, False),
    ("identify", "identify", {}, False),
    ("step-response", "step-response", {}, False),
    ("force-estimation", "force-estimation", {}, True),
    ("compliance-display-kd5", "compliance-display", {"kd_N_per_mm": 5.0}, True),
    ("compliance-display-kd2", "compliance-display", {"kd_N_per_mm": 2.0}, True),
    ("compliance-frequency", "compliance-frequency", {}, True),
)
#: sweep plans that ``pncli run all`` runs after the experiments (with the calibration)
RUN_ALL_SWEEPS = ("sweep-kd.toml", "sweep-contact-map.toml")


def get_experiment(name: str):
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise PncliError(f"unknown experiment {name!r}; allowed: {', '.join(EXPERIMENTS)}") from None
