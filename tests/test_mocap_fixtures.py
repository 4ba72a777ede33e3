"""Real Motive captures (tests/fixtures/natnet) decode with exactly the values in their README."""

from __future__ import annotations

import hashlib
import itertools
import re
import socket
import struct
import threading
import time
from pathlib import Path

import pytest
from natnet_fixtures import NATNET_FIXTURES
from pcapng_reader import PcapngStats, read_udp_datagrams
from ports import free_udp_port

from robot_ctl.mocap.client import NatNetClient
from robot_ctl.mocap.decoder import PacketError, decode_packet
from robot_ctl.mocap.packets import (
    ConnectRequest,
    EchoRequest,
    EchoResponse,
    EmptyMessage,
    FrameOfData,
    MarkerSetDescription,
    MessageId,
    ModelDefinitions,
    NatNetVersion,
    Request,
    Response,
    RigidBodyDescription,
    ServerInfo,
    UnrecognizedRequest,
)

FIXTURES = NATNET_FIXTURES

V25, V26, V27, V29, V30, V41 = (
    NatNetVersion.parse(v) for v in ("2.5", "2.6", "2.7", "2.9", "3.0", "4.1")
)
# Frame fixtures and the one version (among distinct frame layouts) they were captured with.
FRAME_FIXTURES = {
    "optirx__frame-motive-1.5.0-001.bin": V25,
    "optirx__frame-motive-1.6b2-001.bin": V26,
    "optirx__frame-motive-1.7.2-001.bin": V27,
    "optirx__frame-motive-1.9.0-001.bin": V29,
    "python_natnet__mocapframe_packet_v3.bin": V30,
    "python_natnet__mocapframe_packet_occluded_v3.bin": V30,
}
# The SHA-256 list of the fixtures README, read from the README itself.
SHA256 = dict(
    (name, digest)
    for digest, name in re.findall(
        r"^([0-9a-f]{64})  (\S+)$", (FIXTURES / "README.md").read_text(), re.MULTILINE
    )
)
FIRST_FRAME, LAST_FRAME = 162734, 163251


def fixture(name: str) -> bytes:
    return (FIXTURES / name).read_bytes()


def frame(name: str) -> FrameOfData:
    message = decode_packet(fixture(name), FRAME_FIXTURES[name])
    assert isinstance(message, FrameOfData)
    return message


@pytest.fixture(scope="module")
def capture() -> list:
    return read_udp_datagrams(FIXTURES / "python_natnet__traffic.pcapng")


@pytest.mark.parametrize("name", sorted(SHA256))
def test_fixture_files_are_the_documented_ones(name: str) -> None:
    assert len(SHA256) == 10
    assert hashlib.sha256(fixture(name)).hexdigest() == SHA256[name]


def test_v3_frame_has_the_readme_values() -> None:
    f = frame("python_natnet__mocapframe_packet_v3.bin")
    assert f.frame_number == FIRST_FRAME
    assert f.marker_sets == ()
    assert len(f.legacy_markers) == 5
    (body,) = f.rigid_bodies
    assert body.id == 2
    assert body.error == pytest.approx(0.000515, abs=5e-7)
    assert body.params == 0x1 and body.tracking_valid is True
    assert body.markers == ()  # no per-body markers from NatNet 3.0
    assert f.skeletons == () and f.force_plates == () and f.devices == ()
    assert len(f.labeled_markers) == 6
    for member, marker in enumerate(f.labeled_markers[:5], start=1):
        assert (marker.model_id, marker.marker_id, marker.params) == (2, member, 0x0A)
        assert marker.residual is not None and marker.residual > 0
    unlabeled = f.labeled_markers[5]
    assert (unlabeled.id, unlabeled.model_id, unlabeled.marker_id) == (50007, 0, 50007)
    assert unlabeled.params == 0x12 and not unlabeled.occluded
    assert (f.timecode, f.timecode_subframe) == (0, 0)
    assert f.timestamp == pytest.approx(1356.1167, abs=1e-4)
    assert f.stamp_camera_mid_exposure == 1416497730518
    assert f.stamp_data_received == 1416497745808
    assert f.stamp_transmit == 1416497748722
    assert f.precision_timestamp_secs is None
    assert f.params == 0 and not f.tracked_models_changed and not f.is_recording
    assert f.software_latency is None


