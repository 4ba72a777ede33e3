"""NatNet message ids, the packet header, versions and the decoded message types.

Every NatNet UDP datagram is `uint16 message_id, uint16 payload_bytes` (little-endian) followed
by the payload. Positions are metres in Motive's frame, quaternions (qx, qy, qz, qw), marker sizes
and residuals metres, server-clock stamps raw ticks of the server's high-resolution clock
(`ServerInfo.high_res_clock_frequency` ticks per second).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, NamedTuple

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

HEADER = struct.Struct("<HH")
HEADER_BYTES = HEADER.size
MAX_PAYLOAD_BYTES = 0xFFFF  # the header's uint16 length
MAX_NAME_BYTES = 256  # sSender.szName and Motive's MAX_NAMELENGTH
SENDER_BYTES = MAX_NAME_BYTES + 4 + 4  # name, app version, NatNet version
SERVER_INFO_BYTES = SENDER_BYTES + 8 + 2 + 1 + 4  # + clock frequency, data port, multicast, group


class MessageId(IntEnum):
    """NatNet message ids (NatNetTypes.h)."""

    CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    DISCONNECTBYTIMEOUT = 11
    ECHOREQUEST = 12
    ECHORESPONSE = 13
    DISCOVERY = 14
    UNRECOGNIZED_REQUEST = 100  # decimal 100 on the wire (seen in the Motive 2.1 capture)


class NatNetVersion(NamedTuple):
    """A NatNet (bitstream) version; compares as a tuple, e.g. `v >= (3, 0)`."""

    major: int
    minor: int = 0
    build: int = 0
    revision: int = 0

    @classmethod
    def parse(cls, text: str | NatNetVersion | tuple[int, ...]) -> NatNetVersion:
        """A version from "4.1", "3.0.0.0" or a tuple; raises ValueError for anything else."""
        if isinstance(text, tuple):
            parts = [int(p) for p in text]
        else:
            pieces = str(text).strip().split(".")
            if not 1 <= len(pieces) <= 4 or not all(p.isdigit() for p in pieces):
                raise ValueError(f"not a NatNet version: {text!r} (expected e.g. 4.1 or 3.0.0.0)")
            parts = [int(p) for p in pieces]
        if not 1 <= len(parts) <= 4 or any(not 0 <= p <= 255 for p in parts):
            raise ValueError(f"not a NatNet version: {text!r} (four numbers 0..255 at most)")
        return cls(*parts)

    def __str__(self) -> str:
        return ".".join(str(p) for p in self)


# ---------------------------------------------------------------------------- frame of data


@dataclass(frozen=True, slots=True)
class MarkerSet:
    """A named marker set and its marker positions (m)."""

    name: str
    positions: tuple[Vec3, ...]


@dataclass(frozen=True, slots=True)
class RigidBodyMarker:
    """A marker carried inside a rigid body (NatNet < 3.0 only): id, position (m), size (m)."""

    id: int | None
    pos: Vec3
    size: float | None


@dataclass(frozen=True, slots=True)
class RigidBody:
    """A rigid body pose: id, position (m), orientation quaternion (qx, qy, qz, qw).

    `error` is the mean marker error (m, NatNet ≥ 2.0), `params` bit 0 = tracked (NatNet ≥ 2.6),
    `markers` the per-body marker block that only NatNet < 3.0 sends.
    """

    id: int
    pos: Vec3
    quat: Quat
    error: float | None = None
    params: int | None = None
    markers: tuple[RigidBodyMarker, ...] = ()

    @property
    def tracking_valid(self) -> bool | None:
        """True when Motive tracked the body in this frame; None before NatNet 2.6."""
        return None if self.params is None else bool(self.params & 0x01)


@dataclass(frozen=True, slots=True)
class Skeleton:
    """A skeleton: id and its bones as rigid bodies."""

    id: int
    rigid_bodies: tuple[RigidBody, ...]


@dataclass(frozen=True, slots=True)
class AssetMarker:
    """A marker of an asset (NatNet ≥ 4.1): id, position (m), size (m), params, residual (m)."""

    id: int
    pos: Vec3
    size: float
    params: int
    residual: float


@dataclass(frozen=True, slots=True)
class Asset:
    """A Motive 3 asset (NatNet ≥ 4.1) with its rigid bodies and markers."""

    id: int
    rigid_bodies: tuple[RigidBody, ...]
    markers: tuple[AssetMarker, ...]


# Labeled-marker params bits (NatNet ≥ 2.6): 0x01 occluded, then point-cloud solved 0x02,
# model solved 0x04, has model 0x08, unlabeled 0x10, active 0x20 (from 3.0); robotctl reads the
# first.
MARKER_OCCLUDED = 0x01


@dataclass(frozen=True, slots=True)
class LabeledMarker:
    """A labeled marker: id (model id in the high 16 bits, marker id in the low 16), pos (m).

    `size` (m); `params` flag bits (MARKER_*, NatNet ≥ 2.6); `residual` (m, NatNet ≥ 3.0).
    """

    id: int
    pos: Vec3
    size: float
    params: int | None = None
    residual: float | None = None

    @property
    def model_id(self) -> int:
        """The asset (model) id: the high 16 bits of `id`; 0 for unlabeled point-cloud markers."""
        return (self.id >> 16) & 0xFFFF

    @property
    def marker_id(self) -> int:
        """The member id inside the model (or the point-cloud id): the low 16 bits of `id`."""
        return self.id & 0xFFFF

    @property
    def occluded(self) -> bool:
        """True when the marker was not seen in this frame (its position is filled in)."""
        return bool((self.params or 0) & MARKER_OCCLUDED)


@dataclass(frozen=True, slots=True)
class AnalogDevice:
    """A force plate or other analog device: id and per channel the samples of this frame."""

    id: int
    channels: tuple[tuple[float, ...], ...]


# Frame params bits (NatNet ≥ 2.6); 0x04 is "live".
FRAME_RECORDING = 0x01
FRAME_MODELS_CHANGED = 0x02


@dataclass(frozen=True, slots=True)
class FrameOfData:
    """One decoded NAT_FRAMEOFDATA.

    `timestamp` is Motive's software time (s; float32 on the wire in 2.6, float64 from 2.7, None
    before 2.6). The three `stamp_*` (NatNet ≥ 3.0) are server-clock ticks: camera mid-exposure,
    camera data received by Motive, and transmit. `precision_timestamp_*` (NatNet ≥ 4.1) is the
    optional PTP time (0 when absent). `software_latency` (s) exists only before 3.0.
    """

    version: NatNetVersion
    frame_number: int
    marker_sets: tuple[MarkerSet, ...] = ()
    legacy_markers: tuple[Vec3, ...] = ()
    rigid_bodies: tuple[RigidBody, ...] = ()
    skeletons: tuple[Skeleton, ...] = ()
    assets: tuple[Asset, ...] = ()
    labeled_markers: tuple[LabeledMarker, ...] = ()
    force_plates: tuple[AnalogDevice, ...] = ()
    devices: tuple[AnalogDevice, ...] = ()
    software_latency: float | None = None
    timecode: int = 0
    timecode_subframe: int = 0
    timestamp: float | None = None
    stamp_camera_mid_exposure: int | None = None
    stamp_data_received: int | None = None
    stamp_transmit: int | None = None
    precision_timestamp_secs: int | None = None
    precision_timestamp_frac_secs: int | None = None
    params: int | None = None

    @property
    def is_recording(self) -> bool:
        """True when Motive was recording this frame."""
        return bool((self.params or 0) & FRAME_RECORDING)

    @property
    def tracked_models_changed(self) -> bool:
        """True when the list of tracked models changed: the model definitions must be re-read."""
        return bool((self.params or 0) & FRAME_MODELS_CHANGED)

    def to_message(self) -> dict[str, Any]:
        """The frame as a JSON-ready dict (the `/mocap` payload body); NaN/inf become None.

        Keys: `frame_number`, `natnet_version`, `timestamp` (s), `stamp_camera_mid_exposure`,
        `stamp_data_received`, `stamp_transmit` (server ticks), `precision_timestamp_secs/_frac`,
        `timecode`, `timecode_subframe`, `params`, `is_recording`, `tracked_models_changed`,
        `labeled_markers` [{id, model_id, marker_id, pos [x, y, z] m, size, params, occluded,
        residual}], `rigid_bodies` [{id, pos, quat, error, tracking_valid}], `marker_sets`,
        `legacy_markers`, `skeletons`, `assets`, `force_plates`, `devices`, `software_latency`.
        """
        return {
            "frame_number": self.frame_number,
            "natnet_version": str(self.version),
            "timestamp": _num(self.timestamp),
            "stamp_camera_mid_exposure": self.stamp_camera_mid_exposure,
            "stamp_data_received": self.stamp_data_received,
            "stamp_transmit": self.stamp_transmit,
            "precision_timestamp_secs": self.precision_timestamp_secs,
            "precision_timestamp_frac_secs": self.precision_timestamp_frac_secs,
            "software_latency": _num(self.software_latency),
            "timecode": self.timecode,
            "timecode_subframe": self.timecode_subframe,
            "params": self.params,
            "is_recording": self.is_recording,
            "tracked_models_changed": self.tracked_models_changed,
            "labeled_markers": [
                {
                    "id": m.id,
                    "model_id": m.model_id,
                    "marker_id": m.marker_id,
                    "pos": _floats(m.pos),
                    "size": _num(m.size),
                    "params": m.params,
                    "occluded": m.occluded,
                    "residual": _num(m.residual),
                }
                for m in self.labeled_markers
            ],
            "rigid_bodies": [_rigid_body_dict(b) for b in self.rigid_bodies],
            "marker_sets": [
                {"name": s.name, "positions": [_floats(p) for p in s.positions]}
                for s in self.marker_sets
            ],
            "legacy_markers": [_floats(p) for p in self.legacy_markers],
            "skeletons": [
                {"id": s.id, "rigid_bodies": [_rigid_body_dict(b) for b in s.rigid_bodies]}
                for s in self.skeletons
            ],
            "assets": [
                {
                    "id": a.id,
                    "rigid_bodies": [_rigid_body_dict(b) for b in a.rigid_bodies],
                    "markers": [
                        {
                            "id": m.id,
                            "pos": _floats(m.pos),
                            "size": _num(m.size),
                            "params": m.params,
                            "residual": _num(m.residual),
                        }
                        for m in a.markers
                    ],
                }
                for a in self.assets
            ],
            "force_plates": [
                {"id": d.id, "channels": [_floats(c) for c in d.channels]}
                for d in self.force_plates
            ],
            "devices": [
                {"id": d.id, "channels": [_floats(c) for c in d.channels]} for d in self.devices
            ],
        }


def _num(value: float | None) -> float | None:
    """`value`, or None when it is missing, NaN or infinite (JSON has no NaN)."""
    return value if value is not None and math.isfinite(value) else None


def _floats(values: tuple[float, ...]) -> list[float | None]:
    """The values as a list, NaN and infinities as None (JSON has no NaN)."""
    return [v if math.isfinite(v) else None for v in values]


def _rigid_body_dict(body: RigidBody) -> dict[str, Any]:
    return {
        "id": body.id,
        "pos": _floats(body.pos),
        "quat": _floats(body.quat),
        "error": _num(body.error),
        "params": body.params,
        "tracking_valid": body.tracking_valid,
    }


# ---------------------------------------------------------------------------- command channel

SIMULATED_APP_NAME = "robotctl-sim"
"""The application name in the simulated OptiTrack's server info (`sim_backend.natnet_server.
APP_NAME`); Motive's own is "Motive"."""


@dataclass(frozen=True, slots=True)
class ServerInfo:
    """NAT_SERVERINFO: who streams, which NatNet version, and (NatNet ≥ 3.0) clock and ports.

    `high_res_clock_frequency` is ticks per second of the clock behind the frame stamps and echo
    replies; `data_port`, `multicast` and `multicast_group` describe the data stream.
    """

    app_name: str
    app_version: NatNetVersion
    natnet_version: NatNetVersion
    high_res_clock_frequency: int | None = None
    data_port: int | None = None
    multicast: bool | None = None
    multicast_group: str | None = None

    def to_message(self) -> dict[str, Any]:
        """The server info as a JSON-ready dict (for the trial metadata)."""
        return {
            "app_name": self.app_name,
            "app_version": str(self.app_version),
            "natnet_version": str(self.natnet_version),
            "high_res_clock_frequency": self.high_res_clock_frequency,
            "data_port": self.data_port,
            "multicast": self.multicast,
            "multicast_group": self.multicast_group,
        }


@dataclass(frozen=True, slots=True)
class ConnectRequest:
    """NAT_CONNECT or NAT_DISCOVERY from a client: its sSender and (NatNet 4) options."""

    message_id: int
    name: str
    app_version: NatNetVersion
    natnet_version: NatNetVersion
    subscribed_data_only: bool | None = None
    bitstream_version: NatNetVersion | None = None


@dataclass(frozen=True, slots=True)
class Request:
    """NAT_REQUEST: a text command such as "FrameRate" or "Bitstream"."""

    command: str


@dataclass(frozen=True, slots=True)
class Response:
    """NAT_RESPONSE: 4 bytes (an int32 or float32, which one depends on the request) or text."""

    payload: bytes

    @property
    def as_int(self) -> int | None:
        """The payload as int32 when it is 4 bytes long, else None."""
        return struct.unpack("<i", self.payload)[0] if len(self.payload) == 4 else None

    @property
    def as_float(self) -> float | None:
        """The payload as float32 when it is 4 bytes long, else None."""
        return struct.unpack("<f", self.payload)[0] if len(self.payload) == 4 else None


@dataclass(frozen=True, slots=True)
class MessageString:
    """NAT_MESSAGESTRING: a text message from the server."""

    text: str


@dataclass(frozen=True, slots=True)
class UnrecognizedRequest:
    """NAT_UNRECOGNIZED_REQUEST: the server did not understand the last request."""

    payload: bytes


@dataclass(frozen=True, slots=True)
class EchoRequest:
    """NAT_ECHOREQUEST: the client's stamp (we send time.monotonic_ns())."""

    client_stamp: int


@dataclass(frozen=True, slots=True)
class EchoResponse:
    """NAT_ECHORESPONSE: the client's stamp echoed, and the server clock (ticks) at the echo."""

    client_stamp: int
    server_ticks: int


@dataclass(frozen=True, slots=True)
class EmptyMessage:
    """A message without payload: KEEPALIVE, REQUEST_MODELDEF, REQUEST_FRAMEOFDATA, DISCONNECT."""

    message_id: int


# ---------------------------------------------------------------------------- model definitions


@dataclass(frozen=True, slots=True)
class MarkerSetDescription:
    """A marker set definition: its name and marker names."""

    name: str
    marker_names: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class RigidBodyMarkerDescription:
    """A marker of a rigid body definition: offset from the body (m), active label, name (4.x)."""

    offset: Vec3
    active_label: int
    name: str = ""


@dataclass(frozen=True, slots=True)
class RigidBodyDescription:
    """A rigid body definition: name, id, parent id (-1 for none), offset (m), markers (≥ 3.0),
    and the pivot's orientation (qx, qy, qz, qw; sent from NatNet 4.2, identity before)."""

    name: str
    id: int
    parent_id: int
    offset: Vec3
    markers: tuple[RigidBodyMarkerDescription, ...] = ()
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True, slots=True)
class SkeletonDescription:
    """A skeleton definition: name, id and its bones."""

    name: str
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...]


@dataclass(frozen=True, slots=True)
class ForcePlateDescription:
    """A force plate definition (NatNet ≥ 3.0); sizes, origin and corners in Motive's units."""

    id: int
    serial: str
    width: float
    length: float
    origin: Vec3
    calibration_matrix: tuple[tuple[float, ...], ...]
    corners: tuple[Vec3, ...]
    plate_type: int
    channel_data_type: int
    channel_names: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class DeviceDescription:
    """An analog device definition (NatNet ≥ 3.0)."""

    id: int
    name: str
    serial: str
    device_type: int
    channel_data_type: int
    channel_names: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class CameraDescription:
    """A camera definition: name, position (m), orientation (qx, qy, qz, qw)."""

    name: str
    pos: Vec3
    quat: Quat


@dataclass(frozen=True, slots=True)
class MarkerDescription:
    """A marker of an asset definition: name, id, initial position (m), size (m), params."""

    name: str
    id: int
    pos: Vec3
    size: float
    params: int


@dataclass(frozen=True, slots=True)
class AssetDescription:
    """A Motive 3 asset definition: name, type, id, bones and markers."""

    name: str
    asset_type: int
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...]
    markers: tuple[MarkerDescription, ...]


Description = (
    MarkerSetDescription
    | RigidBodyDescription
    | SkeletonDescription
    | ForcePlateDescription
    | DeviceDescription
    | CameraDescription
    | AssetDescription
)


@dataclass(frozen=True, slots=True)
class ModelDefinitions:
    """NAT_MODELDEF: every description Motive sent, in order."""

    descriptions: tuple[Description, ...] = field(default_factory=tuple)

    @property
    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        """The top-level rigid body definitions."""
        return tuple(d for d in self.descriptions if isinstance(d, RigidBodyDescription))

    @property
    def marker_sets(self) -> tuple[MarkerSetDescription, ...]:
        """The marker set definitions."""
        return tuple(d for d in self.descriptions if isinstance(d, MarkerSetDescription))

    def to_message(self) -> dict[str, Any]:
        """Rigid bodies and marker sets as a JSON-ready dict (for the trial metadata)."""
        return {
            "rigid_bodies": [
                {
                    "name": b.name,
                    "id": b.id,
                    "parent_id": b.parent_id,
                    "offset": list(b.offset),
                    "markers": [
                        {"offset": list(m.offset), "active_label": m.active_label, "name": m.name}
                        for m in b.markers
                    ],
                }
                for b in self.rigid_bodies
            ],
            "marker_sets": [
                {"name": s.name, "marker_names": list(s.marker_names)} for s in self.marker_sets
            ],
            "description_count": len(self.descriptions),
        }


Message = (
    FrameOfData
    | ServerInfo
    | ModelDefinitions
    | ConnectRequest
    | Request
    | Response
    | MessageString
    | UnrecognizedRequest
    | EchoRequest
    | EchoResponse
    | EmptyMessage
)


@dataclass(frozen=True, slots=True)
class Rejected:
    """A datagram the decoder refused: why (`reason`, a short key to count by) and details."""

    reason: str
    detail: str
    message_id: int | None = None
    size: int = 0
