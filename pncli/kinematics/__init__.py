"""Kinematics of the pneumatic Stewart platform (paper §3.2, Eq. 2, Eq. 9).

:mod:`.geometry` (the joints, inverse and forward kinematics, the Jacobian), :mod:`._kernels`
(their compiled numba kernels) and :mod:`.rotations` (the project's one roll-pitch-yaw
convention).  The names below are loaded on first use, so that a module needing only
:mod:`.rotations` (the record writer) does not load numba.
"""

import importlib

__all__ = ["LINKS", "PAPER_JTJ_DIAG", "FKResult", "Geometry", "StewartGeometry", "fit_geometry_to_eq9", "joint_layout"]


def __getattr__(name):
    if name in __all__:
        value = getattr(importlib.import_module("pncli.kinematics.geometry"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
