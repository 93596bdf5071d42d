"""Layouts of the plant's state and parameter vectors, derived from declared field lists.

The numba kernels work on flat float arrays.  Their layout is declared here once, in
order, and everything else is derived from it: the offsets (:class:`X`, :class:`P`,
integer enumerations that numba folds into constants), the sizes (:data:`NX`,
:data:`NP`), the integrator's scale vector (:data:`STATE_SCALE`) and the packing of
the typed rig parameters (:func:`pack_params`).  Nothing is numbered by hand.

State vector ``x`` (SI), :data:`STATE_BLOCKS`:

========== ====== ============================================================
offset     size   quantity
========== ====== ============================================================
X.POS      3      position of the hand-vector origin (compliance centre), home frame, m
X.RPY      3      roll, pitch, yaw, rad
X.VEL      3      linear velocity of the origin, m/s
X.OMEGA    3      angular velocity, base frame, rad/s
X.MASS     6      air mass in each head chamber, kg
X.TEMP     6      air temperature in each head chamber, K
X.BRISTLE  6      LuGre bristle deflection of each piston seal, m
X.FING_S   1      finger position along its line (inward), m
X.FING_V   1      finger velocity, m/s
X.M_IN     6      cumulative mass that entered from the supply port, kg
X.M_OUT    6      cumulative mass that left through the exhaust port, kg
========== ====== ============================================================

Parameter vector ``prm``: :data:`PARAM_FIELDS`, each entry an attribute path into
:class:`~pncli.plant.params.RigParams`; ``prm[P.AREA]`` is ``rig.cylinder.area_m2``.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

__all__ = ["StateBlock", "STATE_BLOCKS", "X", "NX", "STATE_SCALE", "PARAM_FIELDS", "P", "NP",
           "pack_params"]


@dataclass(frozen=True)
class StateBlock:
    """A run of ``size`` state entries of one kind, with the integrator's typical magnitude."""

    name: str
    size: int
    unit: str
    scale: float
    doc: str


#: The state vector, in order.  ``scale`` is each entry's typical magnitude: the
#: integrator's absolute tolerance is ``rtol * scale`` (:mod:`pncli.plant.integrator`).
#: A chamber holds 2e-6 kg of air vented on the retracted stop, 5e-6 kg at home and up to
#: 1.8e-5 kg at full supply and stroke; at half duty the ports pass about 5e-7 kg a period.
#: The bristle scale is ten times its Coulomb-level deflection so that its tolerance in
#: force terms (s0 * atol) matches that of the chamber masses (docs/simulator-performance.md).
STATE_BLOCKS = (
    StateBlock("POS", 3, "m", 1e-2, "position of the hand-vector origin, home frame"),
    StateBlock("RPY", 3, "rad", 1e-1, "roll, pitch, yaw"),
    StateBlock("VEL", 3, "m/s", 1e-1, "linear velocity of the origin"),
    StateBlock("OMEGA", 3, "rad/s", 1.0, "angular velocity, base frame"),
    StateBlock("MASS", 6, "kg", 5e-6, "air mass in each head chamber"),   # 2e-6 vented .. 1.8e-5 full
    StateBlock("TEMP", 6, "K", 300.0, "air temperature in each head chamber"),
    StateBlock("BRISTLE", 6, "m", 2e-4, "LuGre bristle deflection of each piston seal"),
    StateBlock("FING_S", 1, "m", 1e-3, "finger position along its line, inward"),
    StateBlock("FING_V", 1, "m/s", 1e-1, "finger velocity"),
    StateBlock("M_IN", 6, "kg", 1e-6, "cumulative mass in from the supply port"),   # 5e-7 a period
    StateBlock("M_OUT", 6, "kg", 1e-6, "cumulative mass out through the exhaust port"),
)


def _offsets(blocks):
    out, k = [], 0
    for b in blocks:
        out.append((b.name, k))
        k += b.size
    return out, k


_X_OFFSETS, NX = _offsets(STATE_BLOCKS)
#: Offset of each state block (``x[X.MASS + i]`` is chamber ``i``'s air mass).
X = IntEnum("X", _X_OFFSETS)
X.__doc__ = "Offset of each block of the state vector (:data:`STATE_BLOCKS`)."
#: Typical magnitude of each state entry (the integrator's absolute tolerance over ``rtol``).
STATE_SCALE = np.concatenate([np.full(b.size, b.scale) for b in STATE_BLOCKS])

#: The parameter vector, in order: (name, attribute path into RigParams).
PARAM_FIELDS = (
    ("AREA", "cylinder.area_m2"),
    ("STROKE", "cylinder.stroke_m"),
    ("MROD", "cylinder.rod_piston_mass_kg"),
    ("VDEAD", "cylinder.dead_volume_m3"),
    ("WALLA", "cylinder.wall_area_m2"),
    ("HT", "chamber.heat_transfer_W_per_m2_K"),
    ("TWALL", "chamber.wall_temperature_K"),
    ("F0", "spring.preload_N"),
    ("KS", "spring.rate_N_per_m"),
    ("FC", "friction.coulomb_N"),
    ("FCP", "friction.coulomb_per_pressure_N_per_Pa"),
    ("FSR", "friction.static_to_coulomb"),
    ("VS", "friction.stribeck_velocity_m_per_s"),
    ("BV", "friction.viscous_N_s_per_m"),
    ("S0", "friction.bristle_stiffness_N_per_m"),
    ("S1", "friction.bristle_damping_N_s_per_m"),
    ("KSTOP", "end_stop.stiffness_N_per_m"),
    ("CSTOP", "end_stop.damping_N_s_per_m"),
    ("CS", "valve.supply_conductance_m3_per_s_Pa"),
    ("BS", "valve.supply_critical_ratio"),
    ("CE", "valve.exhaust_conductance_m3_per_s_Pa"),
    ("BE", "valve.exhaust_critical_ratio"),
    ("RLAM", "valve.laminar_ratio"),
    ("PS", "supply.pressure_abs_Pa"),
    ("PA", "supply.atmosphere_Pa"),
    ("TS", "supply.temperature_K"),
    ("M", "platform.mass_kg"),
    ("COMZ", "platform.com_above_centre_m"),
    ("IXX", "platform.inertia_xx_kg_m2"),
    ("IYY", "platform.inertia_yy_kg_m2"),
    ("IZZ", "platform.inertia_zz_kg_m2"),
    ("G", "platform.gravity_m_per_s2"),
    ("MF", "finger.mass_kg"),
    ("BF", "finger.damping_N_s_per_m"),
    ("KPAD", "finger.pad_stiffness_N_per_m"),
    ("K3PAD", "finger.pad_cubic_N_per_m3"),
    ("BPAD", "finger.pad_damping_N_s_per_m"),
)
#: Index of each parameter (``prm[P.AREA]``).
P = IntEnum("P", [(name, i) for i, (name, _) in enumerate(PARAM_FIELDS)])
P.__doc__ = "Index of each entry of the parameter vector (:data:`PARAM_FIELDS`)."
NP = len(PARAM_FIELDS)
_GETTERS = tuple(operator.attrgetter(path) for _, path in PARAM_FIELDS)


def pack_params(rig) -> np.ndarray:
    """Flatten :class:`~pncli.plant.params.RigParams` into the parameter vector (:data:`P`)."""
    return np.array([float(g(rig)) for g in _GETTERS])
