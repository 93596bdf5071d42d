"""Reference integrator of the simulated rig: the same model, solved at tight tolerance.

:func:`integrate_reference` integrates the plant's own right-hand side
(:func:`pncli.plant.core.rhs`) with :func:`scipy.integrate.solve_ivp` (DOP853 by
default, or Radau) at ``rtol = 1e-10``.  Each PWM period is cut into the same valve
switching segments as the fast simulator (:func:`pncli.plant.core.schedule_period`),
and ``solve_ivp`` restarts at every switching instant, so no step straddles a change
of the valve state.  Within a segment the step size is error controlled; the kinks of
the model (end-stop contact, the ``|v|`` of LuGre) are handled by step rejection.

It is slow (hundreds of times slower than the simulator) and exists only to measure
the fast integrator's error (``tests/test_reference.py``,
``benchmarks/sim_rtf.py``, ``docs/simulator-performance.md``): a test harness, so it
lives beside the tests, not in the package (it drives a closed loop, which the plant
must not import).

:func:`closed_loop_duties` records the duty sequence of a closed-loop run (lift from
rest and two steps) to replay open loop in both integrators.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

from pncli.backends.sim import SimBackend
from pncli.control.params import load_controller
from pncli.control.position import PositionController
from pncli.experiments.phases import lift_reference
from pncli.kinematics.geometry import StewartGeometry
from pncli.plant import core
from pncli.plant.params import RigParams
from pncli.plant.rig import SimulatedRig

__all__ = ["integrate_reference", "default_atol", "closed_loop_duties", "impact_duties", "simulate_fast",
           "pose_errors"]

#: Typical magnitude of each state: the fast integrator's (``atol = rtol * scale``).
_SCALE = core.STATE_SCALE


def default_atol(rtol: float) -> np.ndarray:
    """Absolute tolerance per state: ``rtol`` times the state's typical magnitude."""
    return rtol * _SCALE


@njit(cache=True, error_model="numpy")
def _rhs_at(t, x, valve, fp0, fp1, fl0, fl1, Tp, prm, base, plat, L0, fing, out, ws):
    """:func:`core.rhs` with the finger push and link forces interpolated at ``t`` (s in period)."""
    a = t / Tp
    fl = np.empty(6)
    for i in range(6):
        fl[i] = fl0[i] + (fl1[i] - fl0[i]) * a
    core.rhs(x, valve, fp0 + (fp1 - fp0) * a, fl, prm, base, plat, L0, fing, out, ws)
    return out


