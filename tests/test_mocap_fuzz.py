"""Fuzzing the NatNet decoder: mutated and random datagrams for every supported version.

The top-level entry point `parse_packet` must return a message or a counted `Rejected`, never
raise; a rejection must come from the decoder's own checks (`PacketError`), never from a crash
inside it ("internal_error"); no datagram may hang the decoder or make it allocate more than a
small multiple of its own size.
"""

from __future__ import annotations

import random
import struct
import time
import tracemalloc

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from natnet_fixtures import NATNET_FIXTURES
from pcapng_reader import read_udp_datagrams

from robot_ctl.mocap.decoder import parse_packet
from robot_ctl.mocap.packets import MessageId, NatNetVersion, Rejected
from sim_backend.natnet_server import (
    SimAnalog,
    SimAsset,
    SimFrame,
    SimMarker,
    SimNatNetServer,
    SimRigidBody,
    encode_frame,
)

FIXTURES = NATNET_FIXTURES
VERSIONS = [
    None,
    NatNetVersion(1, 0),  # unsupported
    NatNetVersion(2, 5),
    NatNetVersion(2, 6),
    NatNetVersion(2, 7),
    NatNetVersion(2, 9),
    NatNetVersion(2, 11),
    NatNetVersion(3, 0),
    NatNetVersion(4, 0),
    NatNetVersion(4, 1),
    NatNetVersion(4, 2),  # newer than the known layout: the lenient path
]
DECODER_REASONS = {
    "short_header",
    "truncated",
    "oversized",
    "malformed",
    "unknown_message",
    "no_version",
    "unsupported_version",
}
SPECIAL_INT32 = [0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 0x10000000, 0x00FFFFFF, 0x0000FFFF, 1, 0]
MUTATED_PER_RUN = 12_000


def _corpus(with_capture_frames: bool) -> list[bytes]:
    packets = {p.read_bytes() for p in FIXTURES.glob("*.bin")}
    for d in read_udp_datagrams(FIXTURES / "python_natnet__traffic.pcapng"):
        if with_capture_frames or d.payload[0] != MessageId.FRAMEOFDATA:
            packets.add(d.payload)
    body = SimRigidBody(1, (0.1, 0.2, 0.3), (0, 0, 0, 1), 0.001, 1)
    rich = SimFrame(
        frame_number=5,
        marker_sets=[("all", [(1.0, 2.0, 3.0), (4.0, 5.0, 6.0)])],
        legacy_markers=[(0.0, 0.0, 1.0)],
        rigid_bodies=[body, body],
        skeletons=[(3, [body])],
        assets=[SimAsset(4, [body], [SimMarker(9, (1, 1, 1))])],
        labeled_markers=[SimMarker((1 << 16) | 1, (0.1, 0.2, 0.3)), SimMarker(50000, (0, 0, 0))],
        force_plates=[SimAnalog(1, [[1.0, 2.0], [3.0]])],
        devices=[SimAnalog(2, [[4.0]])],
        stamp_mid_exposure=10,
        stamp_data_received=11,
        stamp_transmit=12,
        precision_secs=13,
        precision_frac_secs=14,
    )
    for version in ((3, 0), (4, 0), (4, 1)):
        frame = rich if version >= (4, 1) else SimFrame(**{**_fields(rich), "assets": []})
        packets.add(encode_frame(frame, version))
        server = SimNatNetServer(natnet_version=f"{version[0]}.{version[1]}")
        packets.add(server.model_definitions_packet())
        packets.add(server.server_info_packet())
    return sorted(packets)


def _fields(frame: SimFrame) -> dict:
    return {name: getattr(frame, name) for name in SimFrame.__slots__}


CORPUS = _corpus(with_capture_frames=True)
SMALL_CORPUS = _corpus(with_capture_frames=False)  # one packet of each kind


def _fix_header(packet: bytearray) -> None:
    if len(packet) >= 4:
        struct.pack_into("<H", packet, 2, min(len(packet) - 4, 0xFFFF))


def _mutate(rng: random.Random, packet: bytes) -> bytes:
    data = bytearray(packet)
    kind = rng.randrange(7)
    if kind == 0:  # truncation
        del data[rng.randrange(len(data) + 1) :]
    elif kind == 1:  # bit flips
        for _ in range(rng.randint(1, 8)):
            if data:
                i = rng.randrange(len(data))
                data[i] ^= 1 << rng.randrange(8)
    elif kind == 2 and len(data) >= 8:  # a huge or odd count somewhere
        offset = rng.randrange(4, len(data) - 3)
        struct.pack_into("<I", data, offset, rng.choice([*SPECIAL_INT32, rng.getrandbits(32)]))
    elif kind == 3:  # insertion
        i = rng.randrange(len(data) + 1)
        data[i:i] = rng.randbytes(rng.randint(1, 16))
    elif kind == 4 and len(data) > 4:  # deletion
        i = rng.randrange(4, len(data))
        del data[i : i + rng.randint(1, 16)]
    elif kind == 5:  # splice two packets
        other = rng.choice(CORPUS)
        data = data[: rng.randrange(len(data) + 1)] + bytearray(
            other[rng.randrange(len(other) + 1) :]
        )
    else:  # random payload behind a plausible header
        message_id = rng.choice([*list(MessageId), rng.getrandbits(16)])
        data = bytearray(struct.pack("<HH", message_id, 0) + rng.randbytes(rng.randrange(600)))
    if rng.random() < 0.7:  # most mutants get a consistent header so they reach deep code
        _fix_header(data)
    return bytes(data)


