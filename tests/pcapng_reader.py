"""A small pcapng reader: Enhanced (and Simple) Packet Blocks → UDP/IPv4 datagrams.

Enough of the pcapng format (IETF draft-ietf-opsawg-pcapng) to get NatNet traffic out of a
Wireshark capture: section headers of either byte order, interface descriptions with their link
type and timestamp resolution (`if_tsresol`, `if_tsoffset`), and Enhanced/Simple Packet Blocks.
Link types: Ethernet (with 802.1Q tags), raw IPv4, Linux cooked (SLL) and BSD loopback. Only
unfragmented IPv4 UDP datagrams are returned; everything else is counted in `PcapngStats`.
"""

from __future__ import annotations

import ipaddress
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from robot_ctl.errors import DataError

BLOCK_SECTION_HEADER = 0x0A0D0D0A
BLOCK_INTERFACE_DESCRIPTION = 0x00000001
BLOCK_SIMPLE_PACKET = 0x00000003
BLOCK_ENHANCED_PACKET = 0x00000006
BYTE_ORDER_MAGIC = 0x1A2B3C4D

LINKTYPE_NULL = 0
LINKTYPE_ETHERNET = 1
LINKTYPE_RAW = 101
LINKTYPE_IPV4 = 228
LINKTYPE_LINUX_SLL = 113

OPTION_END = 0
OPTION_IF_TSRESOL = 9
OPTION_IF_TSOFFSET = 14

ETHERTYPE_IPV4 = 0x0800
ETHERTYPE_VLAN = (0x8100, 0x88A8)
IP_PROTOCOL_UDP = 17
MAX_BLOCK_BYTES = 16 * 1024 * 1024  # refuse absurd block lengths instead of allocating them


@dataclass(frozen=True, slots=True)
class UdpDatagram:
    """One UDP datagram from a capture: addresses, ports, payload and capture time."""

    index: int  # position of the packet block in the file, 0-based over all packet blocks
    timestamp_ns: int  # capture time, ns since the Unix epoch (0 for Simple Packet Blocks)
    src: str
    src_port: int
    dst: str
    dst_port: int
    payload: bytes


@dataclass(slots=True)
class PcapngStats:
    """What the reader met besides UDP datagrams."""

    packet_blocks: int = 0
    udp_datagrams: int = 0
    skipped_not_udp: int = 0
    skipped_fragments: int = 0
    skipped_truncated: int = 0
    skipped_link_types: dict[int, int] = field(default_factory=dict)


@dataclass(slots=True)
class _Interface:
    link_type: int
    ticks_per_second: int = 1_000_000
    offset_s: int = 0


