"""Numba kernels of the Stewart kinematics, shared by the plant and the controller.

One implementation serves both: the simulated rig calls them inside its integrator,
the controller calls them every sample for Newton-Raphson forward kinematics (and the
record writer :func:`platform_joints_into` for the legs it draws).
Conventions: pose ``h = [x, y, z, phi, theta, psi]`` of the hand-vector origin (the
compliance centre) in the base frame, metres and radians; roll-pitch-yaw with
``R = Rz(psi) @ Ry(theta) @ Rx(phi)``.
"""

import numpy as np
from numba import njit

__all__ = [
    "rot_rpy",
    "rot_rpy_into",
    "leg_vectors_into",
    "platform_joints_into",
    "twist_jacobian_into",
    "rpy_rate_matrix",
    "rpy_from_rot",
    "leg_vectors",
    "twist_jacobian",
    "hand_jacobian",
    "fk_newton",
    "solve_pivoted",
]


@njit(cache=True)
def rot_rpy(phi, theta, psi):
    """Rotation matrix of roll-pitch-yaw angles, ``Rz(psi) Ry(theta) Rx(phi)``.

    The compiled copy of :func:`pncli.kinematics.rotations.rpy_to_matrix` (the project's one
    convention), tested against it in tests/test_kinematics.py.
    """
    R = np.empty((3, 3))
    rot_rpy_into(phi, theta, psi, R)
    return R