def test_v3_frame_to_message_carries_markers_in_metres() -> None:
    f = frame("python_natnet__mocapframe_packet_v3.bin")
    message = f.to_message()
    assert message["frame_number"] == FIRST_FRAME
    assert message["stamp_camera_mid_exposure"] == 1416497730518
    assert message["timestamp"] == pytest.approx(1356.1167, abs=1e-4)
    markers = message["labeled_markers"]
    assert [m["id"] for m in markers] == [m.id for m in f.labeled_markers]
    assert markers[0]["pos"] == pytest.approx([0.12721622, 1.50502753, -0.88582838])
    assert all(len(m["pos"]) == 3 for m in markers)


def test_occluded_v3_frame_has_the_readme_values() -> None:
    f = frame("python_natnet__mocapframe_packet_occluded_v3.bin")
    assert f.frame_number == 269007
    assert [s.name for s in f.marker_sets] == ["FakeTree", "all"]
    assert [len(s.positions) for s in f.marker_sets] == [5, 5]
    assert [b.id for b in f.rigid_bodies] == [7]
    assert [(m.model_id, m.marker_id) for m in f.labeled_markers] == [
        (7, 2),
        (7, 3),
        (7, 4),
        (7, 5),
    ]
    assert f.labeled_markers[0].params == 0x0B and f.labeled_markers[0].occluded
    assert not any(m.occluded for m in f.labeled_markers[1:])
    tree = f.marker_sets[0].positions
    labeled = [m.pos for m in f.labeled_markers]
    assert labeled == list(tree[1:])  # marker 1 exists only in the marker set
    assert tree[0] not in labeled
    assert f.timestamp == pytest.approx(8966.9, abs=1e-6)


def test_v3_server_info_has_the_readme_values() -> None:
    raw = fixture("python_natnet__serverinfo_packet_v3.bin")
    info = decode_packet(raw)
    assert isinstance(info, ServerInfo)
    assert info.app_name == "Motive"
    assert any(raw[4 + len("Motive") + 1 : 4 + 256])  # the junk after the NUL is really there
    assert info.app_version == (2, 1, 0, 0)
    assert info.natnet_version == (3, 0, 0, 0)
    assert info.high_res_clock_frequency == 3312787
    assert info.data_port == 1511
    assert info.multicast is True
    assert info.multicast_group == "239.255.42.99"


def test_v3_model_definitions_have_the_readme_values() -> None:
    defs = decode_packet(fixture("python_natnet__modeldef_packet_v3.bin"), V30)
    assert isinstance(defs, ModelDefinitions)
    body, quad, everything = defs.descriptions
    assert isinstance(body, RigidBodyDescription)
    assert (body.name, body.id, body.parent_id, body.offset) == ("RaceQuad", 2, -1, (0.0, 0.0, 0.0))
    assert len(body.markers) == 5
    assert [m.active_label for m in body.markers] == [0] * 5
    assert isinstance(quad, MarkerSetDescription) and isinstance(everything, MarkerSetDescription)
    assert (quad.name, quad.marker_names) == ("RaceQuad", tuple(f"Marker{i}" for i in range(1, 6)))
    assert everything.name == "all"
    assert everything.marker_names == tuple(f"RaceQuad_{i}" for i in range(1, 6))
    assert defs.to_message()["rigid_bodies"][0]["name"] == "RaceQuad"


def test_natnet_2_5_frame_has_the_readme_values() -> None:
    f = frame("optirx__frame-motive-1.5.0-001.bin")
    assert f.frame_number == 92881
    assert [s.name for s in f.marker_sets] == ["Rigid Body 1", "all"]
    assert [len(s.positions) for s in f.marker_sets] == [3, 3]
    assert len(f.legacy_markers) == 2
    (body,) = f.rigid_bodies
    assert body.id == 1
    assert [m.id for m in body.markers] == [1, 2, 3]
    assert [m.size for m in body.markers] == pytest.approx([0.024] * 3)
    assert body.error is not None and body.params is None and body.tracking_valid is None
    assert len(f.labeled_markers) == 3
    assert all(m.params is None and m.residual is None for m in f.labeled_markers)
    assert f.software_latency == pytest.approx(775.30, abs=0.01)
    assert (f.timecode, f.timecode_subframe) == (0, 0)
    assert f.timestamp is None and f.params is None and f.stamp_camera_mid_exposure is None


