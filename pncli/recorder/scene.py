"""The rig as geometry for a 3-D view: joints, platform pose over time, legs, shell.

Pure numpy, no viewer: :mod:`pncli.recorder.replay` draws what this computes.
Geometry comes from the record's ``geometry`` metadata record (``base_joints_m``
6x3 in the base frame, ``platform_joints_m`` 6x3 in the platform frame relative to
the compliance centre, ``centre_height_m``, ``shell_radius_m``, optional
``shell_centre_m`` in the platform frame, default the compliance centre).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pncli.kinematics.rotations import quat_to_matrix, rpy_to_quat

__all__ = ["Geometry", "PoseTrack", "geometry_from_metadata", "pose_track", "leg_segments",
           "hemisphere_wire"]


@dataclass(frozen=True)
class Geometry:
    """Rig geometry for drawing (SI units)."""

    base_joints_m: np.ndarray      # (6, 3), base frame
    platform_joints_m: np.ndarray  # (6, 3), platform frame, relative to the compliance centre
    centre_height_m: float
    shell_radius_m: float
    shell_centre_m: np.ndarray     # (3,), platform frame


@dataclass(frozen=True)
class PoseTrack:
    """Platform pose over time: ``base`` -> ``platform`` frame.

    Attributes
    ----------
    t_s : (n,) ndarray
    translation_m : (n, 3) ndarray
        Platform frame origin (the compliance centre) in the base frame.
    quat_xyzw : (n, 4) ndarray
    source : str
        The topic the poses came from.
    """

    t_s: np.ndarray
    translation_m: np.ndarray
    quat_xyzw: np.ndarray
    source: str


def geometry_from_metadata(meta: dict) -> Geometry | None:
    """Geometry from a record's metadata records, or None when it has none usable."""
    g = meta.get("geometry") or {}
    try:
        base = np.asarray(g["base_joints_m"], dtype=float).reshape(6, 3)
        plat = np.asarray(g["platform_joints_m"], dtype=float).reshape(6, 3)
    except (KeyError, ValueError, TypeError):
        return None
    centre = float(g.get("centre_height_m", 0.0) or 0.0)
    radius = g.get("shell_radius_m")
    if radius is None:
        radius = 1.1 * float(np.max(np.linalg.norm(plat[:, :2], axis=1)))
    sc = np.asarray(g.get("shell_centre_m", [0.0, 0.0, 0.0]), dtype=float).reshape(3)
    return Geometry(base, plat, centre, float(radius), sc)


def pose_track(rd, centre_height_m: float = 0.0) -> PoseTrack | None:
    """The platform poses of a record: ``/tf``, else ``/controller`` ``h``, else ``/truth/pose`` ``h``."""
    if rd.message_count("/tf"):
        df = rd.table("/tf")
        tr = df[["translation_x", "translation_y", "translation_z"]].to_numpy(float)
        q = df[["rotation_x", "rotation_y", "rotation_z", "rotation_w"]].to_numpy(float)
        return PoseTrack(df["t_s"].to_numpy(float), tr, q, "/tf")
    for topic in ("/controller", "/truth/pose"):
        if rd.message_count(topic):
            h = rd.array(topic, "h")
            if h.shape[1] >= 6:
                tr = h[:, :3] + np.array([0.0, 0.0, centre_height_m])
                return PoseTrack(rd.table(topic)["t_s"].to_numpy(float), tr,
                                 rpy_to_quat(h[:, 3], h[:, 4], h[:, 5]), topic)
    return None


def leg_segments(geom: Geometry, track: PoseTrack) -> np.ndarray:
    """Leg line segments over time, shape ``(n, 6, 2, 3)``: base joint -> platform joint (base frame)."""
    R = quat_to_matrix(track.quat_xyzw)                      # (n, 3, 3)
    top = np.einsum("nij,kj->nki", R, geom.platform_joints_m) + track.translation_m[:, None, :]
    bottom = np.broadcast_to(geom.base_joints_m, top.shape)
    return np.stack([bottom, top], axis=2)


def hemisphere_wire(radius: float, centre=(0.0, 0.0, 0.0), meridians: int = 12,
                    parallels: int = 5, points: int = 33) -> list[np.ndarray]:
    """Line strips of a wire hemisphere (``z >= 0`` side) of ``radius`` about ``centre``.

    Returns
    -------
    list of (m, 3) ndarray
        ``parallels`` circles (including the rim) and ``meridians`` half circles.
    """
    c = np.asarray(centre, dtype=float)
    strips = []
    phi = np.linspace(0.0, 2 * np.pi, points)
    for k in range(parallels):
        el = (np.pi / 2) * k / parallels
        r, z = radius * np.cos(el), radius * np.sin(el)
        strips.append(c + np.stack([r * np.cos(phi), r * np.sin(phi), np.full_like(phi, z)], -1))
    el = np.linspace(0.0, np.pi / 2, points // 2 + 1)
    for k in range(meridians):
        az = 2 * np.pi * k / meridians
        strips.append(c + np.stack([radius * np.cos(el) * np.cos(az),
                                    radius * np.cos(el) * np.sin(az), radius * np.sin(el)], -1))
    return strips
