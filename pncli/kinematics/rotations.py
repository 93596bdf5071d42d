"""The roll-pitch-yaw convention of the whole project, in one place, and small rotation helpers.

Convention: the hand vector's angles ``h[3:] = (phi, theta, psi)`` = (roll, pitch, yaw)
turn the platform by ``R = Rz(yaw) Ry(pitch) Rx(roll)``: rotations about the fixed
base axes x, then y, then z (scipy's extrinsic ``"xyz"``, :data:`RPY_SEQUENCE`).
Quaternions are ``(x, y, z, w)``, as in Foxglove, rerun and scipy.

:func:`rpy_rotation` is the definition (scipy's :class:`~scipy.spatial.transform.Rotation`).
The others compute the same thing where scipy does not serve and are tested against it
(tests/test_kinematics.py): :func:`rpy_to_quat` (arrays, for the replay and the live
view), :func:`quat_of_rpy` (one pose, plain floats: the record writer's per-tick path),
and the compiled copy :func:`pncli.kinematics._kernels.rot_rpy` (numba, for the
simulator and the controller).  The plant's right-hand side still inlines its own copy
(:func:`pncli.plant.core._rhs_body`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["RPY_SEQUENCE", "rpy_rotation", "rpy_to_matrix", "rpy_to_quat", "quat_of_rpy", "quat_to_matrix",
           "quat_from_x_to"]

#: scipy's name of the convention: extrinsic x, y, z, i.e. ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
RPY_SEQUENCE = "xyz"


def rpy_rotation(roll, pitch, yaw):
    """The rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` (angles in rad, scalars or arrays of one shape).

    Returns a :class:`scipy.spatial.transform.Rotation`.
    """
    from scipy.spatial.transform import Rotation  # scipy.spatial is slow to import; the record writer needs none
    return Rotation.from_euler(RPY_SEQUENCE, np.stack(np.broadcast_arrays(roll, pitch, yaw), axis=-1))


def rpy_to_matrix(roll, pitch, yaw) -> np.ndarray:
    """Rotation matrix ``Rz(yaw) Ry(pitch) Rx(roll)``, shape ``(3, 3)`` or ``(..., 3, 3)``."""
    return rpy_rotation(roll, pitch, yaw).as_matrix()


def _quat(cr, sr, cp, sp, cy, sy):
    """Quaternion ``(x, y, z, w)`` from the cosines and sines of the half angles (one formula for both callers)."""
    return (sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def quat_of_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """:func:`rpy_to_quat` of one pose, as plain floats (no numpy: it runs every tick).

    Raises ``ValueError`` for an infinite angle (:func:`math.cos`).
    """
    hr, hp, hy = roll * 0.5, pitch * 0.5, yaw * 0.5
    cos, sin = math.cos, math.sin
    return _quat(cos(hr), sin(hr), cos(hp), sin(hp), cos(hy), sin(hy))


def rpy_to_quat(roll, pitch, yaw) -> np.ndarray:
    """Quaternion ``(x, y, z, w)`` of ``Rz(yaw) Ry(pitch) Rx(roll)``.

    Parameters
    ----------
    roll, pitch, yaw : float or array_like
        Angles, rad (arrays broadcast; the result then has shape ``(..., 4)``).

    Returns
    -------
    ndarray, shape (4,) or (..., 4)
    """
    hr, hp, hy = np.asarray(roll) / 2, np.asarray(pitch) / 2, np.asarray(yaw) / 2
    return np.stack(_quat(np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)), axis=-1)


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrices of quaternions ``(x, y, z, w)``, shape ``(..., 3, 3)`` (normalised first)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def quat_from_x_to(v) -> np.ndarray:
    """Shortest-arc quaternion ``(x, y, z, w)`` turning ``+x`` onto the direction of ``v``.

    A zero vector gives the identity; ``v`` along ``-x`` gives a half turn about ``z``.
    """
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v)
    if n == 0.0 or not np.isfinite(n):
        return np.array([0.0, 0.0, 0.0, 1.0])
    u = v / n
    w = 1.0 + u[0]
    if w < 1e-12:
        return np.array([0.0, 0.0, 1.0, 0.0])
    q = np.array([0.0, -u[2], u[1], w])  # axis = x cross u, w = 1 + x.u
    return q / np.linalg.norm(q)
