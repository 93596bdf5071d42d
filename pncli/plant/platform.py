"""The rigid platform: mass matrix, wrench, finger pad, and the pose kinematics.

The platform (mass ``M``, inertia ``I_c`` about its centre of mass ``c`` off the
hand-vector origin, gravity) is driven by the six axial leg forces through ``J^T``; the
rod masses are reflected through ``J`` (``m_r J^T J``; the ``J-dot`` terms of the rods
are neglected: rods weigh 3 % of the platform).  A finger on a fixed line presses the
shell through a pad that only pushes.

These kernels are inlined into the right-hand side (:mod:`pncli.plant.rhs`) and take
its floating-point flags (all but :func:`rotation_from_trig`); ``Rt`` is the rotation
matrix as a row-major 9-tuple, ``Jt`` an array whose rows 0-5 are those of ``J^T``
(leg ``i``: its unit vector ``n_i`` and moment arm ``r_i x n_i``).  Wrenches and
accelerations are 6-tuples (force or linear part first).
"""

from numba import njit

__all__ = ["rotation_from_trig", "inertia_about_origin", "platform_wrench", "pad_force", "factor_mass_matrix",
           "solve_factored", "rpy_rates"]


@njit(cache=True, fastmath=False)
def rotation_from_trig(cf, sf, ct, st, cp, sp):
    """``R = Rz(psi) Ry(theta) Rx(phi)`` as a row-major 9-tuple from the cosines and sines of the angles.

    The products of :func:`~pncli.kinematics._kernels.rot_rpy_into` in the same order,
    for a caller that needs the sines and cosines itself (:func:`rpy_rates`).  Not
    inlined, and its fast-math flags are set (off), so that numba does not compile it
    with its first caller's (numba inherits unset flags, and one compiled version
    serves every caller and the cache): its result is bit for bit that of ``rot_rpy``
    (tests/test_plant_kernels.py).
    """
    return (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
            sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
            -st, ct * sf, ct * cf)


@njit(inline="always")
def inertia_about_origin(Rt, M, cz, Ixx, Iyy, Izz):
    """Centre of mass ``c`` (base frame) and the inertia about the origin, ``R I_c R^T - M c c^T + M |c|^2 1``.

    Returns ``(c0, c1, c2, I00, I01, I02, I11, I12, I22)``.
    """
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = Rt
    c0, c1, c2 = R02 * cz, R12 * cz, R22 * cz
    Mcc = M * (c0 * c0 + c1 * c1 + c2 * c2)
    I00 = R00 * Ixx * R00 + R01 * Iyy * R01 + R02 * Izz * R02 - M * c0 * c0 + Mcc
    I01 = R00 * Ixx * R10 + R01 * Iyy * R11 + R02 * Izz * R12 - M * c0 * c1
    I02 = R00 * Ixx * R20 + R01 * Iyy * R21 + R02 * Izz * R22 - M * c0 * c2
    I11 = R10 * Ixx * R10 + R11 * Iyy * R11 + R12 * Izz * R12 - M * c1 * c1 + Mcc
    I12 = R10 * Ixx * R20 + R11 * Iyy * R21 + R12 * Izz * R22 - M * c1 * c2
    I22 = R20 * Ixx * R20 + R21 * Iyy * R21 + R22 * Izz * R22 - M * c2 * c2 + Mcc
    return c0, c1, c2, I00, I01, I02, I11, I12, I22


@njit(inline="always")
def platform_wrench(JF, M, g, ci, w0, w1, w2):
    """Wrench on the platform about the origin (base frame), without the finger.

    ``JF`` the leg forces through ``J^T`` (6-tuple, summed by the caller), plus gravity
    ``(0, 0, -M g)`` at the centre of mass and the bias terms ``-M w x (w x c)``,
    ``-w x (I_O w)``; ``ci`` is the tuple of :func:`inertia_about_origin`.  Returns the
    6-tuple.
    """
    c0, c1, c2, I00, I01, I02, I11, I12, I22 = ci
    W0, W1, W2, W3, W4, W5 = JF
    Fgz = -M * g
    W2 += Fgz
    W3 += c1 * Fgz
    W4 -= c0 * Fgz
    wc0 = w1 * c2 - w2 * c1
    wc1 = w2 * c0 - w0 * c2
    wc2 = w0 * c1 - w1 * c0
    W0 -= M * (w1 * wc2 - w2 * wc1)
    W1 -= M * (w2 * wc0 - w0 * wc2)
    W2 -= M * (w0 * wc1 - w1 * wc0)
    Iw0 = I00 * w0 + I01 * w1 + I02 * w2
    Iw1 = I01 * w0 + I11 * w1 + I12 * w2
    Iw2 = I02 * w0 + I12 * w1 + I22 * w2
    W3 -= w1 * Iw2 - w2 * Iw1
    W4 -= w2 * Iw0 - w0 * Iw2
    W5 -= w0 * Iw1 - w1 * Iw0
    return W0, W1, W2, W3, W4, W5


