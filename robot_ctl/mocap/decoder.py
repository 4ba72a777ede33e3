"""Decoding of NatNet datagrams, NatNet 2.0 through 4.2 (newer 4.x leniently), gated on the version
the server reported.

The frame layout is not self-describing and the version is not in the frame: the caller passes
the version from NAT_SERVERINFO (or the bitstream it requested). Version gates (from the SDK's
PacketClient layout):

| field                                        | present from |
|----------------------------------------------|--------------|
| rigid-body mean error                        | 2.0          |
| skeletons                                    | 2.1          |
| labeled markers                              | 2.3          |
| rigid-body / labeled-marker / frame params   | 2.6          |
| frame timestamp (float32; float64 from 2.7)  | 2.6          |
| force plates                                 | 2.9          |
| devices                                      | 2.11         |
| marker residual, 3 server-clock stamps       | 3.0          |
| per-rigid-body marker block, software latency| before 3.0   |
| int32 byte count after each section's count, | 4.1          |
| assets, precision timestamp                  |              |

`decode_packet` raises `PacketError` (and only that) for any datagram it cannot decode; every
count is checked against the bytes left before anything is allocated, so a hostile or corrupt
datagram costs at most its own size. `parse_packet` never raises: it returns the message or a
`Rejected` whose `reason` is a short key to count by.
"""

from __future__ import annotations

import socket
import struct

from robot_ctl.mocap.packets import (
    HEADER,
    HEADER_BYTES,
    MAX_NAME_BYTES,
    SENDER_BYTES,
    SERVER_INFO_BYTES,
    AnalogDevice,
    Asset,
    AssetDescription,
    AssetMarker,
    CameraDescription,
    ConnectRequest,
    Description,
    DeviceDescription,
    EchoRequest,
    EchoResponse,
    EmptyMessage,
    ForcePlateDescription,
    FrameOfData,
    LabeledMarker,
    MarkerDescription,
    MarkerSet,
    MarkerSetDescription,
    Message,
    MessageId,
    MessageString,
    ModelDefinitions,
    NatNetVersion,
    Rejected,
    Request,
    Response,
    RigidBody,
    RigidBodyDescription,
    RigidBodyMarker,
    RigidBodyMarkerDescription,
    ServerInfo,
    Skeleton,
    SkeletonDescription,
    UnrecognizedRequest,
)

LATEST_LAYOUT = NatNetVersion(4, 1)  # newer versions are read with this layout, leniently
OLDEST_VERSION = NatNetVersion(2, 0)

_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_I16 = struct.Struct("<h")
_U16 = struct.Struct("<H")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_VEC3 = struct.Struct("<3f")
_QUAT = struct.Struct("<4f")
_VERSION = struct.Struct("<4B")
_RIGID_BODY_V3 = struct.Struct("<i3f4ffh")  # id, pos, quat, mean error, params
_LABELED_V3 = struct.Struct("<i3ffhf")  # id, pos, size, params, residual
_LABELED_V26 = struct.Struct("<i3ffh")  # id, pos, size, params
_LABELED_V23 = struct.Struct("<i3ff")  # id, pos, size
_TWO_U64 = struct.Struct("<QQ")