def test_natnet_2_6_frame_has_a_float_timestamp_and_params() -> None:
    f = frame("optirx__frame-motive-1.6b2-001.bin")
    assert f.frame_number == 23796
    (body,) = f.rigid_bodies
    assert body.params is not None and len(body.markers) == 3
    assert all(m.params is not None for m in f.labeled_markers)
    assert f.timestamp == pytest.approx(199.665, abs=1e-3)
    assert f.software_latency == f.timestamp  # the "latency" float holds the timestamp
    assert f.params == 0


def test_natnet_2_7_frame_has_a_double_timestamp() -> None:
    f = frame("optirx__frame-motive-1.7.2-001.bin")
    assert f.frame_number == 411213
    assert [s.name for s in f.marker_sets] == ["Rigid Body 1", "all"]
    assert len(f.legacy_markers) == 2
    (body,) = f.rigid_bodies
    assert body.params == 0x1 and len(body.markers) == 3
    assert [m.params for m in f.labeled_markers] == [0x2] * 3
    assert f.software_latency == pytest.approx(3426.775, abs=1e-3)
    assert (f.timecode, f.timecode_subframe) == (0, 0)
    assert f.timestamp == 3426.775  # float64 on the wire: exact
    assert f.params == 0


def test_natnet_2_9_server_info_has_no_clock_fields() -> None:
    raw = fixture("optirx__frame-motive-1.9.0-000.bin")
    assert struct.unpack_from("<HH", raw) == (MessageId.SERVERINFO, 264)
    info = decode_packet(raw)
    assert isinstance(info, ServerInfo)
    assert (info.app_name, info.app_version, info.natnet_version) == (
        "NatNetLib",
        (2, 9, 0, 0),
        (2, 9, 0, 0),
    )
    assert info.high_res_clock_frequency is None and info.data_port is None


def test_natnet_2_9_frame_has_the_readme_values() -> None:
    f = frame("optirx__frame-motive-1.9.0-001.bin")
    assert f.frame_number == 11823217
    assert [s.name for s in f.marker_sets] == ["Triangle", "all"]
    assert f.legacy_markers == ()
    (body,) = f.rigid_bodies
    assert body.id == 2 and len(body.markers) == 3
    assert [m.id for m in f.labeled_markers] == [(2 << 16) | i for i in (1, 2, 3)]
    assert [m.params for m in f.labeled_markers] == [0x0A] * 3
    assert f.force_plates == ()
    assert (f.timecode, f.timecode_subframe) == (0, 0)
    assert f.timestamp == pytest.approx(98526.808, abs=1e-3)
    assert f.params == 0


@pytest.mark.parametrize("name", sorted(FRAME_FIXTURES))
def test_frames_decode_only_with_their_own_version(name: str) -> None:
    own = FRAME_FIXTURES[name]
    for version in (V25, V26, V27, V29, V30, V41):
        if version == own:
            continue
        with pytest.raises(PacketError):
            decode_packet(fixture(name), version)


def test_frame_without_a_version_is_refused() -> None:
    with pytest.raises(PacketError) as err:
        decode_packet(fixture("python_natnet__mocapframe_packet_v3.bin"), None)
    assert err.value.reason == "no_version"


# ---------------------------------------------------------------------------- the capture


def frames_of(capture: list) -> list:
    return [d for d in capture if struct.unpack_from("<H", d.payload)[0] == MessageId.FRAMEOFDATA]


def test_capture_holds_518_consecutive_multicast_frames(capture: list) -> None:
    stats = PcapngStats()
    all_datagrams = read_udp_datagrams(FIXTURES / "python_natnet__traffic.pcapng", stats)
    assert stats.packet_blocks == 550 and stats.udp_datagrams == 550
    span_s = (all_datagrams[-1].timestamp_ns - all_datagrams[0].timestamp_ns) / 1e9
    assert span_s == pytest.approx(6.8, abs=0.1)
    frames = frames_of(capture)
    assert len(frames) == 518 and len(all_datagrams) == 550
    assert {(d.src, d.src_port, d.dst, d.dst_port) for d in frames} == {
        ("192.168.0.106", 1511, "239.255.42.99", 1511)
    }
    decoded = [decode_packet(d.payload, V30) for d in frames]
    numbers = [f.frame_number for f in decoded]
    assert numbers == list(range(FIRST_FRAME, LAST_FRAME + 1))
    assert frames[0].index == 10
    assert frames[0].payload == fixture("python_natnet__mocapframe_packet_v3.bin")
    # 120 Hz: Motive timestamps step by 1/120 s, capture times are increasing.
    steps = [b.timestamp - a.timestamp for a, b in itertools.pairwise(decoded)]
    assert all(s == pytest.approx(1 / 120, abs=1e-6) for s in steps)
    times = [d.timestamp_ns for d in frames]
    assert times == sorted(times)
    assert (times[-1] - times[0]) / 1e9 == pytest.approx(517 / 120, rel=0.02)