@njit(cache=True)
def rot_rpy_into(phi, theta, psi, R):
    """In-place :func:`rot_rpy` (no allocation; for the integrator's inner loop)."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    R[0, 0] = cp * ct
    R[0, 1] = cp * st * sf - sp * cf
    R[0, 2] = cp * st * cf + sp * sf
    R[1, 0] = sp * ct
    R[1, 1] = sp * st * sf + cp * cf
    R[1, 2] = sp * st * cf - cp * sf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf


@njit(cache=True)
def rpy_rate_matrix(phi, theta, psi):
    """``E`` with ``omega_world = E @ [phi_dot, theta_dot, psi_dot]``."""
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    E = np.zeros((3, 3))
    E[0, 0] = cp * ct
    E[0, 1] = -sp
    E[1, 0] = sp * ct
    E[1, 1] = cp
    E[2, 0] = -st
    E[2, 2] = 1.0
    return E


@njit(cache=True)
def rpy_from_rot(R):
    """Roll-pitch-yaw angles of a rotation matrix (inverse of :func:`rot_rpy`)."""
    theta = -np.arcsin(min(1.0, max(-1.0, R[2, 0])))
    phi = np.arctan2(R[2, 1], R[2, 2])
    psi = np.arctan2(R[1, 0], R[0, 0])
    return phi, theta, psi


@njit(cache=True)
def leg_vectors(h, base, plat):
    """Leg lengths, unit vectors and moment arms at pose ``h``.

    Parameters
    ----------
    h : (6,) pose; base : (6, 3) base joints (base frame); plat : (6, 3) platform joints
        (platform frame, relative to the hand-vector origin).

    Returns
    -------
    L : (6,) joint-to-joint lengths, n : (6, 3) unit vectors base -> platform,
    r : (6, 3) platform joints relative to the origin, in the base frame.
    """
    L = np.empty(6)
    n = np.empty((6, 3))
    r = np.empty((6, 3))
    R = np.empty((3, 3))
    leg_vectors_into(h, base, plat, R, L, n, r)
    return L, n, r


@njit(cache=True)
def leg_vectors_into(h, base, plat, R, L, n, r):
    """In-place :func:`leg_vectors`; also fills the rotation matrix ``R``."""
    rot_rpy_into(h[3], h[4], h[5], R)
    for i in range(6):
        for a in range(3):
            r[i, a] = R[a, 0] * plat[i, 0] + R[a, 1] * plat[i, 1] + R[a, 2] * plat[i, 2]
        dx = h[0] + r[i, 0] - base[i, 0]
        dy = h[1] + r[i, 1] - base[i, 1]
        dz = h[2] + r[i, 2] - base[i, 2]
        Li = np.sqrt(dx * dx + dy * dy + dz * dz)
        L[i] = Li
        n[i, 0] = dx / Li
        n[i, 1] = dy / Li
        n[i, 2] = dz / Li


@njit(cache=True, nogil=True)
def platform_joints_into(H, plat, z_offset, out):
    """``out[q]`` (6, 3): the platform joints ``plat`` (6, 3, platform frame) in the base frame at
    each pose ``H[q]`` (m, 6), the origin raised by ``z_offset`` (m), pose by pose (a pose's joints
    do not depend on the poses beside it)."""
    R = np.empty((3, 3))
    for q in range(H.shape[0]):
        rot_rpy_into(H[q, 3], H[q, 4], H[q, 5], R)
        t0, t1, t2 = H[q, 0], H[q, 1], H[q, 2] + z_offset
        for i in range(6):
            p0, p1, p2 = plat[i, 0], plat[i, 1], plat[i, 2]
            out[q, i, 0] = R[0, 0] * p0 + R[0, 1] * p1 + R[0, 2] * p2 + t0
            out[q, i, 1] = R[1, 0] * p0 + R[1, 1] * p1 + R[1, 2] * p2 + t1
            out[q, i, 2] = R[2, 0] * p0 + R[2, 1] * p1 + R[2, 2] * p2 + t2


@njit(cache=True)
def twist_jacobian(n, r):
    """Rows ``[n_i, r_i x n_i]``: ``l_dot = J_t @ [v, omega_world]``."""
    J = np.empty((6, 6))
    twist_jacobian_into(n, r, J)
    return J


@njit(cache=True)
def twist_jacobian_into(n, r, J):
    """In-place :func:`twist_jacobian`."""
    for i in range(6):
        J[i, 0] = n[i, 0]
        J[i, 1] = n[i, 1]
        J[i, 2] = n[i, 2]
        J[i, 3] = r[i, 1] * n[i, 2] - r[i, 2] * n[i, 1]
        J[i, 4] = r[i, 2] * n[i, 0] - r[i, 0] * n[i, 2]
        J[i, 5] = r[i, 0] * n[i, 1] - r[i, 1] * n[i, 0]


@njit(cache=True)
def hand_jacobian(h, base, plat):
    """Eq. 2: ``dl/dt = J(h) dh/dt`` with ``dh/dt`` in roll-pitch-yaw rates."""
    L, n, r = leg_vectors(h, base, plat)
    Jt = twist_jacobian(n, r)
    E = rpy_rate_matrix(h[3], h[4], h[5])
    J = np.empty((6, 6))
    for i in range(6):
        for j in range(3):
            J[i, j] = Jt[i, j]
        for j in range(3):
            J[i, 3 + j] = Jt[i, 3] * E[0, j] + Jt[i, 4] * E[1, j] + Jt[i, 5] * E[2, j]
    return J


@njit(cache=True)
def solve_pivoted(A, b):
    """Solve ``A x = b`` for a small dense ``A`` by Gaussian elimination with partial pivoting.

    Written out (not ``np.linalg.solve``) because a 6x6 system needs no LAPACK, and numba
    compiles the LAPACK binding slowly (seconds on a cold cache).  ``A`` and ``b`` are
    not modified.  Returns ``(x, ok)``; ``ok`` is False when a pivot is zero or not a
    number (singular or non-finite ``A``), and ``x`` is then meaningless.
    """
    n = b.shape[0]
    M = A.copy()
    x = b.copy()
    for k in range(n):
        p = k
        big = abs(M[k, k])
        for i in range(k + 1, n):
            a = abs(M[i, k])
            if a > big:
                big = a
                p = i
        if not big > 0.0:
            return x, False
        if p != k:
            for j in range(k, n):
                t = M[k, j]
                M[k, j] = M[p, j]
                M[p, j] = t
            t = x[k]
            x[k] = x[p]
            x[p] = t
        inv = 1.0 / M[k, k]
        for i in range(k + 1, n):
            f = M[i, k] * inv
            if f != 0.0:
                for j in range(k + 1, n):
                    M[i, j] -= f * M[k, j]
                x[i] -= f * x[k]
    for k in range(n - 1, -1, -1):
        s = x[k]
        for j in range(k + 1, n):
            s -= M[k, j] * x[j]
        x[k] = s / M[k, k]
    return x, True


@njit(cache=True)
def fk_newton(L_target, h0, base, plat, tol, max_iter):
    """Newton-Raphson forward kinematics (the paper's §3.2 "convergence calculation").

    Solves ``IK(h) = L_target`` from the guess ``h0``; each step solves ``J dh = err``
    with :func:`solve_pivoted`.  A singular Jacobian ends the iteration unconverged.

    Returns
    -------
    h : (6,) pose, iterations : int, residual : float (max |IK(h) - L_target|, m),
    converged : bool
    """
    h = h0.copy()
    resid = 1e30
    err = np.empty(6)
    for it in range(max_iter + 1):
        L, n, r = leg_vectors(h, base, plat)
        resid = 0.0
        for k in range(6):   # written out: numpy array expressions cost compile time
            err[k] = L[k] - L_target[k]
            if not abs(err[k]) <= resid:   # a NaN makes the residual NaN, as np.max does
                resid = abs(err[k])
        if resid < tol:
            return h, it, resid, True
        if it == max_iter:
            break
        J = hand_jacobian(h, base, plat)
        dh, ok = solve_pivoted(J, err)
        if not ok:
            return h, it, resid, False
        for k in range(6):
            h[k] -= dh[k]
    return h, max_iter, resid, False
