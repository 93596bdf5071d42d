"""The compliance loop of Fig. 6 as one control block: force estimate, K(β), Eq. 11.

The session (:meth:`pncli.experiments.session.Session.run`) steps it around the position
controller of Fig. 3, each tick, top to bottom::

    H_d = loop.reference(t, sample, H_r)   # Eq. 11: H_d = H_r − K⁻¹ F_m (+ the compensation)
    out = controller.step(sample, H_d)     # Fig. 3, Eq. 1-2
    est = loop.observe(t, sample, out)     # Eq. 3, 5, 7, 8; K(β) of Eq. 13-16 for the next tick
    ... record the tick, ``est.record`` on /estimate, ``est.contact`` on /contact ...
    loop.check(t, sample, out)             # the display's stroke guard

What goes into Eq. 11 is the block's *force feed* (:meth:`ComplianceLoop.feed`): nothing
(position control), the estimator's ``f_m`` (Eq. 5, the display), or the evaluation
sensor's reading along a fixed direction (Fig. 7's measurement of R).  The estimate needs
the controller's ``sL_d`` of Eq. 3, and the controller needs ``F_m`` for its ``H_d``: the
estimate of a tick cannot reach Eq. 11 in the same tick without an algebraic loop.  So
the estimator's timing is a named choice, :class:`ForceTiming`:

``ONE_TICK_LATE`` (the default, what every experiment uses)
    The estimator runs after the controller on tick ``k``'s sample and output; its
    ``f_m`` enters Eq. 11 at tick ``k + 1`` (10 ms late).
``SAME_TICK``
    The estimator runs before the controller on tick ``k``'s sample: ``sL`` by backward
    difference of the rods of samples ``k`` and ``k − 1``, ``sL_d`` and the pose (for
    Eq. 5's Jacobian) from the controller's output of tick ``k − 1``, the newest it has;
    its ``f_m`` enters Eq. 11 at tick ``k``.  The block's first tick estimates from rest
    (``sL_d = sL = 0``, the home pose).

The sensor feed reads tick ``k``'s sample, so it is always same-tick.

The stiffness K of Eq. 11 is either fixed (:meth:`ComplianceLoop.set_stiffness`) or
follows the contact point: with a :class:`StiffnessLaw`, every valid contact estimate sets
``K(β)`` (Eq. 13-16, :mod:`pncli.compliance.stiffness`) for the next tick.  The display's
compensation, ``H_d = H_r − (1 + ρ C_r) K⁻¹ F_m + γ C_s F_m``, is :mod:`pncli.compliance.servo`'s
(given as its transfer functions, :func:`~pncli.compliance.servo.compensation_tf` and
:func:`~pncli.compliance.servo.reference_lead_tf`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from pncli.compliance.contact import ContactEstimator
from pncli.compliance.stiffness import axis_stiffness, compliance_matrix, unit_vector
from pncli.control.blocks import DiagonalBlock
from pncli.control.position import DISCRETISATION
from pncli.errors import RunAborted

__all__ = ["ForceTiming", "Estimator", "ESTIMATE", "SensorForce", "StiffnessLaw", "StrokeGuard", "LoopOutput", "ServoSignals",
           "ComplianceLoop"]


class ForceTiming(enum.Enum):
    """When the estimator's force reaches Eq. 11 (module docstring)."""

    ONE_TICK_LATE = "one-tick-late"
    SAME_TICK = "same-tick"


class Estimator(Protocol):
    """What the block steps as its estimator (:class:`~pncli.compliance.contact.ContactEstimator`,
    :class:`~pncli.estimation.link_force.LinkForceEstimator`)."""

    def step(self, sample, servo) -> dict:
        """The ``/estimate`` fields of one tick (``f_m`` among them, Eq. 5) from the sample and the
        servo's ``sL_d``, ``sL`` and pose (the controller's output or :class:`ServoSignals`)."""


#: The force feed "the estimator's f_m" (:meth:`ComplianceLoop.feed`).
ESTIMATE = "estimate"


@dataclass(frozen=True)
class SensorForce:
    """The force feed "the evaluation sensor's reading along ``direction``" (Fig. 7's R).

    ``F_m = [f u, 0, 0, 0]`` with ``f`` the sample's ``force_N`` and ``u`` the unit push
    direction (3,).  The sensor is for evaluation: the display itself feeds the estimate.
    """

    direction: tuple[float, float, float]

    def f_m(self, sample) -> np.ndarray:
        return np.concatenate([sample.force_N * np.asarray(self.direction), np.zeros(3)])