def integrate_reference(rig_params: RigParams, duties_sequence, x0, *, fing=None, push=None,
                        link_force=None, t0_s: float = 0.0, method: str = "DOP853",
                        rtol: float = 1e-10, atol=None, first_step_s: float = 1e-6,
                        max_step_s: float = 1e-3, full_output: bool = False):
    """Integrate the rig over ``len(duties_sequence)`` PWM periods at tight tolerance.

    Parameters
    ----------
    rig_params : RigParams
        The rig (geometry, physics, valve timing).
    duties_sequence : (n, 6) array
        Duties applied in each period (clipped to [0, 1] as :meth:`SimulatedRig.step` does).
    x0 : (44,) array
        State at the start (see :mod:`pncli.plant.core`); the valve schedule starts with
        every coil off and every valve vented, as after :meth:`SimulatedRig.reset`.
    fing : (10,) array or None
        Finger contact vector (``SimulatedRig._fing``); None: no finger.
    push, link_force : callables or None
        Finger push ``push(t) -> N`` and link forces ``link_force(t) -> (6,) N`` with ``t``
        the rig time (s); linear within each period, as in the simulator.
    t0_s : float
        Rig time at the start (for ``push`` and ``link_force``).
    method : {"DOP853", "Radau", "RK45", ...}
        ``solve_ivp`` method.
    rtol, atol
        Tolerances; ``atol`` defaults to :func:`default_atol` ``(rtol)``.
    first_step_s, max_step_s : float
        First step of each segment and largest step (s) passed to ``solve_ivp``.
    full_output : bool
        Also return a dict with ``nfev``, ``segments`` and ``wall_s``.

    Returns
    -------
    X : (n, 44) array
        State at the end of each period.
    """
    D = np.asarray(duties_sequence, float).reshape(-1, 6)
    geo = StewartGeometry(rig_params.geometry, rig_params.cylinder.stroke_m)
    base, plat = geo.base, geo.plat
    L0 = np.ascontiguousarray(geo.L0)
    prm = core.pack_params(rig_params)
    fing = np.zeros(10) if fing is None else np.asarray(fing, float).reshape(10)
    v = rig_params.valve
    Tp = v.pwm_period_s
    atol = default_atol(rtol) if atol is None else atol
    # valve schedule state, as SimulatedRig.reset leaves it
    coil_prev = np.zeros(6, dtype=np.int64)
    valve_now = np.zeros(6, dtype=np.int64)
    ev_t = np.zeros((6, 8))
    ev_s = np.zeros((6, 8), dtype=np.int64)
    ev_n = np.zeros(6, dtype=np.int64)
    seg_t = np.zeros(32)
    seg_v = np.zeros((31, 6), dtype=np.int64)
    out = np.empty(core.NX)
    ws = core.make_workspace()
    x = np.array(x0, float).copy()
    X = np.empty((D.shape[0], core.NX))
    nfev, nseg_total = 0, 0
    wall0 = time.perf_counter()

    def _pf(t):
        return float(push(t)) if push is not None else 0.0

    def _lf(t):
        return np.zeros(6) if link_force is None else np.asarray(link_force(t), float).reshape(6)

    for k in range(D.shape[0]):
        d = np.clip(D[k], 0.0, 1.0)
        nseg = core.schedule_period(d, Tp, v.opening_delay_s, v.closing_delay_s, v.pwm_resolution_s,
                                    coil_prev, valve_now, ev_t, ev_s, ev_n, seg_t, seg_v)
        t_abs = t0_s + k * Tp
        fp0, fp1 = _pf(t_abs), _pf(t_abs + Tp)
        fl0, fl1 = _lf(t_abs), _lf(t_abs + Tp)
        for s in range(nseg):
            valve = np.ascontiguousarray(seg_v[s]).copy()

            def f(t, y, valve=valve):
                return _rhs_at(t, y, valve, fp0, fp1, fl0, fl1, Tp, prm, base, plat, L0, fing, out, ws).copy()

            ta, tb = float(seg_t[s]), float(seg_t[s + 1])
            # a small first step: solve_ivp's own guess can be a whole long segment, whose trial
            # stages leave the physical domain (negative air mass) before being rejected
            sol = solve_ivp(f, (ta, tb), x, method=method, rtol=rtol, atol=atol,
                            first_step=min(first_step_s, tb - ta), max_step=max_step_s)
            if not sol.success:  # pragma: no cover - a tight tolerance failure is a bug
                raise RuntimeError(f"reference integration failed in period {k}: {sol.message}")
            x = sol.y[:, -1].copy()
            nfev += sol.nfev
        nseg_total += nseg
        X[k] = x
    if full_output:
        return X, {"nfev": int(nfev), "segments": int(nseg_total), "wall_s": time.perf_counter() - wall0}
    return X


