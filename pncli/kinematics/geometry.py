"""Stewart geometry: joints, inverse and forward kinematics, Jacobian (Eq. 2), compliance centre.

Frames. The *base frame* has its origin at the centre of the base joint plane (the
paper's "bottom plane", our reading; see docs/geometry.md), z up.  The hand vector
``h = [x, y, z, phi, theta, psi]`` (paper §2) is the pose of a frame fixed to the moving
platform at the compliance centre, measured from its home position: ``h = 0`` is the
home pose (every rod at mid-stroke).  Links are ordered a..f (0..5).  The link vector
``l`` holds the rod displacements, 0 at the retracted end stop, ``stroke`` at the
extended one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, least_squares

from pncli.config.schema import param
from pncli.errors import KinematicsError
from pncli.kinematics import _kernels as K

__all__ = [
    "Geometry", "LINKS", "PAPER_JTJ_DIAG", "StewartGeometry", "FKResult", "joint_layout",
    "decoupling_height", "fit_geometry_to_eq9",
]

LINKS = "abcdef"
#: Eq. 9 diagonal in SI: translations dimensionless, rotations m^2/rad^2 (paper: mm^2).
PAPER_JTJ_DIAG = np.array([0.9, 0.9, 4.2, 4.9e-3, 5.6e-3, 5.6e-3])
#: Paper §3.3: the compliance centre lies 4.6 mm above the centre of the bottom plane.
PAPER_CENTRE_HEIGHT_M = 4.6e-3


@dataclass(frozen=True)
class Geometry:
    """The joint circles of the platform (the ``[geometry]`` section of a rig file, SI)."""

    base_radius_m: float = param(unit="m", positive=True, help="radius of the base joint circle")
    base_half_spread_deg: float = param(unit="deg", min=0.0, max=59.0,
                                        help="half angle between the two base joints of a pair")
    platform_radius_m: float = param(unit="m", positive=True, help="radius of the platform joint circle")
    platform_half_spread_deg: float = param(unit="deg", min=0.0, max=59.0,
                                            help="half angle between the two platform joints of a pair")
    joint_plane_height_m: float = param(unit="m", positive=True,
                                        help="height of the platform joint plane above the base joint plane, home pose")


def joint_layout(g: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """Base joints (base frame) and platform joints (platform plane at ``z = H``, home).

    Pairs are 3-fold symmetric and mirror symmetric; link ``2k`` runs from base pair
    ``k`` to platform pair ``k``, link ``2k+1`` from base pair ``k+1``.
    """
    tb = math.radians(g.base_half_spread_deg)
    tp = math.radians(g.platform_half_spread_deg)
    base, plat = [], []
    for k in range(3):
        gk = math.radians(120.0 * k)
        for ab, ap in ((gk + tb, gk + math.pi / 3 - tp), (gk + 2 * math.pi / 3 - tb, gk + math.pi / 3 + tp)):
            base.append([g.base_radius_m * math.cos(ab), g.base_radius_m * math.sin(ab), 0.0])
            plat.append([g.platform_radius_m * math.cos(ap), g.platform_radius_m * math.sin(ap),
                         g.joint_plane_height_m])
    return np.array(base), np.array(plat)


def _jtj_at(base, plat_home, point):
    """``J^T J`` of the twist Jacobian about ``point`` (base frame), home pose."""
    d = plat_home - base
    n = d / np.linalg.norm(d, axis=1)[:, None]
    r = plat_home - point
    J = np.hstack([n, np.cross(r, n)])
    return J.T @ J


def decoupling_height(base, plat_home) -> float:
    """Height on the symmetry axis where translation and rotation decouple in ``J^T J``."""
    f = lambda z: _jtj_at(base, plat_home, np.array([0.0, 0.0, z]))[0, 4]
    zs = np.linspace(-0.5, 0.5, 201)
    vals = np.array([f(z) for z in zs])
    idx = np.where(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]
    if len(idx) == 0:
        raise KinematicsError("no decoupling point on the axis: not a symmetric geometry")
    i = idx[np.argmin(np.abs(zs[idx]))]
    return brentq(f, zs[i], zs[i + 1], xtol=1e-12)


@dataclass(frozen=True)
class FKResult:
    """Result of Newton-Raphson forward kinematics."""

    h: np.ndarray
    iterations: int
    residual_m: float
    converged: bool


class StewartGeometry:
    """Kinematics of the rig, with the hand-vector origin at the compliance centre.

    Parameters
    ----------
    g : Geometry
        Joint layout parameters.
    stroke_m : float
        Cylinder stroke; the home pose has every rod at ``stroke_m / 2``.
    """

    def __init__(self, g: Geometry, stroke_m: float):
        self.params = g
        self.stroke_m = float(stroke_m)
        base, plat_home = joint_layout(g)
        self.base_joints_m = base  # base frame
        self.centre_height_m = self.find_compliance_centre(base, plat_home)
        c = np.array([0.0, 0.0, self.centre_height_m])
        #: base joints in the home frame of the hand vector (origin at the centre, home)
        self.base = np.ascontiguousarray(base - c)
        #: platform joints in the platform frame (origin at the compliance centre)
        self.plat = np.ascontiguousarray(plat_home - c)
        L_home = np.linalg.norm(plat_home - base, axis=1)
        self.L0 = L_home - self.stroke_m / 2.0  # joint distance at zero rod displacement
        self.l_home = np.full(6, self.stroke_m / 2.0)

    # -- compliance centre ---------------------------------------------------------------
    @staticmethod
    def find_compliance_centre(base, plat_home) -> float:
        """Compliance centre (paper §3.3): the point where ``J^T J`` is (almost) diagonal.

        Searched in 3-D by least squares on the translation/rotation coupling block,
        started from the decoupling point on the symmetry axis.  Returns its height above
        the base joint plane (it lies on the axis for a symmetric layout).
        """
        z0 = decoupling_height(base, plat_home)

        def coupling(p):
            M = _jtj_at(base, plat_home, p)
            return M[:3, 3:].ravel()

        sol = least_squares(coupling, np.array([0.0, 0.0, z0]), xtol=1e-14, ftol=1e-14)
        if np.linalg.norm(sol.x[:2]) > 1e-6:
            raise KinematicsError("compliance centre off the symmetry axis; geometry not symmetric")
        return float(sol.x[2])

    # -- kinematics ----------------------------------------------------------------------
    def leg_lengths(self, h) -> np.ndarray:
        L, _, _ = K.leg_vectors(np.asarray(h, float), self.base, self.plat)
        return L

    def inverse(self, h) -> np.ndarray:
        """Analytic inverse kinematics: rod displacements ``l`` (m) at pose ``h``."""
        return self.leg_lengths(h) - self.L0

    def jacobian(self, h) -> np.ndarray:
        """Eq. 2: ``dl/dt = J(h) dh/dt`` (rows: links a..f; columns x, y, z, phi, theta, psi)."""
        return K.hand_jacobian(np.asarray(h, float), self.base, self.plat)

    def forward(self, l, h0=None, tol_m: float = 1e-9, max_iter: int = 20, strict: bool = True) -> FKResult:
        """Forward kinematics by Newton-Raphson from ``h0`` (default: home).

        Raises :class:`KinematicsError` when it does not converge to ``tol_m`` within
        ``max_iter`` iterations (unless ``strict=False``).
        """
        h0 = np.zeros(6) if h0 is None else np.asarray(h0, float)
        h, it, res, ok = K.fk_newton(np.asarray(l, float) + self.L0, h0, self.base, self.plat,
                                     tol_m, max_iter)
        if strict and not ok:
            raise KinematicsError(
                f"forward kinematics did not converge: residual {res:.3g} m after {it} iterations "
                f"(tolerance {tol_m:g} m)")
        return FKResult(h, int(it), float(res), bool(ok))

    def weight_link_forces(self, h, mass_kg: float, com_above_centre_m: float, g_m_per_s2: float) -> np.ndarray:
        """Axial link forces (N, extending positive) that carry a platform's weight at pose ``h``.

        ``f = J_t⁻ᵀ (−W_g)`` with ``W_g`` the weight's wrench about the compliance centre, the
        centre of mass ``com_above_centre_m`` above it in the platform frame.
        """
        h = np.asarray(h, float)
        _, n, r = K.leg_vectors(h, self.base, self.plat)
        Jt = K.twist_jacobian(n, r)
        c = K.rot_rpy(h[3], h[4], h[5])[:, 2] * com_above_centre_m
        Fg = np.array([0.0, 0.0, -mass_kg * g_m_per_s2])
        return np.linalg.solve(Jt.T, -np.concatenate([Fg, np.cross(c, Fg)]))

    @staticmethod
    def platform_mass_matrix(mass_kg: float, com_above_centre_m: float, inertia_kg_m2) -> np.ndarray:
        """6x6 mass matrix of the platform about the compliance centre, home pose (x, y, z, roll, pitch, yaw).

        ``[[m I, -m [c]x], [m [c]x, I_c - m [c]x [c]x]]`` with the centre of mass ``c`` above the
        centre and ``I_c`` the inertia about the centre of mass (small rotations: rates = angles').
        """
        c = np.array([0.0, 0.0, com_above_centre_m])
        cx = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
        M = np.zeros((6, 6))
        M[:3, :3] = mass_kg * np.eye(3)
        M[:3, 3:] = -mass_kg * cx
        M[3:, :3] = mass_kg * cx
        M[3:, 3:] = np.diag(np.asarray(inertia_kg_m2, float)) - mass_kg * cx @ cx
        return M

    def jtj(self, h=None) -> np.ndarray:
        J = self.jacobian(np.zeros(6) if h is None else h)
        return J.T @ J

    def in_stroke(self, h, margin_m: float = 0.0) -> bool:
        l = self.inverse(h)
        return bool(np.all(l >= margin_m) and np.all(l <= self.stroke_m - margin_m))

    def ray_limit(self, direction, margin_m: float = 0.0, s_max: float = 1.0, iterations: int = 60) -> float:
        """Largest ``s`` in ``[0, s_max]`` with ``s * direction`` inside the stroke (bisection from home)."""
        d = np.asarray(direction, float)
        lo, hi = 0.0, float(s_max)
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if self.in_stroke(d * mid, margin_m):
                lo = mid
            else:
                hi = mid
        return lo

    def axis_range(self, axis: int, margin_m: float = 0.0) -> tuple[float, float]:
        """Reachable range of one hand-vector axis alone (others 0), rods inside the stroke."""
        e = np.zeros(6)
        e[axis] = 1.0
        s_max = 0.05 if axis < 3 else 1.0
        return -self.ray_limit(-e, margin_m, s_max), self.ray_limit(e, margin_m, s_max)

    def summary(self) -> dict:
        """What ``pncli geometry`` prints: ``J^T J`` beside Eq. 9, centre, ranges (SI)."""
        M = self.jtj()
        d = np.diag(M)
        off = np.abs(M) / np.sqrt(np.outer(d, d))
        np.fill_diagonal(off, 0.0)
        names = ["x", "y", "z", "roll", "pitch", "yaw"]
        ranges = {}
        for i, nm in enumerate(names):
            lo, hi = self.axis_range(i)
            unit = "m" if i < 3 else "rad"
            ranges[nm] = {f"min_{unit}": lo, f"max_{unit}": hi}
        return {
            "jtj_diag": [float(x) for x in d],
            "paper_jtj_diag": [float(x) for x in PAPER_JTJ_DIAG],
            "jtj_rel_residual": [float(x) for x in d / PAPER_JTJ_DIAG - 1.0],
            "max_offdiag_ratio": float(off.max()),
            "compliance_center_mm": [0.0, 0.0, self.centre_height_m * 1e3],
            "compliance_center_plane": "base joint plane (centre of the bottom plane)",
            "paper_compliance_center_mm": PAPER_CENTRE_HEIGHT_M * 1e3,
            "units": "translations dimensionless, rotations m^2/rad^2 (paper Eq. 9 in mm^2)",
            "reachable_range": ranges,
            "leg_length_home_m": float(self.L0[0] + self.stroke_m / 2),
        }


def fit_geometry_to_eq9(leg_length_home_m: float = 0.070) -> tuple[Geometry, float]:
    """Least-squares fit of a symmetric layout to Eq. 9 (log error of the diagonal).

    Constraints: compliance centre 4.6 mm above the base joint plane, joint distance
    ``leg_length_home_m`` at mid-stroke.  Returns the geometry and the cost.  A
    symmetric layout cannot match Eq. 9 exactly (reconstruction notes §3).
    """

    def make(x):
        return Geometry(base_radius_m=x[0], base_half_spread_deg=math.degrees(x[2]),
                        platform_radius_m=x[1], platform_half_spread_deg=math.degrees(x[3]),
                        joint_plane_height_m=x[4])

    def res(x):
        g = make(x)
        base, plat = joint_layout(g)
        try:
            zc = decoupling_height(base, plat)
        except KinematicsError:
            return np.full(8, 10.0)
        d = np.diag(_jtj_at(base, plat, np.array([0, 0, zc])))
        L = np.linalg.norm(plat[0] - base[0])
        return np.concatenate([np.log(d / PAPER_JTJ_DIAG),
                               [(zc - PAPER_CENTRE_HEIGHT_M) / 1e-3 * 0.3,
                                (L - leg_length_home_m) / leg_length_home_m * 0.3]])

    best = None
    for guess in ((0.06, 0.04, 0.3, 0.3, 0.055), (0.05, 0.03, 0.2, 0.5, 0.06), (0.08, 0.06, 0.1, 0.1, 0.05)):
        s = least_squares(res, guess, bounds=([0.01, 0.01, 0.0, 0.0, 0.01], [0.2, 0.2, 0.9, 0.9, 0.2]),
                          xtol=1e-12, ftol=1e-12)
        if best is None or s.cost < best.cost:
            best = s
    return make(best.x), float(best.cost)
