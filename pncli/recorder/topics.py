"""The record's topics: a declarative spec, one line per field.

Every pncli topic is a flat protobuf message whose fields carry their unit in the
name.  :data:`SPEC` maps a topic to ``(message full name, [(field, type, comment)])``;
:mod:`pncli.recorder.schemas` turns it into protobuf descriptors at import time (no
``protoc`` step).  Adding a topic, or a field, is one line here.  Field numbers follow
the list order, so append new fields at the end of a message to keep old records
readable.

Types: ``"double"``, ``"repeated double"``, ``"int64"``, ``"uint32"``, ``"bool"``,
``"string"``.  The comment of a repeated field starts with its length (``"6: ..."``),
which readers use for empty topics and padding.  Arrays over the six links are in
link order a..f.

Five topics use Foxglove's well-known schemas instead (see :data:`FOXGLOVE`): ``/tf``
(``foxglove.FrameTransform``, the platform pose), ``/contact``
(``foxglove.SceneUpdate`` holding one ``ArrowPrimitive``, the finger force), ``/scene``
and ``/legs`` (``foxglove.SceneUpdate``: the rig's outlines, letters and shell, and the
legs, see :mod:`pncli.recorder.fox_scene`) and ``/events`` (``foxglove.Log``; records of
format ``pncli.record/1`` have a ``pncli.Event`` there, ``t_s`` and ``text``).
"""

from __future__ import annotations

__all__ = ["SPEC", "FOXGLOVE", "TOPICS", "FIELD_TYPES", "array_length"]

#: Field types the spec may use.
FIELD_TYPES = ("double", "repeated double", "int64", "uint32", "bool", "string")

_H6 = "x, y, z m; roll, pitch, yaw rad"

#: topic -> (protobuf message full name, [(field name, type, comment with unit)]).
SPEC: dict[str, tuple[str, list[tuple[str, str, str]]]] = {
    "/sensors": ("pncli.SensorSample", [
        ("seq", "int64", "device sample counter k"),
        ("t_s", "double", "device time of the sample, s"),
        ("rod_m", "repeated double", "6: rod displacements a..f, m"),
        ("pressure_Pa", "repeated double", "6: head-chamber pressures a..f, gauge, Pa"),
        ("force_N", "double", "evaluation force-sensor reading, N"),
        ("faults", "uint32", "device fault flags, 0 = none"),
        ("applied_seq", "int64", "seq of the last command the device applied, -1 = none"),
    ]),
    "/command": ("pncli.Command", [
        ("seq", "int64", "command sequence number (answers sample seq)"),
        ("t_s", "double", "device time the command answers, s"),
        ("duties", "repeated double", "6: PWM duty ratios a..f, 0..1"),
        ("armed", "bool", "valves enabled"),
    ]),
    "/controller": ("pncli.ControllerState", [
        ("t_s", "double", "device time, s"),
        ("h_ref", "repeated double", "6: reference hand vector, " + _H6),
        ("h_d", "repeated double", "6: desired hand vector (after the compliance model), " + _H6),
        ("h_model", "repeated double", "6: reference model output, " + _H6),
        ("h", "repeated double", "6: measured hand vector (forward kinematics), " + _H6),
        ("sl_d_m_per_s", "repeated double", "6: desired link velocities a..f, m/s"),
        ("p_cmd_Pa", "repeated double", "6: pressure commands a..f, gauge, Pa"),
        ("dob_N", "repeated double", "6: disturbance-observer link forces a..f, N"),
        ("fk_iterations", "int64", "Newton-Raphson iterations of the forward kinematics"),
        ("fk_residual_m", "double", "forward-kinematics link-length residual, m"),
    ]),
    "/estimate": ("pncli.ForceEstimate", [
        ("t_s", "double", "device time, s"),
        ("f_link_N", "repeated double", "6: estimated external link forces a..f, N"),
        ("f_m", "repeated double", "6: estimated external wrench, N, N, N, N m, N m, N m"),
        ("force_norm_N", "double", "magnitude of the estimated force, N"),
        ("alpha_rad", "double", "force direction angle alpha, rad"),
        ("beta_rad", "double", "force direction angle beta, rad"),
        ("valid", "bool", "estimate usable (contact detected, well conditioned)"),
    ]),
    "/truth/pose": ("pncli.TruthPose", [
        ("t_s", "double", "device time, s"),
        ("h", "repeated double", "6: true hand vector, " + _H6),
        ("h_dot", "repeated double", "6: true hand-vector rate, m/s and rad/s"),
    ]),
    "/truth/legs": ("pncli.TruthLegs", [
        ("t_s", "double", "device time, s"),
        ("rod_m", "repeated double", "6: true rod displacements a..f, m"),
        ("rod_velocity_m_per_s", "repeated double", "6: rod velocities a..f, m/s"),
        ("pressure_Pa", "repeated double", "6: chamber pressures a..f, gauge, Pa"),
        ("temperature_K", "repeated double", "6: chamber air temperatures a..f, K"),
        ("air_mass_kg", "repeated double", "6: chamber air masses a..f, kg"),
        ("mdot_in_kg_per_s", "repeated double", "6: mass flow in from the supply a..f, kg/s"),
        ("mdot_out_kg_per_s", "repeated double", "6: mass flow out to the exhaust a..f, kg/s"),
        ("valve_open_fraction", "repeated double", "6: valve open fraction a..f, 0..1"),
    ]),
    "/truth/external": ("pncli.TruthExternal", [
        ("t_s", "double", "device time, s"),
        ("finger_force_N", "double", "finger force magnitude, N"),
        ("contact_point_m", "repeated double", "3: contact point, base frame, m"),
        ("link_force_N", "repeated double", "6: external force along each link a..f, N"),
    ]),
}

#: Topics with a Foxglove schema: topic -> message full name.
FOXGLOVE: dict[str, str] = {
    "/tf": "foxglove.FrameTransform",
    "/contact": "foxglove.SceneUpdate",
    "/scene": "foxglove.SceneUpdate",
    "/legs": "foxglove.SceneUpdate",
    "/events": "foxglove.Log",
}

#: Every topic a :class:`~pncli.recorder.Recorder` accepts.
TOPICS: tuple[str, ...] = tuple(SPEC) + tuple(FOXGLOVE)


def array_length(comment: str) -> int | None:
    """Length declared at the start of a repeated field's comment (``"6: ..."``), or None."""
    head, sep, _ = comment.partition(":")
    return int(head) if sep and head.strip().isdigit() else None