def _check(result: object) -> None:
    if isinstance(result, Rejected):
        assert result.reason in DECODER_REASONS, f"decoder crashed: {result.detail}"


def test_mutated_and_random_packets_never_crash_or_hang() -> None:
    rng = random.Random(20240611)
    accepted = rejected = 0
    slowest = 0.0
    started = time.perf_counter()
    for _ in range(MUTATED_PER_RUN):
        packet = _mutate(rng, rng.choice(CORPUS))
        for version in rng.sample(VERSIONS, 2):
            t0 = time.perf_counter()
            result = parse_packet(packet, version)
            slowest = max(slowest, time.perf_counter() - t0)
            _check(result)
            if isinstance(result, Rejected):
                rejected += 1
            else:
                accepted += 1
    elapsed = time.perf_counter() - started
    assert accepted + rejected == 2 * MUTATED_PER_RUN
    assert accepted > 500 and rejected > 5000  # both paths really exercised
    assert slowest < 0.25, f"one datagram took {slowest:.3f} s to parse"
    assert elapsed < 30


def test_huge_counts_everywhere_allocate_nothing_big() -> None:
    """Every aligned int32 of one packet of each kind set to a huge count: little memory used."""
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        baseline = tracemalloc.get_traced_memory()[0]
        parsed = 0
        for packet in SMALL_CORPUS:
            for offset in range(4, len(packet) - 3, 4):
                for value in (0x7FFFFFFF, 0x01000000, 0xFFFFFFFF):
                    data = bytearray(packet)
                    struct.pack_into("<I", data, offset, value)
                    for version in (NatNetVersion(2, 9), NatNetVersion(3, 0), NatNetVersion(4, 1)):
                        _check(parse_packet(bytes(data), version))
                        parsed += 1
        peak = tracemalloc.get_traced_memory()[1] - baseline
    finally:
        tracemalloc.stop()
    assert parsed > 5000
    assert peak < 2 * 1024 * 1024, f"peak allocation {peak} bytes"


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    message_id=st.sampled_from([*list(MessageId), 0xFFFF]),
    payload=st.binary(max_size=400),
    version=st.sampled_from(VERSIONS),
    fix_header=st.booleans(),
)
def test_random_payloads_never_crash(
    message_id: int, payload: bytes, version, fix_header: bool
) -> None:
    data = bytearray(struct.pack("<HH", message_id, 0) + payload)
    if fix_header:
        _fix_header(data)
    _check(parse_packet(bytes(data), version))


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    packet=st.sampled_from(CORPUS),
    edits=st.lists(st.tuples(st.integers(0, 2000), st.integers(0, 255)), min_size=1, max_size=8),
    cut=st.integers(0, 2000),
    version=st.sampled_from(VERSIONS),
)
def test_edited_real_packets_never_crash(packet: bytes, edits, cut: int, version) -> None:
    data = bytearray(packet)
    for offset, value in edits:
        data[offset % len(data)] = value
    del data[max(4, cut % (len(data) + 1)) :]
    _fix_header(data)
    _check(parse_packet(bytes(data), version))


@pytest.mark.parametrize("length", [0, 1, 3])
def test_short_datagrams_are_counted_rejections(length: int) -> None:
    result = parse_packet(b"\x07" * length, NatNetVersion(4, 1))
    assert isinstance(result, Rejected) and result.reason == "short_header"


def test_a_huge_count_is_refused_before_anything_is_read() -> None:
    packet = bytearray((FIXTURES / "python_natnet__mocapframe_packet_v3.bin").read_bytes())
    struct.pack_into("<i", packet, 12, 0x7FFFFFFF)  # legacy marker count (after 0 marker sets)
    result = parse_packet(bytes(packet), NatNetVersion(3, 0))
    assert isinstance(result, Rejected) and result.reason == "malformed"
    assert "legacy markers: count 2147483647" in result.detail
    struct.pack_into("<i", packet, 12, -1)
    result = parse_packet(bytes(packet), NatNetVersion(3, 0))
    assert isinstance(result, Rejected) and "negative count" in result.detail