def read_udp_datagrams(path: str | Path, stats: PcapngStats | None = None) -> list[UdpDatagram]:
    """All unfragmented IPv4 UDP datagrams in the pcapng file at `path`, in file order.

    Raises DataError naming the file when it is not a readable pcapng file.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise DataError(f"{path}: cannot read capture ({err.strerror})", "check the path") from err
    return list(iter_udp_datagrams(data, stats, name=str(path)))


def iter_udp_datagrams(
    data: bytes, stats: PcapngStats | None = None, name: str = "capture"
) -> Iterator[UdpDatagram]:
    """Yield the IPv4 UDP datagrams in pcapng bytes `data`; `stats` counts what was skipped."""
    stats = stats if stats is not None else PcapngStats()
    interfaces: list[_Interface] = []
    endian = "<"
    offset = 0
    packet_index = 0
    if len(data) < 12 or struct.unpack_from("<I", data, 0)[0] != BLOCK_SECTION_HEADER:
        raise DataError(
            f"{name}: not a pcapng file (no section header block at the start)",
            "give a capture saved by Wireshark/dumpcap in pcapng format",
        )
    while offset + 12 <= len(data):
        block_type = struct.unpack_from(endian + "I", data, offset)[0]
        if block_type == BLOCK_SECTION_HEADER:
            magic_le = struct.unpack_from("<I", data, offset + 8)[0]
            endian = "<" if magic_le == BYTE_ORDER_MAGIC else ">"
            if struct.unpack_from(endian + "I", data, offset + 8)[0] != BYTE_ORDER_MAGIC:
                raise DataError(f"{name}: bad byte-order magic at byte {offset}", "re-save it")
            interfaces = []
        total = struct.unpack_from(endian + "I", data, offset + 4)[0]
        if total < 12 or total % 4 or total > MAX_BLOCK_BYTES or offset + total > len(data):
            raise DataError(
                f"{name}: block at byte {offset} has an impossible length {total}",
                "the capture is truncated or corrupt; re-capture or repair it with `pcapfix`",
            )
        body = memoryview(data)[offset + 8 : offset + total - 4]
        if block_type == BLOCK_INTERFACE_DESCRIPTION:
            interfaces.append(_parse_interface(body, endian))
        elif block_type in (BLOCK_ENHANCED_PACKET, BLOCK_SIMPLE_PACKET):
            stats.packet_blocks += 1
            datagram = _parse_packet_block(
                block_type, body, endian, interfaces, packet_index, stats
            )
            packet_index += 1
            if datagram is not None:
                stats.udp_datagrams += 1
                yield datagram
        offset += total


def _parse_interface(body: memoryview, endian: str) -> _Interface:
    link_type = struct.unpack_from(endian + "H", body, 0)[0]
    interface = _Interface(link_type)
    pos = 8
    while pos + 4 <= len(body):
        code, length = struct.unpack_from(endian + "HH", body, pos)
        value = body[pos + 4 : pos + 4 + length]
        if code == OPTION_END:
            break
        if code == OPTION_IF_TSRESOL and length >= 1:
            resolution = value[0]
            exponent = resolution & 0x7F
            interface.ticks_per_second = 2**exponent if resolution & 0x80 else 10**exponent
        elif code == OPTION_IF_TSOFFSET and length >= 8:
            interface.offset_s = struct.unpack_from(endian + "q", value, 0)[0]
        pos += 4 + ((length + 3) & ~3)
    return interface


def _parse_packet_block(
    block_type: int,
    body: memoryview,
    endian: str,
    interfaces: list[_Interface],
    index: int,
    stats: PcapngStats,
) -> UdpDatagram | None:
    if block_type == BLOCK_ENHANCED_PACKET:
        if len(body) < 20:
            stats.skipped_truncated += 1
            return None
        interface_id, ts_high, ts_low, captured, _original = struct.unpack_from(
            endian + "IIIII", body, 0
        )
        frame = bytes(body[20 : 20 + captured])
        interface = interfaces[interface_id] if interface_id < len(interfaces) else None
        if interface is None:
            stats.skipped_truncated += 1
            return None
        ticks = (ts_high << 32) | ts_low
        timestamp_ns = interface.offset_s * 1_000_000_000 + (
            ticks * 1_000_000_000 // interface.ticks_per_second
        )
    else:
        interface = interfaces[0] if interfaces else None
        if interface is None or len(body) < 4:
            stats.skipped_truncated += 1
            return None
        frame = bytes(body[4:])
        timestamp_ns = 0
    ip_packet = _strip_link_layer(interface.link_type, frame, stats)
    if ip_packet is None:
        return None
    return _parse_ipv4_udp(ip_packet, index, timestamp_ns, stats)


def _strip_link_layer(link_type: int, frame: bytes, stats: PcapngStats) -> bytes | None:
    if link_type == LINKTYPE_ETHERNET:
        if len(frame) < 14:
            stats.skipped_truncated += 1
            return None
        ethertype = struct.unpack_from(">H", frame, 12)[0]
        pos = 14
        while ethertype in ETHERTYPE_VLAN and len(frame) >= pos + 4:
            ethertype = struct.unpack_from(">H", frame, pos + 2)[0]
            pos += 4
        if ethertype != ETHERTYPE_IPV4:
            stats.skipped_not_udp += 1
            return None
        return frame[pos:]
    if link_type in (LINKTYPE_RAW, LINKTYPE_IPV4):
        return frame
    if link_type == LINKTYPE_LINUX_SLL:
        if len(frame) < 16 or struct.unpack_from(">H", frame, 14)[0] != ETHERTYPE_IPV4:
            stats.skipped_not_udp += 1
            return None
        return frame[16:]
    if link_type == LINKTYPE_NULL:
        if len(frame) < 4:
            stats.skipped_truncated += 1
            return None
        family = struct.unpack_from("<I", frame, 0)[0]
        if family != 2 and struct.unpack_from(">I", frame, 0)[0] != 2:
            stats.skipped_not_udp += 1
            return None
        return frame[4:]
    stats.skipped_link_types[link_type] = stats.skipped_link_types.get(link_type, 0) + 1
    return None


def _parse_ipv4_udp(
    packet: bytes, index: int, timestamp_ns: int, stats: PcapngStats
) -> UdpDatagram | None:
    if len(packet) < 20 or packet[0] >> 4 != 4:
        stats.skipped_not_udp += 1
        return None
    header_bytes = (packet[0] & 0x0F) * 4
    total_length = struct.unpack_from(">H", packet, 2)[0]
    flags_fragment = struct.unpack_from(">H", packet, 6)[0]
    if packet[9] != IP_PROTOCOL_UDP:
        stats.skipped_not_udp += 1
        return None
    if flags_fragment & 0x3FFF:  # more-fragments bit or a fragment offset
        stats.skipped_fragments += 1
        return None
    if header_bytes < 20 or total_length > len(packet) or total_length < header_bytes + 8:
        stats.skipped_truncated += 1
        return None
    udp = packet[header_bytes:total_length]
    src_port, dst_port, udp_length = struct.unpack_from(">HHH", udp, 0)
    if udp_length < 8 or udp_length > len(udp):
        stats.skipped_truncated += 1
        return None
    return UdpDatagram(
        index=index,
        timestamp_ns=timestamp_ns,
        src=str(ipaddress.IPv4Address(packet[12:16])),
        src_port=src_port,
        dst=str(ipaddress.IPv4Address(packet[16:20])),
        dst_port=dst_port,
        payload=bytes(udp[8:udp_length]),
    )