def test_capture_command_traffic_decodes(capture: list) -> None:
    messages = [(d, decode_packet(d.payload, V30)) for d in capture if d.payload[0] != 7]
    by_id: dict[int, list] = {}
    for d, m in messages:
        by_id.setdefault(struct.unpack_from("<H", d.payload)[0], []).append((d, m))
    (discovery,) = by_id[MessageId.DISCOVERY]
    assert isinstance(discovery[1], ConnectRequest) and discovery[1].name == "NatNetLib"
    assert discovery[0].dst == "192.168.0.255" and discovery[0].dst_port == 1510
    (connect,) = by_id[MessageId.CONNECT]
    assert isinstance(connect[1], ConnectRequest)
    assert (connect[1].name, connect[1].app_version, connect[1].natnet_version) == (
        "NatNetLib",
        (3, 0, 0, 0),
        (3, 0, 0, 0),
    )
    infos = [m for _, m in by_id[MessageId.SERVERINFO]]
    assert len(infos) == 2
    assert all(i.app_name == "Motive" and i.high_res_clock_frequency == 3312787 for i in infos)
    requests = [m.command for _, m in by_id[MessageId.REQUEST]]
    assert requests[1:] == ["FrameRate", "AnalogSamplesPerMocapFrame", "TestRequest"]
    responses = [m for _, m in by_id[MessageId.RESPONSE]]
    assert all(isinstance(r, Response) for r in responses)
    assert responses[1].as_float == 120.0
    assert responses[2].as_int == 0
    (unrecognized,) = by_id[MessageId.UNRECOGNIZED_REQUEST]
    assert isinstance(unrecognized[1], UnrecognizedRequest)
    (request_modeldef,) = by_id[MessageId.REQUEST_MODELDEF]
    assert request_modeldef[1] == EmptyMessage(MessageId.REQUEST_MODELDEF)
    (modeldef,) = by_id[MessageId.MODELDEF]
    assert modeldef[0].payload == fixture("python_natnet__modeldef_packet_v3.bin")
    assert isinstance(modeldef[1], ModelDefinitions)
    echo_requests = [m for _, m in by_id[MessageId.ECHOREQUEST]]
    echo_responses = [m for _, m in by_id[MessageId.ECHORESPONSE]]
    assert len(echo_requests) == len(echo_responses) == 9
    assert all(isinstance(m, EchoRequest) for m in echo_requests)
    assert all(isinstance(m, EchoResponse) for m in echo_responses)
    assert [r.client_stamp for r in echo_requests] == [r.client_stamp for r in echo_responses]
    ticks = [r.server_ticks for r in echo_responses]
    assert ticks == sorted(ticks)
    assert isinstance(by_id[MessageId.REQUEST][0][1], Request)


def test_capture_frames_replayed_over_loopback_arrive_without_loss(capture: list) -> None:
    frames = frames_of(capture)
    received: list[tuple[bytes, int, int]] = []
    done = threading.Event()

    def on_frame(f: FrameOfData, raw: bytes, receive_ns: int, source: tuple[str, int]) -> None:
        received.append((raw, f.frame_number, source[1]))
        if len(received) == len(frames):
            done.set()

    client = NatNetClient(
        "127.0.0.1",
        data_port=free_udp_port(),
        on_frame=on_frame,
        natnet_version="3.0",
        use_command_channel=False,
        socket_buffer_bytes=8 * 1024 * 1024,
    )
    with client, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        sender.bind(("127.0.0.1", 0))
        sender_port = sender.getsockname()[1]
        destination = client.data_address
        for i, d in enumerate(frames):
            sender.sendto(d.payload, destination)
            if i % 16 == 15:
                time.sleep(0.002)  # pace modestly
        assert done.wait(5.0), f"only {len(received)} of {len(frames)} frames arrived"
        stats = client.stats
    assert [r[0] for r in received] == [d.payload for d in frames]
    assert [r[1] for r in received] == list(range(FIRST_FRAME, LAST_FRAME + 1))
    assert {r[2] for r in received} == {sender_port}
    assert stats.frames == 518 and stats.frame_gaps == 0 and stats.rejected_total == 0
    assert stats.first_frame_number == FIRST_FRAME and stats.last_frame_number == LAST_FRAME


