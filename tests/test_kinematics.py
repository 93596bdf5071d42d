"""Kinematics: IK/FK round trip, Jacobian against finite differences, Eq. 9, the centre."""

import numpy as np
import pytest

from pncli.errors import KinematicsError
from pncli.kinematics import PAPER_JTJ_DIAG


def random_poses(geometry, rng, n):
    """Poses with every rod inside the stroke (rejection sampling)."""
    out = []
    scale = np.array([6e-3, 6e-3, 5e-3, 0.08, 0.08, 0.1])
    while len(out) < n:
        h = rng.uniform(-1, 1, 6) * scale
        if geometry.in_stroke(h):
            out.append(h)
    return np.array(out)


def test_ik_fk_round_trip_1000_poses(geometry, rng):
    poses = random_poses(geometry, rng, 1000)
    worst_pose, worst_len = 0.0, 0.0
    for h in poses:
        l = geometry.inverse(h)
        fk = geometry.forward(l, h0=np.zeros(6), tol_m=1e-12, max_iter=30)
        assert fk.converged
        worst_pose = max(worst_pose, np.max(np.abs(fk.h - h)))
        worst_len = max(worst_len, np.max(np.abs(geometry.inverse(fk.h) - l)))
    assert worst_pose < 1e-9
    assert worst_len < 1e-11


def test_jacobian_matches_finite_differences(geometry, rng):
    for h in random_poses(geometry, rng, 50):
        J = geometry.jacobian(h)
        eps = 1e-7
        Jfd = np.empty((6, 6))
        for k in range(6):
            e = np.zeros(6)
            e[k] = eps
            Jfd[:, k] = (geometry.inverse(h + e) - geometry.inverse(h - e)) / (2 * eps)
        np.testing.assert_allclose(J, Jfd, rtol=1e-6, atol=1e-9)


def test_fk_reports_non_convergence(geometry):
    l = np.array([0.08, -0.05, 0.08, -0.05, 0.08, -0.05])  # far outside the workspace
    with pytest.raises(KinematicsError, match="did not converge"):
        geometry.forward(l, max_iter=2, tol_m=1e-12)
    res = geometry.forward(l, max_iter=2, tol_m=1e-12, strict=False)
    assert not res.converged and res.iterations == 2 and res.residual_m > 1e-12


def test_eq9_and_compliance_centre(geometry):
    s = geometry.summary()
    rel = np.array(s["jtj_diag"]) / PAPER_JTJ_DIAG - 1
    assert np.all(np.abs(rel) < 0.15), rel
    assert s["max_offdiag_ratio"] < 0.01
    assert abs(s["compliance_center_mm"][2] - 4.6) < 0.3


def test_compliance_centre_is_where_coupling_vanishes(geometry):
    """Away from the centre the translation/rotation coupling of J^T J grows."""
    M0 = geometry.jtj()
    base = geometry.base
    plat = geometry.plat
    from pncli.kinematics.geometry import _jtj_at
    home_plat = plat  # platform frame == home frame at h = 0
    for dz in (-5e-3, 5e-3):
        M = _jtj_at(base, home_plat, np.array([0, 0, dz]))
        assert np.abs(M[:3, 3:]).max() > 100 * np.abs(M0[:3, 3:]).max() + 1e-6


def test_fit_reproduces_the_stored_geometry(geometry):
    from pncli.kinematics import StewartGeometry, fit_geometry_to_eq9
    g, cost = fit_geometry_to_eq9()
    refit = StewartGeometry(g, geometry.stroke_m)
    np.testing.assert_allclose(np.diag(refit.jtj()), np.diag(geometry.jtj()), rtol=1e-3)


def test_one_rpy_convention_kernel_quaternions_and_scipy_agree():
    """Rz(yaw) Ry(pitch) Rx(roll): scipy's definition, the numba kernel and the quaternion helpers agree."""
    from scipy.spatial.transform import Rotation

    from pncli.kinematics._kernels import rot_rpy
    from pncli.kinematics.rotations import quat_of_rpy, quat_to_matrix, rpy_to_matrix, rpy_to_quat

    def elementary(axis, a):
        c, s = np.cos(a), np.sin(a)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        R = np.eye(3)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return R

    rng = np.random.default_rng(3)
    angles = rng.uniform(-np.pi, np.pi, (200, 3))
    for roll, pitch, yaw in angles:
        R = elementary(2, yaw) @ elementary(1, pitch) @ elementary(0, roll)
        np.testing.assert_allclose(rpy_to_matrix(roll, pitch, yaw), R, atol=1e-14)
        np.testing.assert_allclose(rot_rpy(roll, pitch, yaw), R, atol=1e-14)
        q = rpy_to_quat(roll, pitch, yaw)
        assert tuple(q) == pytest.approx(quat_of_rpy(roll, pitch, yaw), abs=1e-15)
        np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-14)
        q_ref = Rotation.from_matrix(R).as_quat()
        np.testing.assert_allclose(q * np.sign(q[3]), q_ref * np.sign(q_ref[3]), atol=1e-14)
    np.testing.assert_allclose(rpy_to_matrix(*angles.T), [rot_rpy(*a) for a in angles], atol=1e-14)
    np.testing.assert_allclose(rpy_to_quat(*angles.T)[7], rpy_to_quat(*angles[7]), atol=0)


def test_platform_joints_of_many_poses_are_rotated_and_raised(geometry, rng):
    """platform_joints_into (the record writer's /legs): R(h) p + h[:3], raised by the offset, per pose."""
    from pncli.kinematics._kernels import platform_joints_into
    from pncli.kinematics.rotations import rpy_to_matrix

    H = rng.normal(scale=[0.005, 0.005, 0.005, 0.1, 0.1, 0.1], size=(50, 6))
    out = np.empty((50, 6, 3))
    platform_joints_into(H, geometry.plat, 0.0046, out)
    R = rpy_to_matrix(H[:, 3], H[:, 4], H[:, 5])
    want = np.einsum("qab,ib->qia", R, geometry.plat) + (H[:, None, :3] + [0.0, 0.0, 0.0046])
    np.testing.assert_allclose(out, want, atol=1e-15)
    one = np.empty((1, 6, 3))
    platform_joints_into(H[7:8], geometry.plat, 0.0046, one)
    np.testing.assert_array_equal(one[0], out[7])   # a pose's joints do not depend on the others'


def test_pivoted_solve_matches_lapack_and_flags_singular(geometry, rng):
    """The 6x6 solve of the Newton step (no LAPACK) against numpy's, on the Jacobians it meets."""
    from pncli.kinematics import _kernels as K

    for h in random_poses(geometry, rng, 50):
        J = K.hand_jacobian(h, geometry.base, geometry.plat)
        b = rng.normal(size=6)
        x, ok = K.solve_pivoted(J, b)
        assert ok
        np.testing.assert_allclose(x, np.linalg.solve(J, b), rtol=1e-10, atol=1e-12)
    # a zero leading entry needs the row swap
    A = np.array([[0.0, 2.0], [3.0, 1.0]])
    x, ok = K.solve_pivoted(A, np.array([4.0, 5.0]))
    assert ok and np.allclose(A @ x, [4.0, 5.0])
    assert not K.solve_pivoted(np.ones((6, 6)), np.ones(6))[1]
    assert not K.solve_pivoted(np.full((6, 6), np.nan), np.ones(6))[1]
