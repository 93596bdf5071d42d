"""The right-hand side's fast kernels against the formulas they replace (pncli/plant/platform.py)."""

import math

import numpy as np

from pncli.kinematics._kernels import leg_vectors, rot_rpy, twist_jacobian
from pncli.plant.layout import P, X
from pncli.plant.platform import factor_mass_matrix, inertia_about_origin, rotation_from_trig, solve_factored
from pncli.plant.rig import SimulatedRig


def test_rotation_from_trig_is_rot_rpy_bit_for_bit():
    """The right-hand side builds R from its own sines and cosines: the same bits as kinematics' rot_rpy."""
    rng = np.random.default_rng(3)
    for phi, theta, psi in rng.uniform(-1.2, 1.2, (200, 3)):
        Rt = rotation_from_trig(math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi),
                                math.sin(psi))
        np.testing.assert_array_equal(np.array(Rt).reshape(3, 3), rot_rpy(phi, theta, psi))


def test_factored_mass_matrix_solves_the_assembled_one(rig):
    """LDL^T factors and the two triangular solves against numpy's solve of the mass matrix written out."""
    s = SimulatedRig(rig, seed=0, initial="home")
    prm = s.prm
    M, mr = prm[P.M], prm[P.MROD]
    rng = np.random.default_rng(5)
    for _ in range(20):
        h = np.concatenate([rng.uniform(-5e-3, 5e-3, 3), rng.uniform(-0.1, 0.1, 3)])
        L, n, r = leg_vectors(h, s._base, s._plat)
        Jt = np.ascontiguousarray(twist_jacobian(n, r))   # row i: n_i, r_i x n_i
        R = rot_rpy(h[3], h[4], h[5])
        ci = inertia_about_origin(tuple(R.ravel()), M, prm[P.COMZ], prm[P.IXX], prm[P.IYY], prm[P.IZZ])
        c = np.array(ci[:3])
        I_O = np.array([[ci[3], ci[4], ci[5]], [ci[4], ci[6], ci[7]], [ci[5], ci[7], ci[8]]])
        cx = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
        mass = np.block([[M * np.eye(3), -M * cx], [M * cx, I_O]]) + mr * Jt.T @ Jt
        W = rng.normal(0.0, 5.0, 6)
        a = solve_factored(factor_mass_matrix(Jt, mr, M, ci), tuple(W))
        np.testing.assert_allclose(a, np.linalg.solve(mass, W), rtol=1e-12, atol=1e-12 * np.abs(a).max())
        assert X.OMEGA == X.VEL + 3   # the right-hand side writes the six accelerations from X.VEL on
