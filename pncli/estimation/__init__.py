"""Force on a link without a force sensor (paper §3.3, §4.2, Fig. 9).

- :mod:`pncli.estimation.frf`: multisine design, H1 estimate and coherence from whole periods;
- :mod:`pncli.estimation.impedance`: Eq. 4 from the controller, Eq. 17, the Eq. 17 fit;
- :mod:`pncli.estimation.link_force`: the discrete Eq. 3 estimator ``F_e = I_mp (sL_d - sL)``;
- :mod:`pncli.estimation.calibration`: the calibration file of ``pncli identify --save``;
- :mod:`pncli.app.cli_estimation`: the ``identify`` and ``force-estimation`` commands.
"""

from pncli.estimation.calibration import Calibration, geometry_fingerprint, load_calibration, save_calibration
from pncli.estimation.frf import FRF, Multisine, design_multisine, h1_periodic
from pncli.estimation.impedance import (PAPER_K_I, PAPER_T2_S, Eq17Fit, eq4_analytic, eq4_impedance,
                                        eq17_impedance, fit_eq17, model_eq17)
from pncli.estimation.link_force import LinkForceEstimator, estimate_link_forces, link_velocity_error

__all__ = ["Calibration", "geometry_fingerprint", "load_calibration", "save_calibration", "FRF", "Multisine",
           "design_multisine", "h1_periodic", "PAPER_K_I", "PAPER_T2_S", "Eq17Fit", "eq4_analytic",
           "eq4_impedance", "eq17_impedance", "fit_eq17", "model_eq17", "LinkForceEstimator",
           "estimate_link_forces", "link_velocity_error"]