@dataclass(frozen=True)
class StiffnessLaw:
    """K(β) of Eq. 13-16: the axis stiffness for the desired ``K_d`` at the contact's elevation."""

    kd_N_per_m: float
    rule: str = "displacement-norm"

    def __call__(self, beta_rad: float) -> np.ndarray:
        """``[K_x, K_y, K_z]`` (N/m) at elevation ``β``."""
        return axis_stiffness(self.kd_N_per_m, beta_rad, self.rule)


class StrokeGuard:
    """Stop a push that would drive the platform out of the rig's stroke (valves vented).

    While pushed (after ``from_s`` with more than 0.5 N on the sensor), :class:`RunAborted`
    when Eq. 11's ``H_d`` stays clamped to the stroke for 20 ticks, or a rod stays within
    ``margin_m`` of an end stop for 10 ticks.
    """

    def __init__(self, stroke_m: float, margin_m: float, from_s: float, kd_N_per_mm: float):
        self.stroke_m = float(stroke_m)
        self.margin_m = float(margin_m)
        self.from_s = float(from_s)
        self.kd_N_per_mm = float(kd_N_per_mm)
        self.clamped_ticks = 0
        self.stop_ticks = 0

    def check(self, t: float, sample, out) -> None:
        near = (sample.rod_m < self.margin_m) | (sample.rod_m > self.stroke_m - self.margin_m)
        pushing = t > self.from_s and sample.force_N > 0.5
        self.clamped_ticks = self.clamped_ticks + 1 if (pushing and out.clamp_factor < 0.999) else 0
        if self.clamped_ticks >= 20:
            raise RunAborted(f"the push exceeds the rig's stroke: K_d = {self.kd_N_per_mm:g} N/mm would move the "
                             f"platform outside the workspace ({sample.force_N:.1f} N on the sensor at "
                             f"t = {t:.2f} s); valves vented")
        self.stop_ticks = self.stop_ticks + 1 if (pushing and near.any()) else 0
        if self.stop_ticks >= 10:
            links = "".join("abcdef"[i] for i in np.flatnonzero(near))
            raise RunAborted(f"the push exceeds the rig's stroke: link(s) {links} at an end stop "
                             f"for 0.1 s at t = {t:.2f} s ({sample.force_N:.1f} N on the sensor)")


class ServoSignals(NamedTuple):
    """What an estimator reads of the servo: ``sL_d``, ``sL`` (m/s, per link) and the pose ``h``.

    One tick late the estimator gets the controller's output itself (same fields); same
    tick it gets these (module docstring).
    """

    sl_d_m_per_s: np.ndarray
    sl_m_per_s: np.ndarray
    h: np.ndarray


@dataclass(frozen=True)
class LoopOutput:
    """What the block gives the record on one tick.

    ``record``: the estimator's ``/estimate`` fields; ``contact``: ``(point_m, force_N)`` of a
    valid contact estimate on the shell (``/contact``), or None.
    """

    record: dict
    contact: tuple[np.ndarray, np.ndarray] | None = None


