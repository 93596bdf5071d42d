"""Force on a link without a force sensor: the discrete Eq. 3 estimator.

Eq. 3, ``F_e = I_mp (sL_d - sL)``, with ``I_mp`` in the form of Eq. 17,
``K_i (1 + T_2 s)^2 / (s (1 + T_1 s))``.

Discretisation
--------------
Eq. 17 is discretised by the bilinear (Tustin) transform at the control period
(``scipy.signal.bilinear``, no prewarping): the integrator becomes the trapezoidal
rule, the map is stable for any ``T_1 > 0`` (the pole ``-1/T_1`` maps inside the unit
circle even for ``T_1 < dt/2``) and the gain and phase are those of Eq. 17 to within
the bilinear frequency warping, ``tan(w dt/2)/(w dt/2) - 1`` = 3.3 % at 10 Hz, 0.03 % at
1 Hz.  The result is a second-order IIR filter per link, run in transposed direct form
II (:class:`Eq17Filter`); offline analysis runs the same coefficients through
``scipy.signal.lfilter`` (:func:`estimate_link_forces`), so a record's estimate can be
recomputed exactly from its ``/controller`` and ``/sensors`` topics.

Signals (what a real rig has)
-----------------------------
- ``sL_d``: the controller's desired link velocity (``ControlOutput.sl_d_m_per_s``, the
  ``/controller`` field ``sl_d_m_per_s``), the output of ``J`` in Fig. 3;
- ``sL``: backward difference of the measured rods, ``(l_k - l_{k-1}) / dt``, as the
  controller computes it (``ControlOutput.sl_m_per_s``).

What ``F_e`` contains (spring and tare)
---------------------------------------
The controller feeds the known return spring forward (``A P - k l - F_0`` enters the
observer), so the spring is not part of ``F_e`` and nothing is subtracted for it here.
Everything else the observer sees as disturbance is: the platform's weight share,
friction, the spring's datasheet error, and the external force.  Eq. 17 has an
integrator, so the estimate is the *change* of that sum since the filter state was
zeroed.  The estimator is therefore tared at rest at home before contact
(:meth:`LinkForceEstimator.tare`), as one tares a force sensor: static loads are then in
steady state and drop out, and the estimate is the external force applied since.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

__all__ = ["eq17_discrete", "Eq17Filter", "LinkForceEstimator", "estimate_link_forces",
           "link_velocity_error", "DISCRETISATION"]

#: How Eq. 17 is discretised (stated in the record's metadata by the experiments).
DISCRETISATION = "bilinear (Tustin), no prewarping, at the control period"


def eq17_discrete(K_i: float, T2_s: float, T1_s: float, dt: float):
    """Bilinear-transform coefficients ``(b, a)`` of Eq. 17 (``a[0] = 1``)."""
    num = K_i * np.array([T2_s * T2_s, 2.0 * T2_s, 1.0])
    den = np.array([T1_s, 1.0, 0.0])
    b, a = signal.bilinear(num, den, fs=1.0 / dt)
    return b / a[0], a / a[0]


class Eq17Filter:
    """Eq. 17 on ``n`` channels, one sample at a time (transposed direct form II).

    Parameters
    ----------
    K_i, T2_s, T1_s : float
        Eq. 17 parameters (N/m, s, s).
    dt : float
        Sample period, s.
    n : int
        Number of channels (6 links).
    """

    def __init__(self, K_i: float, T2_s: float, T1_s: float, dt: float, n: int = 6):
        self.b, self.a = eq17_discrete(K_i, T2_s, T1_s, dt)
        self.z = np.zeros((2, n))

    def reset(self) -> None:
        """Zero the state (the tare)."""
        self.z[:] = 0.0

    def step(self, u) -> np.ndarray:
        """Filter one sample ``u`` (n,) and return the output (n,)."""
        b, a, z = self.b, self.a, self.z
        u = np.asarray(u, float)
        y = b[0] * u + z[0]
        z[0] = b[1] * u - a[1] * y + z[1]
        z[1] = b[2] * u - a[2] * y
        return y


def link_velocity_error(sl_d, rod, dt: float) -> np.ndarray:
    """``sL_d - sL`` from recorded arrays (T, 6): ``sL`` by backward difference of the rods.

    The first sample's ``sL`` is taken as 0 (as the controller does on its first step).
    """
    rod = np.asarray(rod, float)
    v = np.zeros_like(rod)
    v[1:] = np.diff(rod, axis=0) / dt
    return np.asarray(sl_d, float) - v


def estimate_link_forces(err, K_i: float, T2_s: float, T1_s: float, dt: float,
                         tare_index: int = 0) -> np.ndarray:
    """Offline Eq. 3: filter ``err = sL_d - sL`` (T, n) by the discrete Eq. 17.

    The filter starts from zero state at ``tare_index``; the output before it is 0.
    Identical, sample for sample, to :class:`LinkForceEstimator` tared at that tick.
    """
    err = np.atleast_2d(np.asarray(err, float))
    if err.shape[0] == 1 and err.shape[1] != 1:
        err = err.T
    b, a = eq17_discrete(K_i, T2_s, T1_s, dt)
    out = np.zeros_like(err)
    out[tare_index:] = signal.lfilter(b, a, err[tare_index:], axis=0)
    return out


class LinkForceEstimator:
    """Session estimator: Eq. 3 per link with Eq. 17, and Eq. 5 ``f_m = J^T f_e``.

    The estimator of a :class:`~pncli.compliance.loop.ComplianceLoop` that the session
    steps; each tick :meth:`step` returns the ``/estimate`` fields.  Until :meth:`tare` is called the
    estimate is 0 and ``valid`` is false.

    Parameters
    ----------
    K_i, T2_s, T1_s : float
        Eq. 17 (from a calibration file, or fitted to Eq. 4 of the controller).
    dt : float
        Control period, s.
    geometry : StewartGeometry or None
        For Eq. 5 (``f_m`` at the compliance centre, from the measured pose ``h``).
    """

    def __init__(self, K_i: float, T2_s: float, T1_s: float, dt: float, geometry=None):
        self.filter = Eq17Filter(K_i, T2_s, T1_s, dt, 6)
        self.geometry = geometry
        self.tared = False

    def tare(self) -> None:
        """Start estimating from zero (call at rest, before contact)."""
        self.filter.reset()
        self.tared = True

    def step(self, sample, out) -> dict:
        """One tick: ``sample`` is unused (kept for the loop's interface), ``out`` the
        controller output or :class:`~pncli.compliance.loop.ServoSignals` (``sl_d_m_per_s``,
        ``sl_m_per_s``, ``h``)."""
        if not self.tared:
            return {"f_link_N": np.zeros(6), "f_m": np.zeros(6), "force_norm_N": 0.0, "valid": False}
        f = self.filter.step(np.asarray(out.sl_d_m_per_s) - np.asarray(out.sl_m_per_s))
        fm = np.zeros(6)
        if self.geometry is not None:
            fm = self.geometry.jacobian(out.h).T @ f
        return {"f_link_N": f, "f_m": fm, "force_norm_N": float(np.linalg.norm(fm[:3])), "valid": True}
