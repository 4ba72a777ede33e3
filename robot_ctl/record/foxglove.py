"""Foxglove well-known schemas (JSON Schema versions) for the trial file's 3D channel.

Foxglove's 3D panel draws a channel whose schema name is a well-known one. We put every labeled
marker of a mocap frame on `/markers` as a `foxglove.PointCloud`: points packed as three
little-endian float32 (x, y, z in metres, Motive's frame), base64 in `data`, timestamp
`{sec, nsec}`.
Layout after foxglove-sdk `schemas/jsonschema/PointCloud.json`.
"""

from __future__ import annotations

import base64
import json
import math
import struct
from typing import Any

POINT_CLOUD_SCHEMA_NAME = "foxglove.PointCloud"
MARKERS_FRAME_ID = "mocap"

# foxglove.NumericType FLOAT32
_FLOAT32 = 7
_POINT_STRIDE = 12

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
_VECTOR3 = {
    "title": "foxglove.Vector3",
    "type": "object",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
    "required": ["x", "y", "z"],
}
_QUATERNION = {
    "title": "foxglove.Quaternion",
    "type": "object",
    "properties": {
        "x": {"type": "number"},
        "y": {"type": "number"},
        "z": {"type": "number"},
        "w": {"type": "number"},
    },
    "required": ["x", "y", "z", "w"],
}

POINT_CLOUD_SCHEMA: dict[str, Any] = {
    "title": POINT_CLOUD_SCHEMA_NAME,
    "description": "Labeled mocap markers of one frame as a point cloud (x, y, z float32, m).",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": {
            "title": "foxglove.Pose",
            "type": "object",
            "properties": {"position": _VECTOR3, "orientation": _QUATERNION},
            "required": ["position", "orientation"],
        },
        "point_stride": {"type": "integer", "minimum": 0},
        "fields": {
            "type": "array",
            "items": {
                "title": "foxglove.PackedElementField",
                "type": "object",
                "properties": {
                    "name": {"type": "string"},
                    "offset": {"type": "integer", "minimum": 0},
                    "type": {"title": "foxglove.NumericType", "type": "integer"},
                },
                "required": ["name", "offset", "type"],
            },
        },
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["timestamp", "frame_id", "pose", "point_stride", "fields", "data"],
}

_FIELDS_JSON = json.dumps(
    [{"name": axis, "offset": 4 * i, "type": _FLOAT32} for i, axis in enumerate("xyz")],
    separators=(",", ":"),
)
_IDENTITY_POSE_JSON = '{"position":{"x":0,"y":0,"z":0},"orientation":{"x":0,"y":0,"z":0,"w":1}}'


def foxglove_markers_payload(
    mocap_message: dict[str, Any], frame_id: str = MARKERS_FRAME_ID
) -> bytes:
    """The `/markers` payload (`foxglove.PointCloud`, JSON) for one decoded `/mocap` message.

    Takes the message dict (the one given to `messages.encode("mocap", ...)`, or a decoded one):
    its `t_ns` (monotonic ns) becomes the timestamp and every `labeled_markers[i].pos` ([x, y, z]
    in metres) one point. Markers without a finite 3-element position are left out.
    """
    points = bytearray()
    for marker in mocap_message.get("labeled_markers") or ():
        pos = marker.get("pos") if isinstance(marker, dict) else None
        if not isinstance(pos, list | tuple) or len(pos) != 3:
            continue
        try:
            if all(math.isfinite(value) for value in pos):
                points += struct.pack("<3f", *pos)
        except (struct.error, TypeError, OverflowError):
            continue
    sec, nsec = divmod(int(mocap_message.get("t_ns", 0)), 1_000_000_000)
    data = base64.b64encode(bytes(points)).decode("ascii")
    return (
        f'{{"timestamp":{{"sec":{sec},"nsec":{nsec}}},"frame_id":{json.dumps(frame_id)},'
        f'"pose":{_IDENTITY_POSE_JSON},"point_stride":{_POINT_STRIDE},'
        f'"fields":{_FIELDS_JSON},"data":"{data}"}}'
    ).encode()


def decode_markers_payload(payload: bytes) -> list[tuple[float, float, float]]:
    """The points (x, y, z in metres, float32 precision) of a `/markers` payload."""
    message = json.loads(payload)
    raw = base64.b64decode(message["data"])
    stride = int(message["point_stride"])
    return [struct.unpack_from("<3f", raw, offset) for offset in range(0, len(raw), stride)]