class ComplianceLoop:
    """Fig. 6: the force estimator, the stiffness rule K(β) and Eq. 11, stepped by the session.

    Parameters
    ----------
    period_s : float
        Control period, s (the compensation's discretisation).
    estimator : Estimator or None
        ``step(sample, servo) -> dict`` of the ``/estimate`` fields, with ``servo`` the
        controller's output or :class:`ServoSignals`; a
        :class:`~pncli.compliance.contact.ContactEstimator` also gives the contact (α, β) that
        K(β) and ``/contact`` use.  None: no estimate.
    timing : ForceTiming
        When the estimate reaches Eq. 11 (default one tick late, as every experiment runs).
    stiffness : StiffnessLaw or None
        K follows each valid contact estimate's β (Eq. 13-16); None: K only as set.
    shell_radius_m : float or None
        With a contact estimator: the contact point and force are given for ``/contact``.
    guard : StrokeGuard or None
        Checked after each tick is recorded (:meth:`check`).
    """

    def __init__(self, period_s: float, estimator: Estimator | None = None, timing: ForceTiming = ForceTiming.ONE_TICK_LATE,
                 stiffness: StiffnessLaw | None = None, shell_radius_m: float | None = None,
                 guard: StrokeGuard | None = None):
        self.period_s = float(period_s)
        self.estimator = estimator
        self.timing = ForceTiming(timing)
        self.stiffness = stiffness
        self.shell_radius_m = shell_radius_m
        self.guard = guard
        self.Kinv = np.zeros((6, 6))
        self._comp = None
        self._lead = None
        self._feed = None
        self._feed_from_s = -math.inf
        # the newest estimate and the session time of the tick that made it
        self._f_m: np.ndarray | None = None
        self._f_m_t = -math.inf
        self._same_tick_out: LoopOutput | None = None   # same tick: made before the controller
        self._prev_out = None
        self._prev_rod: np.ndarray | None = None

    # -- configuration between phases ---------------------------------------------------
    def set_stiffness(self, K_xyz) -> None:
        """Fix K of Eq. 11 (``[K_x, K_y, K_z]``, N/m): ``K⁻¹ = diag{1/K_x, 1/K_y, 1/K_z, 0, 0, 0}``."""
        self.Kinv = compliance_matrix(K_xyz)

    def set_compensation(self, tfs, lead_tfs=None) -> None:
        """The display's compensation (:mod:`pncli.compliance.servo`), each as three continuous
        ``(num, den)``: ``tfs`` the servo's compliance ``γ C_s``
        (:func:`~pncli.compliance.servo.compensation_tf`), ``lead_tfs`` the lead ``ρ C_r`` on Eq. 11's
        displacement (:func:`~pncli.compliance.servo.reference_lead_tf`).  None leaves that term
        out; both None is the paper's Eq. 11: ``H_d = H_r − (1 + ρ C_r) K⁻¹ F_m + γ C_s F_m``."""
        self._comp = None if tfs is None else DiagonalBlock(tfs, self.period_s, DISCRETISATION["C_s"], "gamma C_s")
        self._lead = None if lead_tfs is None else DiagonalBlock(lead_tfs, self.period_s, DISCRETISATION["C_s"],
                                                                 "rho C_r")

    def feed(self, source, from_s: float = -math.inf) -> None:
        """What enters Eq. 11: None (position control), :data:`ESTIMATE` or a :class:`SensorForce`.

        ``from_s``: the estimate enters only if made at or after this session time (before
        it ``H_d = H_r``).
        """
        if source == ESTIMATE and self.estimator is None:
            raise ValueError("the estimate feeds Eq. 11 only with an estimator")
        self._feed = source
        self._feed_from_s = float(from_s)

    # -- one tick ---------------------------------------------------------------------
    def reference(self, t: float, sample, h_ref: np.ndarray) -> np.ndarray:
        """``H_d`` for the controller at tick time ``t`` (Eq. 11), before the stroke clamp."""
        if self.timing is ForceTiming.SAME_TICK and self.estimator is not None:
            self._same_tick_out = self._estimate(t, sample, self._same_tick_servo(sample))
        f_m = self._force(sample)
        if f_m is None:
            return h_ref
        y = self.Kinv @ f_m
        h_d = h_ref - y
        if self._lead is not None:   # the lead acts on the displacement H_d moves by, whatever moves it (F_m or K)
            h_d[:3] -= self._lead.step(y[:3])
        if self._comp is not None:
            h_d[:3] += self._comp.step(f_m[:3])
        return h_d

    def observe(self, t: float, sample, out) -> LoopOutput | None:
        """After the controller: the tick's estimate (one tick late: made now) for the record."""
        if self.estimator is None:
            return None
        if self.timing is ForceTiming.SAME_TICK:
            self._prev_out = out
            result, self._same_tick_out = self._same_tick_out, None
            return result
        return self._estimate(t, sample, out)

    def check(self, t: float, sample, out) -> None:
        """The guard's check, once the tick is recorded (:class:`RunAborted` stops the run)."""
        if self.guard is not None:
            self.guard.check(t, sample, out)

    # -- inside ---------------------------------------------------------------------------
    def _force(self, sample) -> np.ndarray | None:
        if self._feed is None:
            return None
        if isinstance(self._feed, SensorForce):
            return self._feed.f_m(sample)
        if self._f_m is None or self._f_m_t < self._feed_from_s:
            return None
        return self._f_m

    def _same_tick_servo(self, sample) -> ServoSignals:
        rod, prev, self._prev_rod = sample.rod_m, self._prev_rod, np.array(sample.rod_m, float)
        if self._prev_out is None or prev is None:   # the first tick: at rest, at home
            return ServoSignals(np.zeros(6), np.zeros(6), np.zeros(6))
        return ServoSignals(self._prev_out.sl_d_m_per_s, (rod - prev) / self.period_s, self._prev_out.h)

    def _estimate(self, t: float, sample, servo) -> LoopOutput:
        record = self.estimator.step(sample, servo)
        self._f_m, self._f_m_t = np.asarray(record["f_m"], float), t
        contact = None
        last = self.estimator.last if isinstance(self.estimator, ContactEstimator) else None
        if last is not None and last.valid:
            if self.stiffness is not None:
                self.Kinv = compliance_matrix(self.stiffness(last.beta_rad))   # Eq. 13-16, for the next tick
            if self.shell_radius_m is not None:
                u = unit_vector(last.alpha_rad, last.beta_rad)
                contact = (self.shell_radius_m * u + [0, 0, 0], -last.force_norm_N * u)
        return LoopOutput(record, contact)
