"""Protobuf message types for every topic, generated from :data:`pncli.recorder.topics.SPEC`.

At import time each spec entry becomes a ``FileDescriptorProto`` (proto3, one file per
message, ``package pncli``), is added to a private descriptor pool, and gets a message
class from :func:`google.protobuf.message_factory.GetMessageClass`.  The serialized
``FileDescriptorSet`` of each type is what the recorder embeds as the MCAP schema
(schema encoding ``protobuf``), so any MCAP tool can decode every field without pncli.
"""

from __future__ import annotations

from dataclasses import dataclass

from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap_protobuf.schema import build_file_descriptor_set

from pncli.recorder.topics import FIELD_TYPES, FOXGLOVE, SPEC

__all__ = ["TopicType", "TYPES", "topic_type"]

_F = descriptor_pb2.FieldDescriptorProto
_TYPE = {
    "double": (_F.TYPE_DOUBLE, _F.LABEL_OPTIONAL),
    "repeated double": (_F.TYPE_DOUBLE, _F.LABEL_REPEATED),
    "int64": (_F.TYPE_INT64, _F.LABEL_OPTIONAL),
    "uint32": (_F.TYPE_UINT32, _F.LABEL_OPTIONAL),
    "bool": (_F.TYPE_BOOL, _F.LABEL_OPTIONAL),
    "string": (_F.TYPE_STRING, _F.LABEL_OPTIONAL),
}
assert set(_TYPE) == set(FIELD_TYPES)

_FOXGLOVE_CLASSES = {"foxglove.FrameTransform": FrameTransform, "foxglove.SceneUpdate": SceneUpdate,
                     "foxglove.Log": Log}


@dataclass(frozen=True)
class TopicType:
    """The message type of one topic.

    Attributes
    ----------
    topic : str
        Topic name, e.g. ``"/sensors"``.
    schema_name : str
        Protobuf full name, used as the MCAP schema name (e.g. ``"pncli.SensorSample"``).
    cls : type
        The generated protobuf message class.
    schema_data : bytes
        Serialized ``google.protobuf.FileDescriptorSet`` (the MCAP schema data).
    fields : tuple of (str, str, str)
        ``(name, type, comment)`` per field, empty for Foxglove types.
    """

    topic: str
    schema_name: str
    cls: type
    schema_data: bytes
    fields: tuple[tuple[str, str, str], ...] = ()

    @property
    def repeated(self) -> frozenset[str]:
        """Names of the repeated fields."""
        return frozenset(n for n, t, _ in self.fields if t.startswith("repeated"))


def _file_proto(full_name: str, fields) -> descriptor_pb2.FileDescriptorProto:
    package, _, name = full_name.rpartition(".")
    fp = descriptor_pb2.FileDescriptorProto(
        name=f"{package.replace('.', '/')}/{name}.proto", package=package, syntax="proto3")
    msg = fp.message_type.add(name=name)
    for number, (fname, ftype, _comment) in enumerate(fields, start=1):
        if ftype not in _TYPE:
            raise ValueError(f"{full_name}.{fname}: unknown field type {ftype!r}")
        t, label = _TYPE[ftype]
        msg.field.add(name=fname, number=number, type=t, label=label, json_name=fname)
    return fp


def _build() -> dict[str, TopicType]:
    pool = descriptor_pool.DescriptorPool()
    types: dict[str, TopicType] = {}
    for topic, (full_name, fields) in SPEC.items():
        fp = _file_proto(full_name, fields)
        pool.Add(fp)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(full_name))
        fds = descriptor_pb2.FileDescriptorSet(file=[fp])
        types[topic] = TopicType(topic, full_name, cls, fds.SerializeToString(), tuple(fields))
    for topic, full_name in FOXGLOVE.items():
        cls = _FOXGLOVE_CLASSES[full_name]
        data = build_file_descriptor_set(cls).SerializeToString()
        types[topic] = TopicType(topic, full_name, cls, data)
    return types


#: topic -> :class:`TopicType`, built once at import.
TYPES: dict[str, TopicType] = _build()


def topic_type(topic: str) -> TopicType:
    """The :class:`TopicType` of ``topic``.

    Raises
    ------
    ValueError
        If ``topic`` is not in :data:`pncli.recorder.topics.TOPICS`.
    """
    try:
        return TYPES[topic]
    except KeyError:
        raise ValueError(f"unknown topic {topic!r}; known: {', '.join(TYPES)}") from None
