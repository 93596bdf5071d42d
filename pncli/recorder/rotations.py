"""Small rotation helpers shared by the writer and the replay (numpy only).

Convention (project wide): ``R = Rz(yaw) Ry(pitch) Rx(roll)``; quaternions are
``(x, y, z, w)`` as in Foxglove and rerun.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rpy_to_quat", "quat_to_matrix", "quat_from_x_to"]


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
    cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)
    return np.stack([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ], axis=-1)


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
