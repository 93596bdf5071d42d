"""Forces along a cylinder's axis besides the air: LuGre seal friction and the end stops.

Both are inlined into the right-hand side (:mod:`pncli.plant.rhs`) and take its
floating-point flags.
"""

import numpy as np
from numba import njit

__all__ = ["stribeck", "lugre", "end_stop_force"]


@njit(inline="always")
def stribeck(ld, inv_vs):
    """The Stribeck factor ``exp(-(v / v_s)^2)`` of :func:`lugre` at rod velocity ``ld`` (``inv_vs = 1 / v_s``).

    Zero where it is below ``exp(-60)`` (1e-26 of the friction level), without calling
    ``exp``.  It depends on the rod velocity only, so the right-hand side evaluates it for
    all legs apart from the pressure-dependent part.
    """
    vr = ld * inv_vs
    vr2 = vr * vr
    if vr2 < 60.0:
        return np.exp(-vr2)
    return 0.0   # exp(-60) < 1e-26


@njit(inline="always")
def lugre(ld, z, p_gauge, fc0, fcp, fsr, e_str, s0, s1, bv):
    """LuGre friction of a piston seal at rod velocity ``ld`` and bristle deflection ``z``.

    Coulomb level ``fc = fc0 + fcp max(p_gauge, 0)`` (the seal is pressed by the chamber
    pressure), Stribeck curve ``g(v) = fc + (fsr fc - fc) exp(-(v / v_s)^2)`` (``e_str``
    the factor ``exp(-(v / v_s)^2)`` of :func:`stribeck`), bristles
    ``z' = v - s0 |v| z / g(v)``, force ``s0 z + s1 z' + b_v v``.

    Returns ``(dz/dt, friction force)`` (m/s, N; the force opposes extension).
    """
    fc = fc0 + fcp * max(p_gauge, 0.0)
    g = fc + (fc * fsr - fc) * e_str
    zd = ld - s0 * abs(ld) * z / g
    return zd, s0 * z + s1 * zd + bv * ld


@njit(inline="always")
def end_stop_force(l, ld, stroke, kstop, cstop):
    """End stops at rod displacement 0 and ``stroke``: a penalty spring-damper that only pushes (N)."""
    fstop = 0.0
    if l < 0.0:
        fstop = -kstop * l - cstop * ld
        if fstop < 0.0:
            fstop = 0.0
    elif l > stroke:
        fstop = -kstop * (l - stroke) - cstop * ld
        if fstop > 0.0:
            fstop = 0.0
    return fstop
