"""Name -> experiment class."""

from __future__ import annotations

from pncli.errors import PncliError
from pncli.experiments.compliance_display import ComplianceDisplay
from pncli.experiments.compliance_frequency import ComplianceFrequency
from pncli.experiments.open_loop import OpenLoop
from pncli.experiments.step_response import StepResponse

__all__ = ["EXPERIMENTS", "get_experiment", "RUN_ALL_ORDER"]

EXPERIMENTS = {c.name: c for c in (OpenLoop, StepResponse, ComplianceDisplay, ComplianceFrequency)}
#: ``pncli run all`` order (identify first once it exists, so later runs use its calibration).
RUN_ALL_ORDER = ("open-loop", "step-response")


def get_experiment(name: str):
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise PncliError(f"unknown experiment {name!r}; allowed: {', '.join(EXPERIMENTS)}") from None
