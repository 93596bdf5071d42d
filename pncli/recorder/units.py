"""Column names with units for a record's tables: ``h_0`` -> ``h_x_m``, ``rod_m_2`` -> ``rod_c_m``.

The reader's tables keep the record's own field names (``rod_m_0..5``, ``h_0..5``);
:func:`named` renames the array columns after what each element is and puts the unit
last, and gives each column's unit (SI; ``1`` for a pure number):

- hand vectors (``h``, ``h_ref``, ``h_d``, ``h_model``): ``_x_m .. _z_m``,
  ``_roll_rad .. _yaw_rad``; their rate ``h_dot``: ``_x_m_per_s .. _yaw_rad_per_s``;
- the wrench ``f_m``: ``f_m_fx_N .. f_m_fz_N``, ``f_m_mx_N_m .. f_m_mz_N_m``;
- arrays over the links: the link letter ``a..f`` before the unit (``pressure_a_Pa``);
- 3-vectors (``contact_point_m``, ``/contact`` ``point_m``, ``force_N``): ``_x``, ``_y``, ``_z``;
- ``/tf``: ``translation_x_m``; scalars keep their names (their unit is already their suffix).

Used by ``pncli export`` (CSV column names, Parquet column names plus a ``unit`` field
attribute) and by ``pncli replay`` (plot titles).
"""

from __future__ import annotations

import re

import pandas as pd

__all__ = ["HAND", "LINKS", "split_unit", "element_names", "named", "unit_of"]

HAND = ("x", "y", "z", "roll", "pitch", "yaw")
LINKS = "abcdef"
_XYZ = ("x", "y", "z")
#: Unit suffixes of field names, longest first.
_UNITS = ("m_per_s", "kg_per_s", "N_per_m", "N_m", "Pa", "N", "m", "rad", "K", "kg", "s")
_HAND_FIELDS = {"h", "h_ref", "h_d", "h_model"}


def split_unit(name: str) -> tuple[str, str]:
    """``"rod_velocity_m_per_s"`` -> ``("rod_velocity", "m_per_s")``; no unit suffix -> ``(name, "1")``."""
    for u in _UNITS:
        if name.endswith("_" + u) and len(name) > len(u) + 1:
            return name[: -len(u) - 1], u
    return name, "1"


def element_names(topic: str, field: str, k: int) -> list[tuple[str, str]] | None:
    """``(column name, unit)`` of the ``k`` elements of array ``field`` on ``topic``, or None."""
    if field in _HAND_FIELDS and k == 6:
        return [(f"{field}_{c}_{'m' if i < 3 else 'rad'}", "m" if i < 3 else "rad") for i, c in enumerate(HAND)]
    if field == "h_dot" and k == 6:
        return [(f"h_dot_{c}_{u}", u) for i, c in enumerate(HAND) for u in ["m_per_s" if i < 3 else "rad_per_s"]]
    if field == "f_m" and k == 6:
        return [(f"f_m_f{c}_N", "N") for c in _XYZ] + [(f"f_m_m{c}_N_m", "N_m") for c in _XYZ]
    base, unit = split_unit(field)
    if k == 6:
        return [(f"{base}_{c}" + ("" if unit == "1" else f"_{unit}"), unit) for c in LINKS]
    if k == 3:
        return [(f"{base}_{c}" + ("" if unit == "1" else f"_{unit}"), unit) for c in _XYZ]
    return None


def unit_of(topic: str, column: str) -> str:
    """Unit of a scalar column of the reader's table."""
    if topic == "/tf":
        if column.startswith("translation_"):
            return "m"
        if column.startswith("rotation_"):
            return "1"
    if column in ("seq", "applied_seq", "faults", "fk_iterations", "valid", "armed", "text", "level",
                  "name", "parent_frame_id", "child_frame_id"):
        return "1"
    return split_unit(column)[1]


def named(topic: str, df: pd.DataFrame) -> tuple[pd.DataFrame, dict[str, str]]:
    """``df`` (a reader table of ``topic``) with element-named columns, and column -> unit.

    Columns are renamed only when a whole array ``f_0 .. f_{k-1}`` is present; the
    values are not changed.
    """
    groups: dict[str, list[tuple[int, str]]] = {}
    for c in df.columns:
        m = re.match(r"^(.*)_(\d+)$", c)
        if m:
            groups.setdefault(m.group(1), []).append((int(m.group(2)), c))
    rename, units = {}, {}
    for field, cols in groups.items():
        cols.sort()
        if [i for i, _ in cols] != list(range(len(cols))):
            continue
        names = element_names(topic, field, len(cols))
        if names is None:
            continue
        for (_, c), (new, u) in zip(cols, names):
            rename[c], units[new] = new, u
    if topic == "/tf":
        rename.update({f"translation_{c}": f"translation_{c}_m" for c in _XYZ if f"translation_{c}" in df.columns})
    out = df.rename(columns=rename)
    for c in out.columns:
        if c not in units:
            units[c] = "m" if c.startswith("translation_") and c.endswith("_m") else unit_of(topic, c)
    return out, units
