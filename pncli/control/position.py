"""The position control system of Fig. 3 (paper §3.2; reconstruction notes §2).

Per sample, from the sensor sample only:

1. Newton-Raphson forward kinematics of the measured rods -> ``H`` (§3.2).
2. ``H_d`` (``H_r`` for plain position control; Eq. 11's ``H_r - K^-1 F_m`` from the
   compliance block, :mod:`pncli.compliance.loop`), kept inside the stroke.
3. ``sH_d = C1 (H_d - H)`` per task axis, ``C1 = wn^2/(s + 2 zeta wn)``; with an ideal
   velocity loop this makes ``H = G_r H_d`` (Eq. 1).
4. ``sL_d = J(H) sH_d`` (Eq. 2).
5. Velocity loop per link: disturbance observer
   ``D_hat = Q (A P - F_known - (m_n s + b_n) sL)``, ``Q = 1/(1 + T_q s)``, and the phase
   lead ``C2`` that cancels ``A G_p / (m_n s + b_n)``: ``A P_d = A C2 sL_d + D_hat + F_known``
   (``F_known``: the return spring and the platform's weight, fed forward; docs/control.md).
6. Pressure loop ``G_p``: duty = valve inverse(P_d) + gain (P_d - P).

The link impedance of Eq. 3-4 follows: ``F_e = I_mp (sL_d - sL)``,
``I_mp = A G_p C2 (1 - Q G_p)^-1``.

Steps 1-6 run as one compiled call per period (:func:`pncli.control.kernels.controller_step`,
one small kernel per block).  ``PositionController(..., compiled=False)`` runs them in NumPy
with the methods below (:meth:`PositionController.clamp_to_stroke`, ``_known_force``,
``_pressure_loop``, :meth:`~pncli.control.blocks.DiagonalBlock.step_reference`): the
reference the compiled path is tested against (tests/test_control_compiled.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pncli.control import kernels as CK
from pncli.control.blocks import DiagonalBlock, tf_c1, tf_c2, tf_q, tf_q_nominal, tf_second_order
from pncli.control.params import ControllerParams
from pncli.control.valve import duty_for_pressure
from pncli.errors import KinematicsError
from pncli.kinematics import _kernels as K
from pncli.kinematics.geometry import StewartGeometry
from pncli.samples import SensorSample

__all__ = ["PositionController", "ControlOutput", "DISCRETISATION", "fk_failed"]

#: The discretisation of each block (docs/control.md).
DISCRETISATION = {
    "G_r": "zoh",        # the model's step response is exact at the samples
    "C1": "bilinear",
    "Q": "bilinear",
    "Q_nominal": "bilinear",
    "C2": "bilinear",
    "C_s": "bilinear",   # the display's servo-compliance compensation (pncli.compliance.servo)
}


def fk_failed(t_s: float, residual_m: float, iterations: int) -> KinematicsError:
    """The error of a sample whose rods the forward kinematics could not solve."""
    return KinematicsError(f"forward kinematics did not converge at t = {t_s:.3f} s "
                           f"(residual {residual_m:.3g} m after {iterations} iterations)")


@dataclass
class ControlOutput:
    """What one controller step produced (all SI)."""

    duties: np.ndarray
    h: np.ndarray
    h_d: np.ndarray
    h_model: np.ndarray
    sl_d_m_per_s: np.ndarray
    sl_m_per_s: np.ndarray
    p_cmd_Pa: np.ndarray
    dob_N: np.ndarray
    fk_iterations: int
    fk_residual_m: float
    clamp_factor: float = 1.0


class PositionController:
    """Fig. 3 position controller; reads only :class:`SensorSample` objects.

    Parameters
    ----------
    cp : ControllerParams
    geometry : StewartGeometry
        The rig's nominal kinematics (from the rig owner's geometry).
    compiled : bool
        Run a period as one compiled call (default) or in NumPy (the reference).
    """

    def __init__(self, cp: ControllerParams, geometry: StewartGeometry, compiled: bool = True):
        self.cp = cp
        self.geo = geometry
        self.compiled = bool(compiled)
        dt = cp.period_s
        self.Gr = DiagonalBlock([tf_second_order(w, z) for w, z in zip(cp.wn_rad_per_s, cp.zeta)], dt,
                                DISCRETISATION["G_r"], "G_r")
        self.C1 = DiagonalBlock([tf_c1(w, z) for w, z in zip(cp.wn_rad_per_s, cp.zeta)], dt,
                                DISCRETISATION["C1"], "C1")
        self.Q = DiagonalBlock([tf_q(cp.T_q_s)] * 6, dt, DISCRETISATION["Q"], "Q")
        self.QN = DiagonalBlock([tf_q_nominal(cp.T_q_s, cp.m_n_kg, cp.b_n_N_s_per_m)] * 6, dt,
                                DISCRETISATION["Q_nominal"], "Q (m_n s + b_n)")
        self.C2 = DiagonalBlock([tf_c2(cp.m_n_kg, cp.b_n_N_s_per_m, cp.area_m2, cp.T_p_s, cp.T_c_s)] * 6,
                                dt, DISCRETISATION["C2"], "C2")
        # the reference model's acceleration, s^2 G_r H_d, for the inertial feed-forward
        self.Acc = DiagonalBlock([(np.polymul(tf_second_order(w, z)[0], [1.0, 0.0, 0.0]),
                                   tf_second_order(w, z)[1]) for w, z in zip(cp.wn_rad_per_s, cp.zeta)],
                                 dt, DISCRETISATION["C1"], "s^2 G_r")
        self._M = geometry.platform_mass_matrix(cp.platform_mass_kg, cp.platform_com_above_centre_m,
                                                cp.platform_inertia_kg_m2)
        self._started = False
        #: the controller's own state between periods, rows kernels.ST_*: the last pose (FK's
        #: warm start), the last rod reading, the pressure loop's integrators (in place)
        self._state = np.zeros((3, 6))
        self._prm = CK.pack_controller(cp, geometry.stroke_m)
        blocks = (self.Gr, self.C1, self.Acc, self.Q, self.QN, self.C2)   # controller_step's order
        self._kernel_args = (self._prm, geometry.base, geometry.plat, np.ascontiguousarray(geometry.L0),
                             np.ascontiguousarray(self._M), *(a for b in blocks for a in (b.S, b.x)),
                             self._state)

    @property
    def h(self) -> np.ndarray:
        """The pose of the last period (FK of the measured rods), m and rad."""
        return self._state[CK.ST_H]

    @h.setter
    def h(self, value) -> None:
        self._state[CK.ST_H] = value

    @property
    def _l_prev(self) -> np.ndarray:
        return self._state[CK.ST_L_PREV]

    @_l_prev.setter
    def _l_prev(self, value) -> None:
        self._state[CK.ST_L_PREV] = value

    @property
    def _pi(self) -> np.ndarray:
        return self._state[CK.ST_PI]

    @_pi.setter
    def _pi(self, value) -> None:
        self._state[CK.ST_PI] = value

    def _start(self, sample: SensorSample, h_ref):
        l = sample.rod_m
        fk = self.geo.forward(l, np.zeros(6), tol_m=self.cp.fk_tolerance_m,
                              max_iter=max(self.cp.fk_max_iterations, 30), strict=True)
        self.h = fk.h
        self._l_prev = l.copy()
        AP = self.cp.area_m2 * sample.pressure_Pa
        self.Q.reset(AP - self._known_force(l, self.h))
        self.QN.reset(np.zeros(6))
        self.C2.reset(np.zeros(6))
        self.C1.reset(np.zeros(6))
        self.Gr.reset(self.h)
        self.Acc.reset(self.h)
        self._started = True

    def clamp_to_stroke(self, h_d: np.ndarray) -> np.ndarray:
        """Pull ``h_d`` toward home until every rod is inside the stroke by the margin."""
        m = self.cp.stroke_margin_m
        if self.geo.in_stroke(h_d, m):
            return h_d
        return h_d * self.geo.ray_limit(h_d, m, 1.0, iterations=30)

    def _known_force(self, l, h) -> np.ndarray:
        """The link forces the controller knows (return spring + the platform's weight), fed forward."""
        cp = self.cp
        return cp.spring_preload_N + cp.spring_rate_N_per_m * l + self._gravity_links(h)

    def _gravity_links(self, h) -> np.ndarray:
        """Axial link forces that carry the platform's weight at pose ``h`` (known part, fed forward).

        From the nominal platform mass and centre of mass (CAD): ``f = J_t^-T W_g`` with ``W_g``
        the weight's wrench about the compliance centre.  Zero when the mass is set to 0.
        """
        cp = self.cp
        if cp.platform_mass_kg <= 0:
            return np.zeros(6)
        return self.geo.weight_link_forces(h, cp.platform_mass_kg, cp.platform_com_above_centre_m, 9.81)

    def _inertial_links(self, J, acc) -> np.ndarray:
        """Link forces of the platform's inertia for the reference model's acceleration, less C2's share.

        ``f = J^-T M a - m_n J a``: C2 already accelerates ``m_n`` per link (its ``m_n s`` term on
        ``sL_d``); this adds the rest of the coupled mass matrix ``M`` about the compliance centre
        (from the nominal mass, centre of mass and inertia), the way the weight is fed forward.
        """
        return np.linalg.solve(J.T, self._M @ acc) - self.cp.m_n_kg * (J @ acc)

    def _pressure_loop(self, p_cmd, p_meas):
        """G_p: valve inverse feed-forward plus PI on the pressure error, anti-windup.

        The integral makes ``G_p(0) = 1`` despite the valve model's error and the PWM
        ripple at the sampling phase; without it ``1 - Q G_p`` keeps no zero at ``s = 0``
        and the position loop loses its integral action (static error).  The integrator
        is frozen while the duty is saturated in the direction of the error.
        """
        cp = self.cp
        e = p_cmd - p_meas
        base = duty_for_pressure(p_cmd, cp) + cp.pressure_gain_per_Pa * e
        trial = self._pi + cp.pressure_gain_per_Pa * cp.period_s / cp.pressure_integral_time_s * e
        duty = base + trial
        sat_hi = (duty > 1.0) & (e > 0)
        sat_lo = (duty < 0.0) & (e < 0)
        self._pi = np.where(sat_hi | sat_lo, self._pi, trial)
        return np.clip(base + self._pi, 0.0, 1.0)

    # -- one sample --------------------------------------------------------------------
    def step(self, sample: SensorSample, h_d) -> ControlOutput:
        """One control period: sensor sample in, 6 duty ratios out.

        ``h_d`` is the desired pose ``H_d`` (6,): ``H_r`` for position control, Eq. 11's
        ``H_r − K⁻¹ F_m`` from the compliance block (:mod:`pncli.compliance.loop`) in a display;
        the stroke clamp acts on it here.
        """
        h_d_wanted = np.asarray(h_d, float)
        if not self._started:
            self._start(sample, h_d_wanted)
        if not self.compiled:
            return self._step_reference(sample, h_d_wanted)
        out = np.empty((CK.N_OUT, 6))
        it, res, ok, clamp = CK.controller_step(*self._kernel_args, np.ascontiguousarray(sample.rod_m, dtype=float),
                                                np.ascontiguousarray(sample.pressure_Pa, dtype=float),
                                                np.ascontiguousarray(h_d_wanted, dtype=float), out)
        if not ok:
            raise fk_failed(sample.t_s, res, it)
        return ControlOutput(duties=out[CK.OUT_DUTY], h=out[CK.OUT_H], h_d=out[CK.OUT_H_D],
                             h_model=out[CK.OUT_H_MODEL], sl_d_m_per_s=out[CK.OUT_SL_D], sl_m_per_s=out[CK.OUT_SL],
                             p_cmd_Pa=out[CK.OUT_P_CMD], dob_N=out[CK.OUT_DOB], fk_iterations=int(it),
                             fk_residual_m=float(res), clamp_factor=float(clamp))

    def _step_reference(self, sample: SensorSample, h_d_wanted) -> ControlOutput:
        """:meth:`step` in NumPy, block by block (the reference of the compiled kernel)."""
        cp = self.cp
        l = sample.rod_m
        h, it, res, ok = K.fk_newton(l + self.geo.L0, self.h, self.geo.base, self.geo.plat,
                                     cp.fk_tolerance_m, cp.fk_max_iterations)
        if not ok:
            raise fk_failed(sample.t_s, res, it)
        self.h = h
        h_d = self.clamp_to_stroke(h_d_wanted)
        n_w = float(np.linalg.norm(h_d_wanted))
        clamp = float(np.linalg.norm(h_d) / n_w) if n_w > 0 else 1.0
        h_model = self.Gr.step_reference(h_d)
        shd = self.C1.step_reference(h_d - h)
        J = K.hand_jacobian(h, self.geo.base, self.geo.plat)
        sld = J @ shd
        v = (l - self._l_prev) / cp.period_s
        self._l_prev = l.copy()
        AP = cp.area_m2 * sample.pressure_Pa
        f_known = self._known_force(l, h)
        acc = self.Acc.step_reference(h_d)
        if cp.inertia_feedforward:
            f_known = f_known + self._inertial_links(J, acc)
        dob = self.Q.step_reference(AP - f_known) - self.QN.step_reference(v)
        p_ff = self.C2.step_reference(sld)
        p_cmd = np.clip(p_ff + (dob + f_known) / cp.area_m2, 0.0, cp.supply_gauge_Pa)
        duty = self._pressure_loop(p_cmd, sample.pressure_Pa)
        return ControlOutput(duties=duty, h=h.copy(), h_d=h_d.copy(), h_model=h_model, sl_d_m_per_s=sld,
                             sl_m_per_s=v, p_cmd_Pa=p_cmd, dob_N=dob, fk_iterations=int(it),
                             fk_residual_m=float(res), clamp_factor=clamp)