class PacketError(ValueError):
    """A datagram that cannot be decoded; `reason` is a short key (e.g. "truncated")."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class _Reader:
    """Bounds-checked little-endian reads from `data[pos:end]`."""

    __slots__ = ("data", "end", "pos")

    def __init__(self, data: bytes, pos: int, end: int) -> None:
        self.data = data
        self.pos = pos
        self.end = end

    def remaining(self) -> int:
        return self.end - self.pos

    def unpack(self, fmt: struct.Struct, what: str) -> tuple:
        if self.pos + fmt.size > self.end:
            raise PacketError(
                "truncated", f"{what}: needs {fmt.size} bytes, {self.remaining()} left"
            )
        values = fmt.unpack_from(self.data, self.pos)
        self.pos += fmt.size
        return values

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def i16(self, what: str) -> int:
        return self.unpack(_I16, what)[0]

    def f32(self, what: str) -> float:
        return self.unpack(_F32, what)[0]

    def vec3(self, what: str) -> tuple[float, float, float]:
        return self.unpack(_VEC3, what)

    def floats(self, count: int, what: str) -> tuple[float, ...]:
        """`count` float32 values; the count must already be bounded by `counted`."""
        return self.unpack(struct.Struct(f"<{count}f"), what) if count else ()

    def cstr(self, what: str) -> str:
        """A NUL-terminated string inside the current bounds."""
        nul = self.data.find(b"\0", self.pos, self.end)
        if nul < 0:
            raise PacketError("truncated", f"{what}: string without NUL terminator")
        text = self.data[self.pos : nul].decode("utf-8", "replace")
        self.pos = nul + 1
        return text

    def counted(self, what: str, min_item_bytes: int) -> int:
        """An int32 count, refused when negative or when that many items cannot fit."""
        count = self.i32(f"{what} count")
        if count < 0:
            raise PacketError("malformed", f"{what}: negative count {count}")
        if count * min_item_bytes > self.remaining():
            raise PacketError(
                "malformed",
                f"{what}: count {count} needs at least {count * min_item_bytes} bytes, "
                f"{self.remaining()} left",
            )
        return count


class _Layout:
    """Which fields exist for one NatNet version."""

    __slots__ = (
        "assets",
        "devices",
        "force_plates",
        "labeled_markers",
        "latency",
        "params",
        "precision_timestamp",
        "rb_error",
        "rb_markers",
        "rb_orientation",
        "residual",
        "section_sizes",
        "skeletons",
        "stamps",
        "strict",
        "timestamp",
        "timestamp_double",
        "version",
    )

    def __init__(self, version: NatNetVersion) -> None:
        self.version = version
        self.rb_error = version >= (2, 0)
        self.skeletons = version >= (2, 1)
        self.labeled_markers = version >= (2, 3)
        self.params = version >= (2, 6)
        self.timestamp = version >= (2, 6)
        self.timestamp_double = version >= (2, 7)
        self.force_plates = version >= (2, 9)
        self.devices = version >= (2, 11)
        self.residual = version >= (3, 0)
        self.stamps = version >= (3, 0)
        self.rb_markers = version < (3, 0)
        self.latency = version < (3, 0)
        self.section_sizes = version >= (4, 1)
        self.assets = version >= (4, 1)
        self.precision_timestamp = version >= (4, 1)
        # NatNet 4.2 (NaturalPoint's 2025 SDK client) adds the pivot's orientation to a rigid
        # body's description; its frames are 4.1's.
        self.rb_orientation = version >= (4, 2)
        # Versions newer than the layout we know may append fields: skip them instead of failing.
        self.strict = version[:2] <= LATEST_LAYOUT[:2]

    def rigid_body_min_bytes(self) -> int:
        size = 4 + 12 + 16
        size += 4 if self.rb_markers else 0
        size += 4 if self.rb_error else 0
        size += 2 if self.params else 0
        return size


def _check_version(version: NatNetVersion | tuple[int, ...] | None, what: str) -> _Layout:
    if version is not None and not isinstance(version, NatNetVersion):
        version = NatNetVersion(*version)
    if version is None:
        raise PacketError(
            "no_version", f"{what} needs the server's NatNet version (none known yet)"
        )
    if version < OLDEST_VERSION:
        raise PacketError("unsupported_version", f"NatNet {version} is older than {OLDEST_VERSION}")
    return _Layout(version)


class _Section:
    """A frame section: its count and, from NatNet 4.1, the byte count bounding it."""

    __slots__ = ("count", "end", "name", "outer_end", "reader")

    def __init__(self, reader: _Reader, layout: _Layout, name: str, min_item_bytes: int) -> None:
        self.reader = reader
        self.name = name
        self.outer_end = reader.end
        self.end: int | None = None
        if layout.section_sizes:
            count = reader.i32(f"{name} count")
            size = reader.i32(f"{name} byte count")
            if count < 0 or size < 0 or size > reader.remaining():
                raise PacketError(
                    "malformed",
                    f"{name}: count {count}, byte count {size}, {reader.remaining()} bytes left",
                )
            if count * min_item_bytes > size:
                raise PacketError("malformed", f"{name}: {count} items cannot fit in {size} bytes")
            self.count = count
            self.end = reader.pos + size
            reader.end = self.end
        else:
            self.count = reader.counted(name, min_item_bytes)

    def close(self, strict: bool) -> None:
        reader = self.reader
        if self.end is not None:
            if reader.pos != self.end:
                if strict or reader.pos > self.end:
                    raise PacketError(
                        "malformed",
                        f"{self.name}: byte count says {self.end - reader.pos} bytes remain "
                        "after the items the layout describes",
                    )
                reader.pos = self.end
            reader.end = self.outer_end


# ---------------------------------------------------------------------------- frames


def _read_rigid_body(r: _Reader, layout: _Layout) -> RigidBody:
    body_id = r.i32("rigid body id")
    pos = r.vec3("rigid body position")
    quat = r.unpack(_QUAT, "rigid body orientation")
    markers: tuple[RigidBodyMarker, ...] = ()
    if layout.rb_markers:
        per_marker = 12 + (8 if layout.rb_error else 0)
        count = r.counted("rigid body markers", per_marker)
        coords = r.floats(count * 3, "rigid body marker positions")
        positions = [tuple(coords[i : i + 3]) for i in range(0, len(coords), 3)]
        if layout.rb_error:  # NatNet 2.x: marker ids and sizes follow the positions
            ids = r.unpack(struct.Struct(f"<{count}i"), "rigid body marker ids") if count else ()
            sizes = r.floats(count, "rigid body marker sizes")
            markers = tuple(
                RigidBodyMarker(ids[i], positions[i], sizes[i])  # type: ignore[arg-type]
                for i in range(count)
            )
        else:
            markers = tuple(RigidBodyMarker(None, p, None) for p in positions)  # type: ignore[arg-type]
    error = r.f32("rigid body mean error") if layout.rb_error else None
    params = r.i16("rigid body params") if layout.params else None
    return RigidBody(body_id, pos, quat, error, params, markers)


def _read_rigid_bodies(r: _Reader, layout: _Layout, count: int) -> tuple[RigidBody, ...]:
    if layout.rb_markers or not layout.params:
        return tuple(_read_rigid_body(r, layout) for _ in range(count))
    size = _RIGID_BODY_V3.size * count
    if size > r.remaining():
        raise PacketError("truncated", f"{count} rigid bodies need {size} bytes")
    start = r.pos
    r.pos += size
    return tuple(
        RigidBody(v[0], (v[1], v[2], v[3]), (v[4], v[5], v[6], v[7]), v[8], v[9])
        for v in _RIGID_BODY_V3.iter_unpack(r.data[start : start + size])
    )


def _read_labeled_markers(r: _Reader, layout: _Layout, count: int) -> tuple[LabeledMarker, ...]:
    fmt = _LABELED_V3 if layout.residual else _LABELED_V26 if layout.params else _LABELED_V23
    size = fmt.size * count
    if size > r.remaining():
        raise PacketError("truncated", f"{count} labeled markers need {size} bytes")
    start = r.pos
    r.pos += size
    chunk = r.data[start : start + size]
    if fmt is _LABELED_V3:
        return tuple(
            LabeledMarker(v[0], (v[1], v[2], v[3]), v[4], v[5], v[6])
            for v in fmt.iter_unpack(chunk)
        )
    if fmt is _LABELED_V26:
        return tuple(
            LabeledMarker(v[0], (v[1], v[2], v[3]), v[4], v[5]) for v in fmt.iter_unpack(chunk)
        )
    return tuple(LabeledMarker(v[0], (v[1], v[2], v[3]), v[4]) for v in fmt.iter_unpack(chunk))


def _read_analog(r: _Reader, what: str, count: int) -> tuple[AnalogDevice, ...]:
    devices = []
    for _ in range(count):
        device_id = r.i32(f"{what} id")
        n_channels = r.counted(f"{what} channels", 4)
        channels = []
        for _ in range(n_channels):
            n_frames = r.counted(f"{what} channel frames", 4)
            channels.append(r.floats(n_frames, f"{what} channel samples"))
        devices.append(AnalogDevice(device_id, tuple(channels)))
    return tuple(devices)


def _decode_frame(r: _Reader, layout: _Layout) -> FrameOfData:
    strict = layout.strict
    frame_number = r.i32("frame number")

    section = _Section(r, layout, "marker sets", 5)
    marker_sets = []
    for _ in range(section.count):
        name = r.cstr("marker set name")
        n_markers = r.counted("marker set markers", 12)
        coords = r.floats(n_markers * 3, "marker set positions")
        marker_sets.append(
            MarkerSet(name, tuple(tuple(coords[i : i + 3]) for i in range(0, len(coords), 3)))  # type: ignore[misc]
        )
    section.close(strict)

    section = _Section(r, layout, "legacy markers", 12)
    coords = r.floats(section.count * 3, "legacy marker positions")
    legacy = tuple(tuple(coords[i : i + 3]) for i in range(0, len(coords), 3))
    section.close(strict)

    section = _Section(r, layout, "rigid bodies", layout.rigid_body_min_bytes())
    rigid_bodies = _read_rigid_bodies(r, layout, section.count)
    section.close(strict)

    skeletons = []
    if layout.skeletons:
        section = _Section(r, layout, "skeletons", 8)
        for _ in range(section.count):
            skeleton_id = r.i32("skeleton id")
            n_bones = r.counted("skeleton bones", layout.rigid_body_min_bytes())
            skeletons.append(Skeleton(skeleton_id, _read_rigid_bodies(r, layout, n_bones)))
        section.close(strict)

    assets = []
    if layout.assets:
        section = _Section(r, layout, "assets", 12)
        for _ in range(section.count):
            asset_id = r.i32("asset id")
            n_bodies = r.counted("asset rigid bodies", _RIGID_BODY_V3.size)
            bodies = _read_rigid_bodies(r, layout, n_bodies)
            n_markers = r.counted("asset markers", _LABELED_V3.size)
            markers = tuple(
                AssetMarker(m.id, m.pos, m.size, m.params or 0, m.residual or 0.0)
                for m in _read_labeled_markers(r, layout, n_markers)
            )
            assets.append(Asset(asset_id, bodies, markers))
        section.close(strict)

    labeled: tuple[LabeledMarker, ...] = ()
    if layout.labeled_markers:
        fmt_size = (
            _LABELED_V3.size
            if layout.residual
            else _LABELED_V26.size
            if layout.params
            else _LABELED_V23.size
        )
        section = _Section(r, layout, "labeled markers", fmt_size)
        labeled = _read_labeled_markers(r, layout, section.count)
        section.close(strict)

    force_plates: tuple[AnalogDevice, ...] = ()
    if layout.force_plates:
        section = _Section(r, layout, "force plates", 8)
        force_plates = _read_analog(r, "force plate", section.count)
        section.close(strict)

    devices: tuple[AnalogDevice, ...] = ()
    if layout.devices:
        section = _Section(r, layout, "devices", 8)
        devices = _read_analog(r, "device", section.count)
        section.close(strict)

    latency = r.f32("software latency") if layout.latency else None
    timecode, subframe = r.unpack(struct.Struct("<II"), "timecode")
    timestamp = None
    if layout.timestamp:
        timestamp = r.unpack(_F64 if layout.timestamp_double else _F32, "timestamp")[0]
    mid = received = transmit = None
    if layout.stamps:
        mid, received, transmit = r.unpack(struct.Struct("<3Q"), "server clock stamps")
    precision_secs = precision_frac = None
    if layout.precision_timestamp:
        precision_secs, precision_frac = r.unpack(struct.Struct("<II"), "precision timestamp")
    params = r.i16("frame params") & 0xFFFF if layout.params else None
    r.i32("end of data tag")
    if r.remaining() and strict:
        raise PacketError(
            "malformed",
            f"{r.remaining()} bytes left after the end-of-data tag "
            f"(is the NatNet version {layout.version} right?)",
        )
    return FrameOfData(
        version=layout.version,
        frame_number=frame_number,
        marker_sets=tuple(marker_sets),
        legacy_markers=legacy,  # type: ignore[arg-type]
        rigid_bodies=rigid_bodies,
        skeletons=tuple(skeletons),
        assets=tuple(assets),
        labeled_markers=labeled,
        force_plates=force_plates,
        devices=devices,
        software_latency=latency,
        timecode=timecode,
        timecode_subframe=subframe,
        timestamp=timestamp,
        stamp_camera_mid_exposure=mid,
        stamp_data_received=received,
        stamp_transmit=transmit,
        precision_timestamp_secs=precision_secs,
        precision_timestamp_frac_secs=precision_frac,
        params=params,
    )


# ---------------------------------------------------------------------------- model definitions


def _read_rigid_body_description(r: _Reader, layout: _Layout) -> RigidBodyDescription:
    version = layout.version
    name = r.cstr("rigid body name") if version >= (2, 0) else ""
    body_id = r.i32("rigid body id")
    parent_id = r.i32("rigid body parent id")
    offset = r.vec3("rigid body offset")
    orientation = (
        r.unpack(_QUAT, "rigid body orientation") if layout.rb_orientation else (0.0, 0.0, 0.0, 1.0)
    )
    markers: tuple[RigidBodyMarkerDescription, ...] = ()
    if version >= (3, 0):
        count = r.counted("rigid body marker definitions", 16)
        coords = r.floats(count * 3, "rigid body marker offsets")
        labels = r.unpack(struct.Struct(f"<{count}i"), "active labels") if count else ()
        names = (
            [r.cstr("rigid body marker name") for _ in range(count)]
            if version >= (4, 0)
            else [""] * count
        )
        markers = tuple(
            RigidBodyMarkerDescription(
                (coords[3 * i], coords[3 * i + 1], coords[3 * i + 2]), labels[i], names[i]
            )
            for i in range(count)
        )
    return RigidBodyDescription(name, body_id, parent_id, offset, markers, orientation)


def _read_description(r: _Reader, layout: _Layout, kind: int) -> Description:
    version = layout.version
    if kind == 0:
        name = r.cstr("marker set name")
        count = r.counted("marker set marker names", 1)
        return MarkerSetDescription(name, tuple(r.cstr("marker name") for _ in range(count)))
    if kind == 1:
        return _read_rigid_body_description(r, layout)
    if kind == 2:
        name = r.cstr("skeleton name")
        skeleton_id = r.i32("skeleton id")
        count = r.counted("skeleton bone definitions", 21)
        bones = tuple(_read_rigid_body_description(r, layout) for _ in range(count))
        return SkeletonDescription(name, skeleton_id, bones)
    if kind == 3 and version >= (3, 0):
        plate_id = r.i32("force plate id")
        serial = r.cstr("force plate serial")
        width, length = r.unpack(struct.Struct("<2f"), "force plate size")
        origin = r.vec3("force plate origin")
        matrix = r.floats(144, "force plate calibration matrix")
        corners = r.floats(12, "force plate corners")
        plate_type, data_type = r.unpack(struct.Struct("<2i"), "force plate types")
        count = r.counted("force plate channel names", 1)
        names = tuple(r.cstr("force plate channel name") for _ in range(count))
        return ForcePlateDescription(
            plate_id,
            serial,
            width,
            length,
            origin,
            tuple(matrix[i : i + 12] for i in range(0, 144, 12)),
            tuple((corners[i], corners[i + 1], corners[i + 2]) for i in range(0, 12, 3)),
            plate_type,
            data_type,
            names,
        )
    if kind == 4 and version >= (3, 0):
        device_id = r.i32("device id")
        name = r.cstr("device name")
        serial = r.cstr("device serial")
        device_type, data_type = r.unpack(struct.Struct("<2i"), "device types")
        count = r.counted("device channel names", 1)
        names = tuple(r.cstr("device channel name") for _ in range(count))
        return DeviceDescription(device_id, name, serial, device_type, data_type, names)
    if kind == 5:
        name = r.cstr("camera name")
        return CameraDescription(name, r.vec3("camera position"), r.unpack(_QUAT, "camera quat"))
    if kind == 6:
        name = r.cstr("asset name")
        asset_type, asset_id = r.unpack(struct.Struct("<2i"), "asset type and id")
        count = r.counted("asset bone definitions", 21)
        bones = tuple(_read_rigid_body_description(r, layout) for _ in range(count))
        count = r.counted("asset marker definitions", 1 + 4 + 12 + 4 + 2)
        markers = []
        for _ in range(count):
            marker_name = r.cstr("asset marker name")
            marker_id = r.i32("asset marker id")
            pos = r.vec3("asset marker position")
            size = r.f32("asset marker size")
            params = r.i16("asset marker params")
            markers.append(MarkerDescription(marker_name, marker_id, pos, size, params))
        return AssetDescription(name, asset_type, asset_id, bones, tuple(markers))
    raise PacketError("malformed", f"model definition of unknown type {kind} in NatNet {version}")


def _decode_model_definitions(r: _Reader, layout: _Layout) -> ModelDefinitions:
    count = r.counted("model definitions", 8 if layout.section_sizes else 4)
    descriptions = []
    for _ in range(count):
        kind = r.i32("model definition type")
        if layout.section_sizes:  # NatNet 4.1: each description carries its byte count
            size = r.i32("model definition byte count")
            if size < 0 or size > r.remaining():
                raise PacketError("malformed", f"model definition byte count {size}")
            end = r.pos + size
            outer_end, r.end = r.end, end
            if kind not in range(7) and not layout.strict:
                r.pos, r.end = end, outer_end
                continue
            description = _read_description(r, layout, kind)
            if r.pos != end and (layout.strict or r.pos > end):
                raise PacketError(
                    "malformed",
                    f"model definition type {kind}: byte count {size}, layout used "
                    f"{size - (end - r.pos)}",
                )
            r.pos, r.end = end, outer_end
        else:
            description = _read_description(r, layout, kind)
        descriptions.append(description)
    if r.remaining() and layout.strict:
        raise PacketError("malformed", f"{r.remaining()} bytes after the model definitions")
    return ModelDefinitions(tuple(descriptions))


# ---------------------------------------------------------------------------- command channel


def _read_sender(r: _Reader) -> tuple[str, NatNetVersion, NatNetVersion]:
    if r.remaining() < SENDER_BYTES:
        raise PacketError("truncated", f"sender block needs {SENDER_BYTES} bytes")
    raw_name = r.data[r.pos : r.pos + MAX_NAME_BYTES]
    name = raw_name.split(b"\0", 1)[0].decode("utf-8", "replace")  # junk after the NUL is ignored
    r.pos += MAX_NAME_BYTES
    app_version = NatNetVersion(*r.unpack(_VERSION, "app version"))
    natnet_version = NatNetVersion(*r.unpack(_VERSION, "NatNet version"))
    return name, app_version, natnet_version


def _decode_server_info(r: _Reader) -> ServerInfo:
    name, app_version, natnet_version = _read_sender(r)
    if r.remaining() < SERVER_INFO_BYTES - SENDER_BYTES:  # NatNet < 3.0: nothing more
        return ServerInfo(name, app_version, natnet_version)
    frequency = r.unpack(_U64, "clock frequency")[0]
    data_port = r.unpack(_U16, "data port")[0]
    multicast = bool(r.data[r.pos])
    r.pos += 1
    group = socket.inet_ntoa(r.data[r.pos : r.pos + 4])
    r.pos += 4
    return ServerInfo(name, app_version, natnet_version, frequency, data_port, multicast, group)


def _decode_connect(r: _Reader, message_id: int) -> ConnectRequest:
    if r.remaining() < SENDER_BYTES:  # some clients send an empty CONNECT
        return ConnectRequest(message_id, "", NatNetVersion(0), NatNetVersion(0))
    name, app_version, natnet_version = _read_sender(r)
    subscribed = bitstream = None
    if r.remaining() >= 5:  # NatNet 4 connection options
        subscribed = bool(r.data[r.pos])
        r.pos += 1
        bitstream = NatNetVersion(*r.unpack(_VERSION, "bitstream version"))
    return ConnectRequest(message_id, name, app_version, natnet_version, subscribed, bitstream)


def decode_packet(data: bytes, version: NatNetVersion | tuple[int, ...] | None = None) -> Message:
    """Decode one whole NatNet datagram (header + payload) read with NatNet `version`.

    `version` is needed for frames and model definitions only. Raises PacketError, and nothing
    else, for a datagram that is short, truncated, oversized, malformed or of an unknown type.
    """
    if not isinstance(data, bytes):
        data = bytes(data)
    if len(data) < HEADER_BYTES:
        raise PacketError("short_header", f"{len(data)} bytes, a header needs {HEADER_BYTES}")
    message_id, payload_bytes = HEADER.unpack_from(data, 0)
    end = HEADER_BYTES + payload_bytes
    if len(data) < end:
        raise PacketError(
            "truncated",
            f"message {message_id}: header says {payload_bytes} payload bytes, "
            f"datagram has {len(data) - HEADER_BYTES}",
        )
    if len(data) > end:
        raise PacketError(
            "oversized",
            f"message {message_id}: datagram has {len(data) - end} bytes more "
            f"than the {payload_bytes} its header declares",
        )
    r = _Reader(data, HEADER_BYTES, end)
    if message_id == MessageId.FRAMEOFDATA:
        return _decode_frame(r, _check_version(version, "a frame"))
    if message_id == MessageId.MODELDEF:
        return _decode_model_definitions(r, _check_version(version, "a model definition"))
    if message_id == MessageId.SERVERINFO:
        return _decode_server_info(r)
    if message_id == MessageId.ECHORESPONSE:
        stamp, ticks = r.unpack(_TWO_U64, "echo response")
        return EchoResponse(stamp, ticks)
    if message_id == MessageId.ECHOREQUEST:
        return EchoRequest(r.unpack(_U64, "echo request")[0])
    if message_id == MessageId.RESPONSE:
        return Response(data[HEADER_BYTES:end])
    if message_id == MessageId.UNRECOGNIZED_REQUEST:
        return UnrecognizedRequest(data[HEADER_BYTES:end])
    if message_id == MessageId.MESSAGESTRING:
        return MessageString(data[HEADER_BYTES:end].split(b"\0", 1)[0].decode("utf-8", "replace"))
    if message_id == MessageId.REQUEST:
        return Request(data[HEADER_BYTES:end].split(b"\0", 1)[0].decode("utf-8", "replace"))
    if message_id in (MessageId.CONNECT, MessageId.DISCOVERY):
        return _decode_connect(r, message_id)
    if message_id in (
        MessageId.KEEPALIVE,
        MessageId.REQUEST_MODELDEF,
        MessageId.REQUEST_FRAMEOFDATA,
        MessageId.DISCONNECT,
        MessageId.DISCONNECTBYTIMEOUT,
    ):
        return EmptyMessage(message_id)
    raise PacketError("unknown_message", f"message id {message_id} is not a NatNet message")


def parse_packet(
    data: bytes, version: NatNetVersion | tuple[int, ...] | None = None
) -> Message | Rejected:
    """Like `decode_packet`, but never raises: a bad datagram comes back as `Rejected`.

    An unexpected exception (a decoder bug) is also returned, with reason "internal_error", so
    that a receive loop survives it and counts it.
    """
    message_id = int.from_bytes(data[:2], "little") if len(data) >= 2 else None
    try:
        return decode_packet(data, version)
    except PacketError as err:
        return Rejected(err.reason, err.detail, message_id, len(data))
    except Exception as err:  # a bug in the decoder must not stop the receive loop
        return Rejected("internal_error", repr(err), message_id, len(data))