@njit(inline="always")
def pad_force(Rt, h0, h1, h2, v0, v1, v2, w0, w1, w2, fing, s_f, v_f, kpad, k3pad, bpad):
    """Force of the finger's pad on the shell (N, >= 0) and the contact point relative to the origin.

    ``fing`` (the (10,) array or its first nine entries as a tuple: the right-hand side
    passes a tuple, which carries no reference count) holds the finger's line origin (3,
    home frame), its inward unit direction ``d`` (3) and the contact point in the platform
    frame (3); ``s_f``, ``v_f``
    are the finger's position along the line and its velocity.  The pad compresses by
    ``delta = s_f - d . (h + R c_p - p_0)``; ``F = k delta + k3 delta^3 + b delta'`` while
    ``delta > 0``, clipped at zero (the pad only pushes).  Returns ``(F, rc0, rc1, rc2)``.
    """
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = Rt
    rc0 = R00 * fing[6] + R01 * fing[7] + R02 * fing[8]
    rc1 = R10 * fing[6] + R11 * fing[7] + R12 * fing[8]
    rc2 = R20 * fing[6] + R21 * fing[7] + R22 * fing[8]
    d0, d1, d2 = fing[3], fing[4], fing[5]
    s_surf = d0 * (h0 + rc0 - fing[0]) + d1 * (h1 + rc1 - fing[1]) + d2 * (h2 + rc2 - fing[2])
    vc0 = v0 + w1 * rc2 - w2 * rc1
    vc1 = v1 + w2 * rc0 - w0 * rc2
    vc2 = v2 + w0 * rc1 - w1 * rc0
    delta = s_f - s_surf
    ddelta = v_f - (d0 * vc0 + d1 * vc1 + d2 * vc2)
    fpad = 0.0
    if delta > 0.0:
        fpad = kpad * delta + k3pad * delta * delta * delta + bpad * ddelta
        if fpad < 0.0:
            fpad = 0.0
    return fpad, rc0, rc1, rc2


