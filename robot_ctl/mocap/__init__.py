"""robot_ctl.mocap: NatNet (OptiTrack Motive) ingest.

- `packets`: message ids, `NatNetVersion`, decoded message types (`FrameOfData.to_message()`).
- `decoder`: `decode_packet` (raises `PacketError`) and `parse_packet` (never raises).
- `client`: `NatNetClient`, the command channel plus a receive thread calling `on_frame`.
- `clock`: `ClockSync`, server clock → controller monotonic clock from echo round trips.
"""

from __future__ import annotations

from robot_ctl.mocap.client import ClientStats, MocapError, NatNetClient
from robot_ctl.mocap.clock import ClockEstimate, ClockSync, EchoSample
from robot_ctl.mocap.decoder import PacketError, decode_packet, parse_packet
from robot_ctl.mocap.packets import (
    FrameOfData,
    LabeledMarker,
    MessageId,
    ModelDefinitions,
    NatNetVersion,
    Rejected,
    RigidBody,
    ServerInfo,
)

__all__ = [
    "ClientStats",
    "ClockEstimate",
    "ClockSync",
    "EchoSample",
    "FrameOfData",
    "LabeledMarker",
    "MessageId",
    "MocapError",
    "ModelDefinitions",
    "NatNetClient",
    "NatNetVersion",
    "PacketError",
    "Rejected",
    "RigidBody",
    "ServerInfo",
    "decode_packet",
    "parse_packet",
]
