"""Kinematics of the pneumatic Stewart platform (paper §3.2, Eq. 2, Eq. 9)."""

from pncli.kinematics.geometry import (
    LINKS, PAPER_JTJ_DIAG, FKResult, Geometry, StewartGeometry, fit_geometry_to_eq9, joint_layout,
)

__all__ = ["LINKS", "PAPER_JTJ_DIAG", "FKResult", "Geometry", "StewartGeometry", "fit_geometry_to_eq9", "joint_layout"]