@njit(inline="always")
def factor_mass_matrix(Jt, mr, M, ci):
    """LDL^T factors of the mass matrix, which depends on the pose only (not on the forces).

    The mass matrix is the rigid platform's about the origin plus the rod masses
    reflected through the legs (``m_r J^T J``); it is symmetric positive definite and is
    factorised unrolled and square-root free (unit lower ``L``, six divisions).

    Returns ``(l10, l20, l21, l30, l31, l32, l40, l41, l42, l43, l50, l51, l52, l53, l54,
    id0, id1, id2, id3, id4, id5)``: the strictly lower part of the unit lower ``L``
    (``l<row><col>``) and the reciprocals of the pivots ``D``.
    """
    c0, c1, c2, I00, I01, I02, I11, I12, I22 = ci
    g00 = g10 = g11 = g20 = g21 = g22 = g30 = g31 = g32 = g33 = g40 = 0.0
    g41 = g42 = g43 = g44 = g50 = g51 = g52 = g53 = g54 = g55 = 0.0
    for i in range(6):
        j0, j1, j2, j3, j4, j5 = Jt[i, 0], Jt[i, 1], Jt[i, 2], Jt[i, 3], Jt[i, 4], Jt[i, 5]
        g00 += j0 * j0
        g10 += j1 * j0
        g11 += j1 * j1
        g20 += j2 * j0
        g21 += j2 * j1
        g22 += j2 * j2
        g30 += j3 * j0
        g31 += j3 * j1
        g32 += j3 * j2
        g33 += j3 * j3
        g40 += j4 * j0
        g41 += j4 * j1
        g42 += j4 * j2
        g43 += j4 * j3
        g44 += j4 * j4
        g50 += j5 * j0
        g51 += j5 * j1
        g52 += j5 * j2
        g53 += j5 * j3
        g54 += j5 * j4
        g55 += j5 * j5
    # lower triangle m<row><col>: the rigid platform (M 1, M [c]x, I_O) plus m_r J^T J
    m00 = M + mr * g00
    m10 = 0.0 + mr * g10
    m11 = M + mr * g11
    m20 = 0.0 + mr * g20
    m21 = 0.0 + mr * g21
    m22 = M + mr * g22
    m30 = 0.0 + mr * g30
    m31 = -M * c2 + mr * g31
    m32 = M * c1 + mr * g32
    m33 = I00 + mr * g33
    m40 = M * c2 + mr * g40
    m41 = 0.0 + mr * g41
    m42 = -M * c0 + mr * g42
    m43 = I01 + mr * g43
    m44 = I11 + mr * g44
    m50 = -M * c1 + mr * g50
    m51 = M * c0 + mr * g51
    m52 = 0.0 + mr * g52
    m53 = I02 + mr * g53
    m54 = I12 + mr * g54
    m55 = I22 + mr * g55
    # LDL^T factorisation (unit lower L, no square roots) and the two triangular solves
    d0 = m00
    id0 = 1.0 / d0
    u10 = m10
    l10 = u10 * id0
    u20 = m20
    l20 = u20 * id0
    u30 = m30
    l30 = u30 * id0
    u40 = m40
    l40 = u40 * id0
    u50 = m50
    l50 = u50 * id0
    d1 = m11 - l10 * u10
    id1 = 1.0 / d1
    u21 = m21 - l20 * u10
    l21 = u21 * id1
    u31 = m31 - l30 * u10
    l31 = u31 * id1
    u41 = m41 - l40 * u10
    l41 = u41 * id1
    u51 = m51 - l50 * u10
    l51 = u51 * id1
    d2 = m22 - l20 * u20 - l21 * u21
    id2 = 1.0 / d2
    u32 = m32 - l30 * u20 - l31 * u21
    l32 = u32 * id2
    u42 = m42 - l40 * u20 - l41 * u21
    l42 = u42 * id2
    u52 = m52 - l50 * u20 - l51 * u21
    l52 = u52 * id2
    d3 = m33 - l30 * u30 - l31 * u31 - l32 * u32
    id3 = 1.0 / d3
    u43 = m43 - l40 * u30 - l41 * u31 - l42 * u32
    l43 = u43 * id3
    u53 = m53 - l50 * u30 - l51 * u31 - l52 * u32
    l53 = u53 * id3
    d4 = m44 - l40 * u40 - l41 * u41 - l42 * u42 - l43 * u43
    id4 = 1.0 / d4
    u54 = m54 - l50 * u40 - l51 * u41 - l52 * u42 - l53 * u43
    l54 = u54 * id4
    d5 = m55 - l50 * u50 - l51 * u51 - l52 * u52 - l53 * u53 - l54 * u54
    id5 = 1.0 / d5
    return (l10, l20, l21, l30, l31, l32, l40, l41, l42, l43, l50, l51, l52, l53, l54,
            id0, id1, id2, id3, id4, id5)


@njit(inline="always")
def solve_factored(F, W):
    """Accelerations ``[v', w'] = M^-1 W`` from the factors ``F`` of :func:`factor_mass_matrix`.

    ``L y = W``, then ``D L^T a = y``; ``W`` and the result are 6-tuples.
    """
    (l10, l20, l21, l30, l31, l32, l40, l41, l42, l43, l50, l51, l52, l53, l54,
     id0, id1, id2, id3, id4, id5) = F
    y0 = W[0]
    y1 = W[1] - l10 * y0
    y2 = W[2] - l20 * y0 - l21 * y1
    y3 = W[3] - l30 * y0 - l31 * y1 - l32 * y2
    y4 = W[4] - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3
    y5 = W[5] - l50 * y0 - l51 * y1 - l52 * y2 - l53 * y3 - l54 * y4
    a5 = y5 * id5
    a4 = y4 * id4 - l54 * a5
    a3 = y3 * id3 - l43 * a4 - l53 * a5
    a2 = y2 * id2 - l32 * a3 - l42 * a4 - l52 * a5
    a1 = y1 * id1 - l21 * a2 - l31 * a3 - l41 * a4 - l51 * a5
    a0 = y0 * id0 - l10 * a1 - l20 * a2 - l30 * a3 - l40 * a4 - l50 * a5
    return a0, a1, a2, a3, a4, a5


@njit(inline="always")
def rpy_rates(ct, st, cps, sps, w0, w1, w2):
    """Roll-pitch-yaw rates from the angular velocity (base frame): ``E^-1 w`` (:func:`~pncli.kinematics._kernels.rpy_rate_matrix`).

    ``ct, st, cps, sps``: the cosine and sine of the pitch and of the yaw (those of the rotation).
    """
    phid = (cps * w0 + sps * w1) / ct
    return phid, -sps * w0 + cps * w1, w2 + st * phid
