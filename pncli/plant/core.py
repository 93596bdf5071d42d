"""The simulated plant's compiled entry points: one PWM period, and the outputs at a state.

Two numba functions are the plant's interface to compiled code, callable from Python
(:class:`pncli.plant.rig.SimulatedRig` calls them) and from other ``@njit`` functions
(a compiled closed-loop tick):

- :func:`step_period` advances the state ``x`` (in place) over one PWM period (10 ms):
  duty clipping, the valve schedule (:mod:`pncli.plant.schedule`), Dormand-Prince 5(4)
  over the period's valve segments (:mod:`pncli.plant.integrator`), the mean port flows.
  Its inputs besides ``x`` are the valve-schedule memory (``coil_prev``, ``valve_now``
  and the edge queues ``ev_t``, ``ev_s``, ``ev_n``), segment scratch (``seg_t`` (32,),
  ``seg_v`` (31, 6) int), the finger push and link forces at the period's ends, the
  parameter vector (:func:`pack_params`), the geometry arrays, the finger line and
  ``ATOL``; see :meth:`SimulatedRig.step <pncli.plant.rig.SimulatedRig.step>` for the
  allocation of each.
- :func:`aux_outputs` returns what the sensors and the ground truth need at a state:
  rod displacements and velocities, gauge pressures, the finger's pad force and the
  contact point.  It does not evaluate the right-hand side.

The rooms behind them: the layouts of ``x`` and of the parameter vector
(:mod:`pncli.plant.layout`), the ISO 6358 flow law (:mod:`pncli.pneumatics`), the
chambers and valves (:mod:`pncli.plant.chamber`), friction and end stops
(:mod:`pncli.plant.friction`), the platform (:mod:`pncli.plant.platform`), the
right-hand side that joins them (:mod:`pncli.plant.rhs`), the valve schedule and the
integrator.  Accuracy against a tight-tolerance reference and speed:
docs/simulator-performance.md.
"""

import numpy as np
from numba import njit

from pncli.kinematics._kernels import rot_rpy
from pncli.plant.integrator import ATOL, RTOL, dp54_period
from pncli.plant.layout import NP, NX, STATE_SCALE, P, X, pack_params
from pncli.plant.platform import pad_force
from pncli.plant.rhs import make_workspace, rhs
from pncli.plant.schedule import schedule_period
from pncli.pneumatics import R_GAS, iso6358_flow

# the entry points, and the pieces the harnesses (reference integrator, benchmarks) use; R_GAS and
# iso6358_flow live in pncli.pneumatics (re-exported for code written against the former core.py)
__all__ = ["step_period", "aux_outputs", "NX", "NP", "X", "P", "STATE_SCALE", "RTOL", "ATOL", "pack_params",
           "rhs", "make_workspace", "schedule_period", "dp54_period", "R_GAS", "iso6358_flow"]


@njit(cache=True)
def step_period(x, duties, T, t_on, t_off, res, coil_prev, valve_now, ev_t, ev_s, ev_n, seg_t, seg_v,
                fp0, fp1, fl0, fl1, prm, base, plat, L0, fing, max_step, atol, open_time, d_out,
                flows_in, flows_out, stats):
    """One PWM period in one call: :func:`~pncli.plant.schedule.schedule_period`, then
    :func:`~pncli.plant.integrator.dp54_period`.

    ``duties`` (6,) are clipped to [0, 1] into ``d_out``; ``flows_in`` / ``flows_out``
    receive the mean supply and exhaust mass flows over the period (kg/s); ``atol`` (NX,)
    is the absolute tolerance (``ATOL``); ``stats`` (3,) int accumulates accepted steps,
    rejected steps and right-hand-side evaluations.  The other arguments are those of the
    two functions.  Returns the number of accepted steps.
    """
    for i in range(6):
        d = duties[i]
        if d < 0.0:
            d = 0.0
        elif d > 1.0:
            d = 1.0
        d_out[i] = d
    nseg = schedule_period(d_out, T, t_on, t_off, res, coil_prev, valve_now, ev_t, ev_s, ev_n,
                           seg_t, seg_v)
    n = x.shape[0]
    for i in range(6):   # the port masses at the period start, until the mean flows replace them
        flows_in[i] = x[X.M_IN + i]
        flows_out[i] = x[X.M_OUT + i]
    steps = dp54_period(x, nseg, seg_t, seg_v, T, fp0, fp1, fl0, fl1, prm, base, plat, L0, fing,
                        max_step, RTOL, atol, open_time, np.empty((9, n)), np.empty(6),
                        np.empty(6, dtype=np.int64), make_workspace(), stats)
    for i in range(6):
        flows_in[i] = (x[X.M_IN + i] - flows_in[i]) / T
        flows_out[i] = (x[X.M_OUT + i] - flows_out[i]) / T
    return steps


@njit(cache=True, error_model="numpy")
def aux_outputs(x, valve, fpush, flink, prm, base, plat, L0, fing):
    """Measurable and true quantities at state ``x``.

    Returns rod displacements (6), rod velocities (6), gauge pressures (6), the pad
    (finger) force (0 without a finger), and the contact point in the home frame (3).
    They depend on the state only; ``valve``, ``fpush`` and ``flink`` are accepted for
    the signature's stability and not used.
    """
    R = rot_rpy(x[X.RPY], x[X.RPY + 1], x[X.RPY + 2])
    rod = np.empty(6)
    rodv = np.empty(6)
    pg = np.empty(6)
    for i in range(6):
        # leg_vectors and twist_jacobian, one leg at a time
        rx = R[0, 0] * plat[i, 0] + R[0, 1] * plat[i, 1] + R[0, 2] * plat[i, 2]
        ry = R[1, 0] * plat[i, 0] + R[1, 1] * plat[i, 1] + R[1, 2] * plat[i, 2]
        rz = R[2, 0] * plat[i, 0] + R[2, 1] * plat[i, 1] + R[2, 2] * plat[i, 2]
        dx = x[0] + rx - base[i, 0]
        dy = x[1] + ry - base[i, 1]
        dz = x[2] + rz - base[i, 2]
        Li = np.sqrt(dx * dx + dy * dy + dz * dz)
        nx, ny, nz = dx / Li, dy / Li, dz / Li
        rod[i] = Li - L0[i]
        rodv[i] = (nx * x[6] + ny * x[7] + nz * x[8] + (ry * nz - rz * ny) * x[9]
                   + (rz * nx - rx * nz) * x[10] + (rx * ny - ry * nx) * x[11])
        V = prm[P.VDEAD] + prm[P.AREA] * rod[i]
        if V < 0.05 * prm[P.VDEAD]:
            V = 0.05 * prm[P.VDEAD]
        pg[i] = x[X.MASS + i] * R_GAS * x[X.TEMP + i] / V - prm[P.PA]
    Rt = (R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2])
    fpad = 0.0
    if fing[9] > 0.5:
        fpad = pad_force(Rt, x[0], x[1], x[2], x[6], x[7], x[8], x[9], x[10], x[11], fing, x[X.FING_S],
                         x[X.FING_V], prm[P.KPAD], prm[P.K3PAD], prm[P.BPAD])[0]
    cp = np.empty(3)
    for a in range(3):
        cp[a] = x[a] + R[a, 0] * fing[6] + R[a, 1] * fing[7] + R[a, 2] * fing[8]
    return rod, rodv, pg, fpad, cp
