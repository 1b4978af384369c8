"""What a cfswarm recording holds: topics, schema names and the schemas themselves.

Foxglove's protobuf schemas are used where one fits (Foxglove and Rerun decode them natively;
both recognise a schema only by its exact name), JSON with a JSON Schema for cfswarm's own
messages. Every log time is integer nanoseconds on the station's monotonic clock; metadata
``cfswarm`` maps it to UTC (``start_clock_ns`` ↔ ``start_wall_ns``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from typing import Any

from foxglove_schemas_protobuf import (
    FrameTransforms_pb2,
    Grid_pb2,
    Log_pb2,
    PoseInFrame_pb2,
    SceneUpdate_pb2,
)

# types-protobuf is not a dependency: without it google.protobuf is untyped
from google.protobuf import descriptor_pb2  # type: ignore[import-untyped, unused-ignore]
from google.protobuf.descriptor import (  # type: ignore[import-untyped, unused-ignore]
    FileDescriptor,
)
from google.protobuf.message import Message  # type: ignore[import-untyped, unused-ignore]

FORMAT_VERSION = "2"
"""Bumped when a schema changes incompatibly (metadata ``cfswarm.format``)."""
LIBRARY_PREFIX = "cfswarm"
"""Every cfswarm recording's MCAP header library starts with this."""
WORLD_FRAME = "world"
"""The frame_id of every Foxglove message: the arena frame (metres, Z up)."""

# --- topics ------------------------------------------------------------------------------------

MOCAP_TOPIC = "/mocap/frames"
TRACKING_TOPIC = "/mocap/tracking"
TF_TOPIC = "/tf"
EVENTS_TOPIC = "/events"
LOG_TOPIC = "/log"
FIELD_TOPIC = "/field"
FIELD_GRID_TOPIC = "/field/grid"
ARENA_TOPIC = "/arena"
ARENA_SCENE_TOPIC = "/arena/scene"


def pose_topic(drone: str) -> str:
    """Each drone's mocap pose (``foxglove.PoseInFrame``)."""
    return f"/{drone}/pose"


def view_topic(drone: str) -> str:
    return f"/{drone}/view"


def setpoint_topic(drone: str) -> str:
    return f"/{drone}/setpoint"


def telemetry_topic(drone: str) -> str:
    return f"/{drone}/telemetry"


PER_DRONE_KINDS = ("pose", "view", "setpoint", "telemetry")


def split_drone_topic(topic: str) -> tuple[str, str] | None:
    """``/<drone>/<kind>`` → (drone, kind) for the per-drone topics, else None."""
    parts = topic.split("/")
    if len(parts) == 3 and parts[0] == "" and parts[1] and parts[2] in PER_DRONE_KINDS:
        return parts[1], parts[2]
    return None


# --- JSON schemas ------------------------------------------------------------------------------

_NUM = {"type": ["number", "null"]}
_VEC2 = {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}
_INT_OR_NULL = {"type": ["integer", "null"]}


def _object(description: str, properties: dict[str, Any], required: list[str] | None = None
            ) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "type": "object",
            "description": description, "properties": properties,
            "required": list(properties) if required is None else required}


_PACKED = {"type": "string", "contentEncoding": "base64",
           "description": "float64 little-endian, row-major, one row per body; NaN where not "
                          "finite"}

JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "cfswarm.MocapFrame": _object(
        "One mocap frame as it arrived. Raw values in the named convention's units and order; "
        "arena values in metres, quaternions x, y, z, w; each array base64 of float64 "
        "little-endian (format 2; format 1 used nested lists, null = NaN).",
        {"arrival_ns": {"type": "integer", "description": "station monotonic clock, ns"},
         "frame_number": _INT_OR_NULL, "system_time_us": _INT_OR_NULL,
         "convention": {"type": "string"},
         "bodies": {"type": "array", "items": {"type": "string"}},
         "raw_positions": _PACKED, "raw_orientations": _PACKED,
         "positions_m": _PACKED, "quaternions_xyzw": _PACKED,
         "valid": {"type": "array", "items": {"type": "boolean"}}}),
    "cfswarm.Tracking": _object(
        "The tracking check of one frame: a status per drone (0 tracked, 1 missing, 2 invalid, "
        "3 duplicate, 4 jump) and the bodies that map to no drone.",
        {"t_ns": {"type": "integer"}, "drones": {"type": "array", "items": {"type": "string"}},
         "status": {"type": "array", "items": {"type": "integer"}},
         "unknown_bodies": {"type": "array", "items": {"type": "string"}}}),
    "cfswarm.LocalView": _object(
        "What one drone knew at one control step (arena frame, metres, radians CCW from +x).",
        {"own_value": {"type": "number"}, "heading_rad": {"type": "number"},
         "neighbour_offsets_m": {"type": "array", "items": _VEC2},
         "neighbour_headings_rad": {"type": "array", "items": {"type": "number"}},
         "wall_distances_m": {"type": "array", "items": {"type": "number"}},
         "wall_normals": {"type": "array", "items": _VEC2}}),
    "cfswarm.Setpoint": _object(
        "One controller step: velocity (m/s, arena frame), the new heading, u, ω, σ and the "
        "vectors p, h, r and f = αp + βh + γr.",
        {"velocity_m_s": _VEC2, "heading_rad": {"type": "number"},
         "speed_m_s": {"type": "number"}, "turn_rate_rad_s": {"type": "number"},
         "sigma_m": {"type": "number"}, "proximal": _VEC2, "alignment": _VEC2,
         "boundary": _VEC2, "total": _VEC2, "own_value": {"type": "number"}}),
    "cfswarm.Telemetry": {
        "$schema": "https://json-schema.org/draft/2020-12/schema", "type": "object",
        "description": "One drone's telemetry sample: battery_v, link_quality, supervisor state, "
                       "estimate, … (names carry units).",
        "additionalProperties": {"anyOf": [
            {"type": ["number", "string", "boolean", "null"]},
            {"type": "array", "items": {"type": ["number", "null"]}}]}},
    "cfswarm.Event": _object(
        "A phase, fault or safety action; drone is null for the whole fleet.",
        {"kind": {"type": "string"}, "message": {"type": "string"},
         "drone": {"type": ["string", "null"]},
         "level": {"enum": ["debug", "info", "warning", "error", "fatal"]}}),
    "cfswarm.Field": _object(
        "The scalar field: values[iy][ix] (field units), row 0 at the arena's y_min.",
        {"values": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
         "value_min": {"type": "number"}, "value_max": {"type": "number"},
         "prefer": {"enum": ["low", "high"]}, "noise": {"type": "number"},
         "source": {"type": ["string", "null"]}}),
    "cfswarm.Arena": _object(
        "The arena rectangle (metres, arena frame) and its walls with inward normals.",
        {"x_min": {"type": "number"}, "x_max": {"type": "number"},
         "y_min": {"type": "number"}, "y_max": {"type": "number"},
         "walls": {"type": "array", "items": {
             "type": "object",
             "properties": {"name": {"type": "string"},
                            "start_m": _VEC2, "end_m": _VEC2, "normal": _VEC2},
             "required": ["name", "start_m", "end_m", "normal"]}}}),
}

PROTOBUF_CLASSES: dict[str, type[Message]] = {
    "foxglove.PoseInFrame": PoseInFrame_pb2.PoseInFrame,
    "foxglove.FrameTransforms": FrameTransforms_pb2.FrameTransforms,
    "foxglove.Log": Log_pb2.Log,
    "foxglove.Grid": Grid_pb2.Grid,
    "foxglove.SceneUpdate": SceneUpdate_pb2.SceneUpdate,
}


@dataclass(frozen=True)
class ChannelKind:
    """How one kind of topic is encoded: schema name and MCAP encodings."""

    schema_name: str
    schema_encoding: str
    """``jsonschema`` or ``protobuf``."""
    message_encoding: str
    """``json`` or ``protobuf``."""


def json_kind(name: str) -> ChannelKind:
    return ChannelKind(name, "jsonschema", "json")


def protobuf_kind(name: str) -> ChannelKind:
    return ChannelKind(name, "protobuf", "protobuf")


MOCAP = json_kind("cfswarm.MocapFrame")
TRACKING = json_kind("cfswarm.Tracking")
VIEW = json_kind("cfswarm.LocalView")
SETPOINT = json_kind("cfswarm.Setpoint")
TELEMETRY = json_kind("cfswarm.Telemetry")
EVENT = json_kind("cfswarm.Event")
FIELD = json_kind("cfswarm.Field")
ARENA = json_kind("cfswarm.Arena")
POSE = protobuf_kind("foxglove.PoseInFrame")
TF = protobuf_kind("foxglove.FrameTransforms")
LOG = protobuf_kind("foxglove.Log")
GRID = protobuf_kind("foxglove.Grid")
SCENE = protobuf_kind("foxglove.SceneUpdate")

KNOWN_SCHEMAS = frozenset(JSON_SCHEMAS) | frozenset(PROTOBUF_CLASSES)


def schema_data(kind: ChannelKind) -> bytes:
    """The bytes of a schema record: JSON Schema text, or a serialised FileDescriptorSet."""
    if kind.schema_encoding == "jsonschema":
        return json.dumps(JSON_SCHEMAS[kind.schema_name], separators=(",", ":")).encode()
    return _descriptor_set(kind.schema_name)


@cache
def _descriptor_set(schema_name: str) -> bytes:
    """The message's .proto file and all it imports, dependencies first, each once."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file: FileDescriptor) -> None:
        if file.name in seen:
            return
        seen.add(file.name)
        for dep in file.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        file.CopyToProto(proto)
        fds.file.append(proto)

    add(PROTOBUF_CLASSES[schema_name].DESCRIPTOR.file)
    return bytes(fds.SerializeToString())
