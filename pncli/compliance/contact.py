"""Which finger pushes, and how hard: Eq. 5, 7, 8 from the per-link force estimates.

Sign convention.  ``f_e`` is positive when it compresses a link (Table 1: ``f_e`` opposes
the piston).  By virtual work the wrench the finger applies to the platform is
``W = −Jᵀ f_e``; Eq. 5's ``f_m = Jᵀ f_e = −W`` therefore points *outward*, from the centre
toward the contact point, when the finger pushes inward along the shell normal.  So Eq. 8
with ``atan2`` gives the contact point directly: ``α = atan2(f_my, f_mx)``,
``β = atan2(f_mz, sqrt(f_mx² + f_my²))`` (reconstruction notes §4, the "negated applied
force").  Eq. 7: ``f = [f_mx, f_my, f_mz]``; the moment is ~0 at the compliance centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pncli.kinematics import _kernels as K

__all__ = ["ContactEstimate", "ContactEstimator", "contact_from_wrench"]


@dataclass
class ContactEstimate:
    f_link_N: np.ndarray
    f_m: np.ndarray
    force_norm_N: float
    alpha_rad: float
    beta_rad: float
    valid: bool

    def as_record(self) -> dict:
        return {"f_link_N": self.f_link_N, "f_m": self.f_m, "force_norm_N": self.force_norm_N,
                "alpha_rad": self.alpha_rad, "beta_rad": self.beta_rad, "valid": self.valid}


def contact_from_wrench(f_m: np.ndarray) -> tuple[float, float, float]:
    """Eq. 7-8: ``|f|``, α, β from the first three elements of ``f_m``."""
    fx, fy, fz = float(f_m[0]), float(f_m[1]), float(f_m[2])
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    return norm, math.atan2(fy, fx), math.atan2(fz, math.hypot(fx, fy))


class ContactEstimator:
    """Per-sample contact estimate with a tare and the paper's 2 N threshold.

    Parameters
    ----------
    geometry : StewartGeometry
    link_forces : callable
        ``link_forces(sample, control_output) -> (6,)`` the Eq. 3 estimate of the
        external force on each link (N, compressive positive), before the tare.
    threshold_N : float
        The contact point is estimated only while ``|f|`` exceeds it (paper §4.3: 2 N).
    """

    def __init__(self, geometry, link_forces, threshold_N: float = 2.0):
        self.geo = geometry
        self.link_forces = link_forces
        self.threshold_N = float(threshold_N)
        self.tare = np.zeros(6)
        self._tare_acc = []
        self.taring = False
        self.tared = False
        self.last: ContactEstimate | None = None
        self.last_valid: ContactEstimate | None = None

    def start_tare(self) -> None:
        """Average the raw link estimates from now (static load, before contact)."""
        self.taring = True
        self._tare_acc = []

    def end_tare(self) -> None:
        if self._tare_acc:
            self.tare = np.mean(self._tare_acc, axis=0)
        self.taring = False
        self.tared = True

    def step(self, sample, out) -> dict:
        raw = np.asarray(self.link_forces(sample, out), float)
        if self.taring:
            self._tare_acc.append(raw.copy())
        f_e = raw - self.tare
        J = K.hand_jacobian(out.h, self.geo.base, self.geo.plat)
        f_m = J.T @ f_e                                          # Eq. 5
        norm, a, b = contact_from_wrench(f_m)                    # Eq. 7, 8
        valid = self.tared and norm > self.threshold_N
        est = ContactEstimate(f_e, f_m, norm, a if valid else math.nan, b if valid else math.nan, valid)
        self.last = est
        if valid:
            self.last_valid = est
        return est.as_record()