def simulate_fast(rig_params: RigParams, duties_sequence, x0, integrator: str = "default",
                  max_step_s: float | None = None, full_output: bool = False):
    """The fast simulator from ``x0`` over the duties; states at the period ends.

    ``integrator="default"`` is :meth:`SimulatedRig.step` itself (Dormand-Prince 5(4),
    ``max_step_s`` overriding ``rig.toml``; the former fixed-step RK4 is
    ``benchmarks/rk4_baseline.py``).  No finger, no link forces.  ``full_output``: also
    return the number of right-hand-side evaluations.
    """
    D = np.asarray(duties_sequence, float).reshape(-1, 6)
    if integrator == "default" and max_step_s is not None:
        rig_params = dataclasses.replace(
            rig_params, integrator=dataclasses.replace(rig_params.integrator, max_step_s=max_step_s))
    rig = SimulatedRig(rig_params, seed=0, initial="vented")
    rig.x[:] = x0
    X = np.empty((D.shape[0], core.NX))
    if integrator == "default":
        for k in range(D.shape[0]):
            rig.step(D[k])
            X[k] = rig.x
        stats = getattr(rig, "integrator_stats", None)
        return (X, int(stats[2]) if stats is not None else None) if full_output else X
    raise ValueError(f"integrator must be 'default', got {integrator!r}")


def impact_duties() -> np.ndarray:
    """1 s of bang-bang duties that slam the rods onto both end stops (up to ~0.5 m/s).

    Full supply (rods shoot out onto the extended stops), vent (fall back onto the
    retracted stops), two opposite corners (three valves open, three vented), 60 %,
    vent.  Start from the vented rest state.
    """
    return np.array([np.ones(6)] * 15 + [np.zeros(6)] * 20
                    + [np.array([1, 1, 0, 0, 1, 0.0])] * 15 + [np.array([0, 0, 1, 1, 0, 1.0])] * 15
                    + [np.full(6, 0.6)] * 15 + [np.zeros(6)] * 20)


def pose_errors(X, X_ref) -> dict:
    """Largest position (m) and angle (rad and deg) differences between two state histories."""
    X, X_ref = np.asarray(X), np.asarray(X_ref)
    dp = float(np.abs(X[:, 0:3] - X_ref[:, 0:3]).max())
    da = float(np.abs(X[:, 3:6] - X_ref[:, 3:6]).max())
    return {"position_m": dp, "angle_rad": da, "angle_deg": float(np.degrees(da))}


def closed_loop_duties(rig_params: RigParams, seconds: float = 2.0, seed: int = 0, cp=None,
                       initial: str = "vented"):
    """Duties of a closed-loop run, to replay open loop.

    The Fig. 3 controller (:class:`~pncli.control.position.PositionController`) drives
    :class:`~pncli.backends.sim.SimBackend` for ``seconds``: it lifts the platform from
    rest on the retracted end stops to home over the first half, then steps x by 3 mm at
    half time and roll by 3 degrees at three quarters (the step-response experiment's
    amplitudes, omega_n and zeta).

    Returns
    -------
    x0 : (44,) state at the start, duties : (n, 6) the duties the plant applied in each
    period, X : (n, 44) the closed-loop states at the period ends (fast simulator).
    """
    cp = load_controller() if cp is None else cp
    cp = dataclasses.replace(cp, wn_rad_per_s=(8.0,) * 6, zeta=(1.0, 2.0, 1.0, 1.0, 2.0, 1.0))
    be = SimBackend(rig_params, seed=seed, initial=initial)
    geo = StewartGeometry(rig_params.geometry, rig_params.cylinder.stroke_m)
    ctl = PositionController(cp, geo)
    n = int(round(seconds / be.period_s))
    x0 = be.plant.x.copy()
    duties, X = [], []
    with be:
        s = be.get_observation()
        h0 = geo.forward(s.rod_m).h
        t_lift = 0.5 * seconds
        lift = lift_reference(h0, t_lift)

        def ref(t):
            if t < t_lift:
                return lift(t)
            h = np.zeros(6)
            if t >= 0.5 * seconds:
                h[0] = 0.003
            if t >= 0.75 * seconds:
                h[3] = np.radians(3.0)
            return h

        t0 = s.t_s
        for _ in range(n):
            out = ctl.step(s, ref(s.t_s - t0))
            be.send_action(out.duties)
            s = be.get_observation()   # steps the plant with the duties active in that period
            duties.append(be.plant._last_duties.copy())
            X.append(be.plant.x.copy())
    return x0, np.array(duties), np.array(X)