# ---------------------------------------------------------------------------- pcapng reader


def _block(endian: str, block_type: int, body: bytes) -> bytes:
    body += b"\0" * (-len(body) % 4)
    total = 12 + len(body)
    return struct.pack(endian + "II", block_type, total) + body + struct.pack(endian + "I", total)


def _ipv4_udp(payload: bytes, flags_fragment: int = 0) -> bytes:
    udp = struct.pack(">HHHH", 1511, 50000, 8 + len(payload), 0) + payload
    header = struct.pack(
        ">BBHHHBBH4s4s",
        0x45,
        0,
        20 + len(udp),
        1,
        flags_fragment,
        64,
        17,
        0,
        bytes([10, 0, 0, 1]),
        bytes([10, 0, 0, 2]),
    )
    return header + udp


def _pcapng(endian: str, link_type: int, packets: list[bytes], tsresol: int = 9) -> bytes:
    shb = struct.pack(endian + "IHHq", 0x1A2B3C4D, 1, 0, -1)
    option = struct.pack(endian + "HH", 9, 1) + bytes([tsresol]) + b"\0\0\0"
    idb = (
        struct.pack(endian + "HHI", link_type, 0, 65535) + option + struct.pack(endian + "HH", 0, 0)
    )
    out = _block(endian, 0x0A0D0D0A, shb) + _block(endian, 1, idb)
    for i, packet in enumerate(packets):
        ticks = 1_700_000_000_000_000_000 + i  # ns, with if_tsresol 9
        epb = struct.pack(
            endian + "IIIII", 0, ticks >> 32, ticks & 0xFFFFFFFF, len(packet), len(packet)
        )
        out += _block(endian, 6, epb + packet)
    return out


@pytest.mark.parametrize("endian", ["<", ">"])
def test_pcapng_reader_handles_both_byte_orders_and_raw_ip(endian: str, tmp_path: Path) -> None:
    payload = fixture("python_natnet__mocapframe_packet_v3.bin")
    fragment = _ipv4_udp(payload, flags_fragment=0x2000)  # more fragments follow: skipped
    path = tmp_path / "capture.pcapng"
    path.write_bytes(_pcapng(endian, 101, [_ipv4_udp(payload), fragment, b"\x60" + b"\0" * 39]))
    stats = PcapngStats()
    (datagram,) = read_udp_datagrams(path, stats)
    assert datagram.payload == payload
    assert (datagram.src, datagram.src_port, datagram.dst, datagram.dst_port) == (
        "10.0.0.1",
        1511,
        "10.0.0.2",
        50000,
    )
    assert datagram.timestamp_ns == 1_700_000_000_000_000_000
    assert stats.skipped_fragments == 1 and stats.skipped_not_udp == 1


def test_pcapng_reader_refuses_files_that_are_not_pcapng(tmp_path: Path) -> None:
    from robot_ctl.errors import DataError

    not_pcapng = tmp_path / "frame.bin"
    not_pcapng.write_bytes(fixture("python_natnet__mocapframe_packet_v3.bin"))
    with pytest.raises(DataError) as err:
        read_udp_datagrams(not_pcapng)
    assert "not a pcapng file" in str(err.value)
    cut = tmp_path / "cut.pcapng"
    cut.write_bytes(fixture("python_natnet__traffic.pcapng")[:5000])
    with pytest.raises(DataError) as err:
        read_udp_datagrams(cut)
    assert "impossible length" in str(err.value) and err.value.fix
    with pytest.raises(DataError):
        read_udp_datagrams(tmp_path / "missing.pcapng")


def test_to_message_is_strict_json_even_with_nan_on_the_wire() -> None:
    import json

    raw = bytearray(fixture("python_natnet__mocapframe_packet_v3.bin"))
    struct.pack_into("<f", raw, 16, float("nan"))  # x of the first legacy marker
    message = decode_packet(bytes(raw), V30).to_message()
    assert message["legacy_markers"][0][0] is None
    json.dumps(message, allow_nan=False)  # raises on NaN
