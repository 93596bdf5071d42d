"""The simulated rig: plant state, valve schedule, external forces and sensors.

:class:`SimulatedRig` advances the physics one PWM period at a time
(:meth:`SimulatedRig.step`) and reads its sensors (:meth:`SimulatedRig.measure`).  It
knows nothing of control.  Its ground truth (:meth:`SimulatedRig.truth`) is for the
record and for evaluation only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit

from pncli.errors import SimulationDiverged
from pncli.kinematics._kernels import rot_rpy
from pncli.kinematics.geometry import StewartGeometry
from pncli.plant import core
from pncli.plant.params import RigParams
from pncli.plant.sensors import SensorModel
from pncli.plant.truth import truth_rows

__all__ = ["SimulatedRig", "FingerContact", "shell_normal", "warm_up", "diverged", "state_not_finite",
           "all_finite"]


@njit(cache=True)
def all_finite(x):
    """True if no entry of ``x`` is NaN or infinite (``np.isfinite(x).all()`` costs 2 us, 4 % of a period)."""
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


def shell_normal(alpha_rad: float, beta_rad: float) -> np.ndarray:
    """Outward unit normal of the shell at polar angles (alpha, beta) (paper Fig. 4)."""
    return np.array([math.cos(alpha_rad) * math.cos(beta_rad),
                     math.sin(alpha_rad) * math.cos(beta_rad),
                     math.sin(beta_rad)])


@dataclass
class FingerContact:
    """A finger pressing the shell at (alpha, beta) along the inward normal.

    ``push_N(t)`` is the person's push force profile (N) against time since the rig
    started (s).
    """

    alpha_rad: float
    beta_rad: float
    push_N: Callable[[float], float]


class SimulatedRig:
    """Physics of the pneumatic Stewart rig, one PWM period per :meth:`step`.

    Parameters
    ----------
    rig : RigParams
        Parameters (see ``pncli/data/rigs/paper.toml``).
    seed : int
        Seed of the sensor offsets and noise.
    initial : {"vented", "home"}
        Start vented at rest on the retracted end stops (power-on), or at rest at the
        home pose with the holding pressures.
    """

    def __init__(self, rig: RigParams, seed: int = 0, initial: str = "vented"):
        self.rig = rig
        self.geometry = StewartGeometry(rig.geometry, rig.cylinder.stroke_m)
        self.prm = core.pack_params(rig)
        self.period_s = rig.valve.pwm_period_s
        self._base = self.geometry.base
        self._plat = self.geometry.plat
        self._L0 = np.ascontiguousarray(self.geometry.L0)
        self.seed = int(seed)
        self.sensors = SensorModel(rig.sensors, np.random.default_rng(self.seed))
        self.finger: FingerContact | None = None
        self.link_force: Callable[[float], np.ndarray] | None = None
        self._flink_memo: dict = {}   # t -> the link forces at t, of the function set now
        self._fing = np.zeros(10)
        self._zeros6 = np.zeros(6)   # the link forces without a link-force function (read only)
        self._aux_key = self._aux_val = None
        self.rk4_steps = 0
        self.reset(initial)

    # -- state -------------------------------------------------------------------------
    def reset(self, initial: str = "vented") -> None:
        """Put the rig at rest, vented on the end stops or holding the home pose."""
        if initial not in ("vented", "home"):
            raise ValueError(f"initial must be 'vented' or 'home', got {initial!r}")
        self.k = 0
        x = np.zeros(core.NX)
        pa = self.rig.supply.atmosphere_Pa
        T = self.rig.supply.temperature_K
        if initial == "vented":
            h = self.geometry.forward(np.zeros(6)).h
            p_abs = np.full(6, pa)
        else:
            h = np.zeros(6)
            p_abs = pa + self.static_holding_pressure(h)
        x[0:6] = h
        l = self.geometry.inverse(h)
        V = self.rig.cylinder.dead_volume_m3 + self.rig.cylinder.area_m2 * l
        x[12:18] = p_abs * V / (core.R_GAS * T)
        x[18:24] = T
        self.x = x
        self._valve_now = np.zeros(6, dtype=np.int64)
        self._coil_prev = np.zeros(6, dtype=np.int64)
        self._ev_t = np.zeros((6, 8))
        self._ev_s = np.zeros((6, 8), dtype=np.int64)
        self._ev_n = np.zeros(6, dtype=np.int64)
        self._seg_t = np.zeros(32)
        self._seg_v = np.zeros((31, 6), dtype=np.int64)
        self._open_time = np.zeros(6)
        self._last_duties = np.zeros(6)
        self._flows_in = np.zeros(6)
        self._flows_out = np.zeros(6)

    def static_holding_pressure(self, h) -> np.ndarray:
        """Gauge pressures (Pa) that hold pose ``h`` at rest (springs and gravity, no friction)."""
        pl = self.rig.platform
        f_leg = self.geometry.weight_link_forces(h, pl.mass_kg, pl.com_above_centre_m, pl.gravity_m_per_s2)
        l = self.geometry.inverse(h)
        spring = self.rig.spring.preload_N + self.rig.spring.rate_N_per_m * l
        return (f_leg + spring) / self.rig.cylinder.area_m2

    @property
    def t_s(self) -> float:
        return self.k * self.period_s

    # -- external forces ----------------------------------------------------------------
    def set_finger(self, contact: FingerContact | None) -> None:
        """Place a finger on the shell (or remove it); it touches the surface with no force."""
        self.finger = contact
        if contact is None:
            self._fing[:] = 0.0
            return
        u = shell_normal(contact.alpha_rad, contact.beta_rad)
        cs = self.rig.platform.shell_radius_m * u  # platform frame
        h = self.x[0:6]
        R = rot_rpy(h[3], h[4], h[5])
        p0 = h[0:3] + R @ cs
        d = -(R @ u)
        self._fing[0:3] = p0
        self._fing[3:6] = d
        self._fing[6:9] = cs
        self._fing[9] = 1.0
        self.x[30] = 0.0
        self.x[31] = 0.0

    def set_link_force(self, func: Callable[[float], np.ndarray] | None) -> None:
        """Apply compressive forces along the links, ``func(t) -> (6,) N`` (Fig. 9 test).

        ``func`` is a function of ``t`` alone: it is evaluated once per distinct ``t`` (a period's
        step, sensors and truth read the same instant).
        """
        self.link_force = func
        self._flink_memo = {}

    def _push(self, t):
        return float(self.finger.push_N(t)) if self.finger is not None else 0.0

    def _flink(self, t):
        """The link forces at ``t`` (N, a fresh array)."""
        if self.link_force is None:
            return np.zeros(6)
        return self._flink_in(t).copy()

    def _flink_in(self, t):
        """:meth:`_flink`, read only: the zeros without a link force, else the value remembered for
        ``t`` (the last few instants; the function is called once per distinct ``t``)."""
        f = self.link_force
        if f is None:
            return self._zeros6
        memo = self._flink_memo
        v = memo.get(t)
        if v is None:
            if len(memo) >= 4:
                memo.clear()
            v = memo[t] = np.array(f(t), dtype=float).reshape(6)
        return v

    # -- stepping -----------------------------------------------------------------------
    def step(self, duties) -> None:
        """Advance one PWM period with ``duties`` (6, in [0, 1]) applied from now."""
        T = self.period_s
        v = self.rig.valve
        t0 = self.t_s
        d = np.empty(6)
        flows_in = np.empty(6)
        flows_out = np.empty(6)
        stats = self.__dict__.get("integrator_stats")
        if stats is None:  # accepted steps, rejected steps, rhs evaluations (since creation)
            stats = self.integrator_stats = np.zeros(3, dtype=np.int64)
        # one compiled call: duty clipping, valve schedule, Dormand-Prince 5(4) over the
        # period split at the valve switching instants, mean port flows (it reads the link
        # forces only, so their read-only form serves)
        try:
            self.rk4_steps += core.step_period(
                self.x, np.ascontiguousarray(duties, dtype=float).reshape(6), T, v.opening_delay_s,
                v.closing_delay_s, v.pwm_resolution_s, self._coil_prev, self._valve_now, self._ev_t,
                self._ev_s, self._ev_n, self._seg_t, self._seg_v, self._push(t0), self._push(t0 + T),
                self._flink_in(t0), self._flink_in(t0 + T), self.prm, self._base, self._plat, self._L0,
                self._fing, self.rig.integrator.max_step_s, core.ATOL, self._open_time, d, flows_in,
                flows_out, stats)
        except RuntimeError as exc:   # the integrator gave up (NaN or a blow-up): not a bug to show
            raise diverged(t0, str(exc)) from None
        self._flows_in = flows_in
        self._flows_out = flows_out
        self._last_duties = d
        self.k += 1
        if not all_finite(self.x):
            raise state_not_finite(self.t_s, self.x)

    def _aux(self):
        """:func:`core.aux_outputs` now, evaluated once per state: :meth:`measure` and :meth:`truth`
        of one period share it (the key is everything it reads that can change)."""
        key = (self.k, self.x.tobytes(), self._valve_now.tobytes(), self._fing.tobytes(), self.finger,
               self.link_force)
        if key != self._aux_key:
            t = self.t_s
            self._aux_val = core.aux_outputs(self.x, self._valve_now, self._push(t), self._flink_in(t), self.prm,
                                             self._base, self._plat, self._L0, self._fing)
            self._aux_key = key
        return self._aux_val

    def measure(self):
        """Sensor readings now: rods (m), gauge pressures (Pa), force sensor (N)."""
        rod, _, pg, fpad, _ = self._aux()
        if self.finger is not None:
            force = fpad
        else:
            force = 0.0 if self.link_force is None else float(np.sum(self._flink(self.t_s)))
        return self.sensors.read(rod, pg, force)

    def truth(self) -> dict:
        """Ground truth now (record and evaluation only; a real rig has none of it)."""
        rod, rodv, pg, fpad, cp = self._aux()
        rows = np.empty((10, 6))
        truth_rows(self.x, rod, rodv, pg, self._flows_in, self._flows_out, self._open_time, self.period_s, rows)
        h, hdot, rod, rodv, pg, temp, mass, m_in, m_out, open_frac = rows
        return {
            "t_s": self.t_s,
            "h": h,
            "h_dot": hdot,
            "rod_m": rod,
            "rod_velocity_m_per_s": rodv,
            "pressure_Pa": pg,
            "temperature_K": temp,
            "air_mass_kg": mass,
            "mdot_in_kg_per_s": m_in,
            "mdot_out_kg_per_s": m_out,
            "valve_open_fraction": open_frac,
            "finger_force_N": float(fpad) if self.finger is not None else 0.0,
            "contact_point_m": cp.copy() if self.finger is not None else np.zeros(3),
            "link_force_N": self._flink(self.t_s),
        }


def diverged(t_s: float, why: str) -> SimulationDiverged:
    """The error of a period the plant could not integrate (``why``), at device time ``t_s``."""
    return SimulationDiverged(f"the simulated rig diverged at t = {t_s:.3f} s ({why}): stopped for safety, "
                              "valves vented")


def state_not_finite(t_s: float, x) -> SimulationDiverged:
    """:func:`diverged` for a period that left entries of the state ``x`` NaN or infinite (the first six named)."""
    return diverged(t_s, f"state entries {np.flatnonzero(~np.isfinite(x))[:6].tolist()} not finite")


def warm_up(rig: RigParams) -> None:
    """Compile the numba kernels now (a throwaway rig, one period), not at the first tick.

    A real-time device (the emulator) must not stall its first period on a compile.
    """
    r = SimulatedRig(rig, seed=0, initial="home")
    r.step(np.full(6, 0.3))
    r.measure()
    r.truth()
