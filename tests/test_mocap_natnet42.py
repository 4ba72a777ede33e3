"""NatNet 4.2 rigid-body descriptions carry an orientation (qx, qy, qz, qw) (review25G).

Vendor fact: NaturalPoint's NatNet SDK Python sample (NatNetClient.py, "Copyright (c) 2025
NaturalPoint", the one whose NAT_CONNECT asks for bitstream 4.2.0.0) decodes a rigid-body
description for `major == 4 and minor >= 2` with `__unpack_rigid_body_descript_4_2_to_current`:
name, id, parent id, position offset (3 float32), **rotation (4 float32)**, marker count, the
marker offsets, active labels and names. For 4.0/4.1 (`__unpack_rigid_body_descript_4_n_4_1`)
the marker count follows the position directly. The MODELDEF framing (count, then per
description int32 type + int32 byte count) is the 4.1 one in both.

robotctl's decoder read NatNet newer than 4.1 with the 4.1 layout, leniently: for 4.2 it took
the quaternion's qx as the marker count. With the identity orientation (qx = 0.0) every rigid
body silently lost its markers (the byte count let the rest be skipped); with a rotated pivot
(qx != 0) the count was huge and the whole NAT_MODELDEF was rejected as malformed, and asked for
again every 0.5 s for the whole session.

The first packets below are built from the SDK's layout, not from sim_backend.
"""

from __future__ import annotations

import struct

import pytest

from robot_ctl.mocap.decoder import parse_packet
from robot_ctl.mocap.packets import (
    FrameOfData,
    ModelDefinitions,
    NatNetVersion,
    RigidBodyDescription,
)
from sim_backend.natnet_server import SimNatNetServer

MARKERS = [
    ((0.01, 0.02, 0.03), 11, "M1"),
    ((-0.04, 0.05, 0.0), 12, "M2"),
    ((0.0, -0.06, 0.07), 13, "M3"),
]


def _rigid_body_42(name: str, body_id: int, quat: tuple[float, float, float, float]) -> bytes:
    out = name.encode() + b"\0"
    out += struct.pack("<ii", body_id, -1)
    out += struct.pack("<3f", 0.1, 0.2, 0.3)  # position offset
    out += struct.pack("<4f", *quat)  # NatNet 4.2+: orientation
    out += struct.pack("<i", len(MARKERS))
    out += b"".join(struct.pack("<3f", *m[0]) for m in MARKERS)
    out += b"".join(struct.pack("<i", m[1]) for m in MARKERS)
    out += b"".join(m[2].encode() + b"\0" for m in MARKERS)
    return out


def _modeldef_41_framing(descriptions: list[tuple[int, bytes]]) -> bytes:
    payload = struct.pack("<i", len(descriptions))
    for kind, body in descriptions:
        payload += struct.pack("<ii", kind, len(body)) + body
    return struct.pack("<HH", 5, len(payload)) + payload


def _decode(quat: tuple[float, float, float, float]) -> object:
    packet = _modeldef_41_framing([(1, _rigid_body_42("robot", 7, quat))])
    return parse_packet(packet, NatNetVersion(4, 2))


def test_natnet42_rigid_body_description_keeps_its_markers_identity_pivot() -> None:
    message = _decode((0.0, 0.0, 0.0, 1.0))
    assert isinstance(message, ModelDefinitions), message
    (body,) = message.rigid_bodies
    assert isinstance(body, RigidBodyDescription)
    assert body.name == "robot" and body.id == 7
    assert [m.name for m in body.markers] == ["M1", "M2", "M3"], body.markers
    assert [m.active_label for m in body.markers] == [11, 12, 13]


def test_natnet42_rigid_body_description_with_a_rotated_pivot_is_not_rejected() -> None:
    message = _decode((0.38268343, 0.0, 0.0, 0.9238795))
    assert isinstance(message, ModelDefinitions), message
    (body,) = message.rigid_bodies
    assert len(body.markers) == 3
    assert body.orientation == pytest.approx((0.38268343, 0.0, 0.0, 0.9238795))


def test_the_simulated_motive_speaks_4_2_and_its_packets_decode() -> None:
    """`sim mocap --natnet 4.2`: model definitions with the pivots' orientation, frames as 4.1."""
    server = SimNatNetServer(natnet_version="4.2")
    v42 = NatNetVersion(4, 2)
    models = parse_packet(server.model_definitions_packet(), v42)
    assert isinstance(models, ModelDefinitions)
    assert models.rigid_bodies and all(b.markers for b in models.rigid_bodies)
    assert {b.orientation for b in models.rigid_bodies} == {(0.0, 0.0, 0.0, 1.0)}
    frame = server.frame_packet(5, 0, 0)
    decoded = parse_packet(frame, v42)
    assert isinstance(decoded, FrameOfData) and decoded.frame_number == 5
    assert frame == SimNatNetServer(natnet_version="4.1").frame_packet(5, 0, 0)
