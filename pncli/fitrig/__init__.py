"""``pncli fit-rig``: estimate a rig's physical parameters from its own records.

The simulator is driven by what each record says the valves were commanded
(:mod:`pncli.fitrig.records`, :mod:`pncli.fitrig.simulate`) and its parameters are
moved, bounded and log-scaled, by :func:`scipy.optimize.least_squares` until the
simulated rods and pressures match the recorded ones (:mod:`pncli.fitrig.fit`); the
simulations of one Jacobian run on a Dask cluster.  :mod:`pncli.fitrig.target` aims
the same estimator at the paper's reported numbers.  Method: docs/fit-rig.md.
"""

from pncli.fitrig.params import PARAMETERS, parse_names

__all__ = ["PARAMETERS", "parse_names"]
