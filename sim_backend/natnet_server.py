"""Simulated OptiTrack Motive: a NatNet encoder and a UDP server (unicast, 127.0.0.1 by default).

Clients are served as Motive serves unicast clients: a NAT_CONNECT registers its source address
(ip, port) as a client and every frame goes to every client, to that address, from the server's
data socket; the NAT_KEEPALIVEs a client sends from that address keep it registered, and one
silent for `client_timeout_s` (Motive: about 10 s) is dropped and told so (NAT_DISCONNECTBYTIMEOUT,
from the command port); a NAT_DISCONNECT from it drops it at once. Frame numbers run on the
server's clock whoever listens: a client that connects later starts at the current frame.

The encoder is written from the NatNet SDK layout (PacketClient.cpp / NatNetClient.py of SDK 4.1;
NaturalPoint's 2025 NatNetClient.py for 4.2, whose frames are 4.1's and whose rigid-body
descriptions add the pivot's orientation after its offset),
independently of `robot_ctl.mocap.decoder`, so that tests of the decoder against it mean something.
Layout of NAT_FRAMEOFDATA for the versions served here (all little-endian):

    int32 frame number
    section marker sets:  int32 count [int32 nBytes, 4.1] { cstr name, int32 n, n×float3 }
    section legacy markers: count [nBytes] { float3 }
    section rigid bodies: count [nBytes] { int32 id, float3 pos, float4 quat, float err,
                                            int16 params }
    section skeletons:    count [nBytes] { int32 id, int32 n, n×rigid body }
    section assets (4.1): count [nBytes] { int32 id, int32 nRb, nRb×rigid body,
                                             int32 nMk, nMk×{int32 id, float3, float size,
                                                            int16 params, float residual} }
    section labeled markers: count [nBytes] { int32 id, float3, float size, int16 params,
                                               float residual }
    section force plates / devices: count [nBytes] { int32 id, int32 nCh, nCh×{int32 n, n×float} }
    uint32 timecode, uint32 subframe, float64 timestamp,
    uint64 mid-exposure, uint64 data-received, uint64 transmit ticks,
    [uint32 precision seconds, uint32 precision fraction, 4.1], int16 params, int32 0 (end tag)

Frames are paced by absolute deadlines (frame k is due at start + k/fps; a late frame is sent at
once and never skipped, so a client's frame numbers have no gaps; a frame due while no client is
served is not built). Marker positions come from a callable
`marker_source(t_s) -> (n, 3) array in metres`, t_s = k / fps for frame k (the stream started
at controller time `stream_start_ns`); a row of NaN is an occluded marker (left out, its rigid
body reported untracked). It is called on the streaming thread. The server clock (`ServerClock`)
runs at a frequency with an offset and skew you choose, so clock alignment can be tested against
a known truth (`exposure_ns`, `ServerClock.ticks`).

Run it alone: `python -m sim_backend.natnet_server --fps 360 --natnet 4.1 --duration 10`.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import json
import logging
import math
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

# Message ids (NatNetTypes.h), kept here so the simulator does not depend on the decoder.
NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_DISCONNECTBYTIMEOUT = 11
NAT_ECHOREQUEST = 12
NAT_ECHORESPONSE = 13
NAT_DISCOVERY = 14
NAT_UNRECOGNIZED_REQUEST = 100

SUPPORTED_VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2))
APP_NAME = "robotctl-sim"  # its server info's name; robot_ctl.mocap.packets.SIMULATED_APP_NAME
CLIENT_TIMEOUT_S = 10.0  # a unicast client without a keepalive this long is dropped, as by Motive
FIB_TRIE = Path("/proc/net/fib_trie")  # Linux: the kernel's routes, broadcast addresses too
LIMITED_BROADCAST = ipaddress.IPv4Address("255.255.255.255")
LOOPBACK_BROADCAST = ipaddress.IPv4Address("127.255.255.255")
DESCRIPTION_MARKER_SET = 0
DESCRIPTION_RIGID_BODY = 1
# Labeled-marker params bits (NatNet SDK: PacketClient.cpp). Motive flags a marker it measured
# PointCloudSolved: 0x0A (HasModel | PointCloudSolved) for a rigid body's markers in the real 2.9
# and 3.0 captures (tests/fixtures/natnet); ModelSolved (0x04) is a position its solver filled
# in, Occluded (0x01) a marker it did not see (this server leaves such markers out).
MARKER_PARAM_POINT_CLOUD_SOLVED = 0x02
MARKER_PARAM_HAS_MODEL = 0x08
FRAME_PARAM_MODELS_CHANGED = 0x02

MarkerSource = Callable[[float], np.ndarray]
"""marker_source(t_s) -> (n, 3) marker positions in metres at exposure time t_s (s)."""
OrientationSource = Callable[[float], np.ndarray]
"""orientation_source(t_s) -> (n, 4) module orientations (qx, qy, qz, qw)."""


# ---------------------------------------------------------------------------- encoder


@dataclass(slots=True)
class SimRigidBody:
    """A rigid body to encode: id, position (m), quaternion (qx, qy, qz, qw), error (m), params."""

    id: int
    pos: Sequence[float]
    quat: Sequence[float] = (0.0, 0.0, 0.0, 1.0)
    error: float = 0.0
    params: int = 0x01  # bit 0: tracked


@dataclass(slots=True)
class SimMarker:
    """A labeled marker to encode: id (model << 16 | member), pos (m), size, params, residual."""

    id: int
    pos: Sequence[float]
    size: float = 0.014
    params: int = MARKER_PARAM_HAS_MODEL
    residual: float = 0.0


@dataclass(slots=True)
class SimAsset:
    """A Motive 3 asset to encode (NatNet 4.1 only)."""

    id: int
    rigid_bodies: list[SimRigidBody] = field(default_factory=list)
    markers: list[SimMarker] = field(default_factory=list)


@dataclass(slots=True)
class SimAnalog:
    """A force plate or device to encode: id and per channel the samples of this frame."""

    id: int
    channels: list[list[float]] = field(default_factory=list)


@dataclass(slots=True)
class SimFrame:
    """Everything one NAT_FRAMEOFDATA carries, as the encoder takes it."""

    frame_number: int
    marker_sets: Sequence[tuple[str, Sequence[Sequence[float]]]] = field(default_factory=list)
    legacy_markers: list[Sequence[float]] = field(default_factory=list)
    rigid_bodies: list[SimRigidBody] = field(default_factory=list)
    skeletons: list[tuple[int, list[SimRigidBody]]] = field(default_factory=list)
    assets: list[SimAsset] = field(default_factory=list)
    labeled_markers: list[SimMarker] = field(default_factory=list)
    force_plates: list[SimAnalog] = field(default_factory=list)
    devices: list[SimAnalog] = field(default_factory=list)
    timecode: int = 0
    timecode_subframe: int = 0
    timestamp_s: float = 0.0
    stamp_mid_exposure: int = 0
    stamp_data_received: int = 0
    stamp_transmit: int = 0
    precision_secs: int = 0
    precision_frac_secs: int = 0
    params: int = 0


def parse_version(text: str) -> tuple[int, int]:
    """(major, minor) of a NatNet version this simulator speaks ("3.0", "3.1", "4.0", "4.1",
    "4.2")."""
    try:
        major, minor = (int(p) for p in text.split(".")[:2])
    except ValueError:
        raise ValueError(f"not a NatNet version: {text!r}") from None
    if (major, minor) not in SUPPORTED_VERSIONS:
        names = ", ".join(f"{a}.{b}" for a, b in SUPPORTED_VERSIONS)
        raise ValueError(f"NatNet {text} is not simulated; choose one of {names}")
    return major, minor


def is_unicast(address: ipaddress.IPv4Address) -> bool:
    """False for the unspecified address, a multicast group and the broadcast address."""
    return not (address.is_unspecified or address.is_multicast or address == LIMITED_BROADCAST)


def unicast_problem(host: str) -> str | None:
    """Why frames cannot be sent unicast to `host` (an IPv4 address), or None if they can.

    The simulated Motive streams unicast only: a name that is not an IPv4 address, the
    unspecified address, a multicast group, 255.255.255.255 and the broadcast address of a
    network this computer is on (`broadcast_addresses`) are refused.
    """
    try:
        address = ipaddress.IPv4Address(host)
    except ValueError:
        return f"{host!r} is not an IPv4 address"
    if not is_unicast(address):
        return f"{host} is not a unicast address (the simulated OptiTrack sends unicast only)"
    if address in broadcast_addresses():
        return (
            f"{host} is the broadcast address of a network of this computer (the simulated "
            "OptiTrack sends unicast only)"
        )
    return None


def broadcast_addresses(fib_trie: str | None = None) -> frozenset[ipaddress.IPv4Address]:
    """The IPv4 broadcast addresses this computer's kernel knows (sends to them fail without
    SO_BROADCAST): 255.255.255.255, the loopback network's 127.255.255.255, and the broadcast
    address of every network an interface is on, from Linux's routing table
    /proc/net/fib_trie (or the table's text `fib_trie`). Without that table (another system)
    only the first two. A broadcast address of a network this computer is not on cannot be told
    from a host address here: the kernel routes it like one."""
    found = {LIMITED_BROADCAST, LOOPBACK_BROADCAST}
    if fib_trie is None:
        try:
            fib_trie = FIB_TRIE.read_text(encoding="ascii", errors="replace")
        except OSError:
            fib_trie = ""
    leaf: str | None = None
    for line in fib_trie.splitlines():
        text = line.strip()
        if text.startswith("|-- "):  # a leaf: an address, its routes on the lines below
            leaf = text[4:].strip()
        elif text.startswith("+-- "):
            leaf = None
        elif leaf is not None and text.startswith("/32 ") and text.split()[-1] == "BROADCAST":
            with suppress(ValueError):
                found.add(ipaddress.IPv4Address(leaf))
    return frozenset(found)


def listen_problem(host: str) -> str | None:
    """Why the simulated server should not take commands on `host` (an IPv4 address), or None.

    Refused: a name that is not an IPv4 address; 0.0.0.0, every interface, which opens the
    command port to the whole network; a multicast group or a broadcast address. Whether
    `host` is an address of this computer, binding tells (EADDRNOTAVAIL).
    """
    try:
        address = ipaddress.IPv4Address(host)
    except ValueError:
        return f"{host!r} is not an IPv4 address"
    if address.is_unspecified:
        return (
            f"{host} takes commands on every interface of this computer, which opens the "
            "command port to the whole network"
        )
    if address.is_multicast or address in broadcast_addresses():
        return f"{host} is a {'multicast' if address.is_multicast else 'broadcast'} address"
    return None


def _packet(message_id: int, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"NatNet payload of {len(payload)} bytes does not fit a uint16 length")
    return struct.pack("<HH", message_id, len(payload)) + payload


def _cstr(text: str) -> bytes:
    return text.encode("utf-8") + b"\0"


def _section(version: tuple[int, int], count: int, body: bytes) -> bytes:
    # NatNet 4.1 puts the byte count of the items right after the item count.
    if version >= (4, 1):
        return struct.pack("<ii", count, len(body)) + body
    return struct.pack("<i", count) + body


def _rigid_body_bytes(body: SimRigidBody) -> bytes:
    return struct.pack("<i3f4ffh", body.id, *body.pos[:3], *body.quat[:4], body.error, body.params)


def _marker_bytes(marker: SimMarker) -> bytes:
    return struct.pack(
        "<i3ffhf", marker.id, *marker.pos[:3], marker.size, marker.params, marker.residual
    )


def _analog_bytes(devices: list[SimAnalog]) -> bytes:
    out = bytearray()
    for device in devices:
        out += struct.pack("<ii", device.id, len(device.channels))
        for channel in device.channels:
            out += struct.pack(f"<i{len(channel)}f", len(channel), *channel)
    return bytes(out)


def encode_frame(frame: SimFrame, version: tuple[int, int] = (4, 1)) -> bytes:
    """The whole NAT_FRAMEOFDATA datagram for `frame` in NatNet `version` (3.0 … 4.2)."""
    if tuple(version) not in SUPPORTED_VERSIONS:
        raise ValueError(f"cannot encode NatNet {version}")
    out = bytearray(struct.pack("<i", frame.frame_number))
    marker_set_body = bytearray()
    for name, positions in frame.marker_sets:
        marker_set_body += _cstr(name) + struct.pack("<i", len(positions))
        for p in positions:
            marker_set_body += struct.pack("<3f", *p[:3])
    out += _section(version, len(frame.marker_sets), bytes(marker_set_body))
    body = b"".join(struct.pack("<3f", *p[:3]) for p in frame.legacy_markers)
    out += _section(version, len(frame.legacy_markers), body)
    body = b"".join(_rigid_body_bytes(b) for b in frame.rigid_bodies)
    out += _section(version, len(frame.rigid_bodies), body)
    body = b"".join(
        struct.pack("<ii", skeleton_id, len(bones)) + b"".join(_rigid_body_bytes(b) for b in bones)
        for skeleton_id, bones in frame.skeletons
    )
    out += _section(version, len(frame.skeletons), body)
    if version >= (4, 1):
        body = b"".join(
            struct.pack("<ii", a.id, len(a.rigid_bodies))
            + b"".join(_rigid_body_bytes(b) for b in a.rigid_bodies)
            + struct.pack("<i", len(a.markers))
            + b"".join(_marker_bytes(m) for m in a.markers)
            for a in frame.assets
        )
        out += _section(version, len(frame.assets), body)
    elif frame.assets:
        raise ValueError("assets exist only from NatNet 4.1")
    body = b"".join(_marker_bytes(m) for m in frame.labeled_markers)
    out += _section(version, len(frame.labeled_markers), body)
    out += _section(version, len(frame.force_plates), _analog_bytes(frame.force_plates))
    out += _section(version, len(frame.devices), _analog_bytes(frame.devices))
    out += struct.pack(
        "<IId3Q",
        frame.timecode,
        frame.timecode_subframe,
        frame.timestamp_s,
        frame.stamp_mid_exposure,
        frame.stamp_data_received,
        frame.stamp_transmit,
    )
    if version >= (4, 1):
        out += struct.pack("<II", frame.precision_secs, frame.precision_frac_secs)
    out += struct.pack("<Hi", frame.params & 0xFFFF, 0)
    return _packet(NAT_FRAMEOFDATA, bytes(out))


@dataclass(slots=True)
class SimRigidBodyDefinition:
    """A rigid body definition: name, id, parent, offset (m) and markers (offset m, label, name)."""

    name: str
    id: int
    marker_offsets: list[Sequence[float]] = field(default_factory=list)
    marker_names: list[str] = field(default_factory=list)
    parent_id: int = -1
    offset: Sequence[float] = (0.0, 0.0, 0.0)


def encode_model_definitions(
    marker_sets: list[tuple[str, list[str]]],
    rigid_bodies: list[SimRigidBodyDefinition],
    version: tuple[int, int] = (4, 1),
) -> bytes:
    """The whole NAT_MODELDEF datagram: marker sets, then rigid bodies, in NatNet `version`."""
    items: list[tuple[int, bytes]] = []
    for name, marker_names in marker_sets:
        body = _cstr(name) + struct.pack("<i", len(marker_names))
        body += b"".join(_cstr(m) for m in marker_names)
        items.append((DESCRIPTION_MARKER_SET, body))
    for rb in rigid_bodies:
        n = len(rb.marker_offsets)
        body = _cstr(rb.name) + struct.pack("<ii3f", rb.id, rb.parent_id, *rb.offset[:3])
        if version >= (4, 2):  # 4.2: the pivot's orientation (identity here)
            body += struct.pack("<4f", 0.0, 0.0, 0.0, 1.0)
        body += struct.pack("<i", n)
        body += b"".join(struct.pack("<3f", *o[:3]) for o in rb.marker_offsets)
        body += struct.pack(f"<{n}i", *([0] * n))  # active labels
        if version >= (4, 0):
            names = rb.marker_names or [f"{rb.name}_{i + 1}" for i in range(n)]
            body += b"".join(_cstr(m) for m in names)
        items.append((DESCRIPTION_RIGID_BODY, body))
    out = bytearray(struct.pack("<i", len(items)))
    for kind, body in items:
        out += struct.pack("<i", kind)
        if version >= (4, 1):  # 4.1: each description carries its byte count
            out += struct.pack("<i", len(body))
        out += body
    return _packet(NAT_MODELDEF, bytes(out))


def encode_server_info(
    app_name: str,
    app_version: Sequence[int],
    natnet_version: Sequence[int],
    clock_frequency_hz: int,
    data_port: int,
    multicast: bool = False,
    multicast_group: str = "239.255.42.99",
) -> bytes:
    """The whole NAT_SERVERINFO datagram (sSender + clock frequency, data port, multicast)."""
    name = app_name.encode("utf-8")[:255].ljust(256, b"\0")
    payload = name + bytes(list(app_version)[:4]) + bytes(list(natnet_version)[:4])
    payload += struct.pack("<QH?", clock_frequency_hz, data_port, multicast)
    payload += socket.inet_aton(multicast_group)
    return _packet(NAT_SERVERINFO, payload)


def encode_echo_response(client_stamp: int, server_ticks: int) -> bytes:
    """The whole NAT_ECHORESPONSE datagram: the client's stamp and the server clock (ticks)."""
    return _packet(NAT_ECHORESPONSE, struct.pack("<QQ", client_stamp, server_ticks))


# ---------------------------------------------------------------------------- sources and clock


class LineMarkerSource:
    """The default markers: `n` modules in a row along x, moving at `speed` m/s along +x.

    Module 1 (the head) leads; modules are `spacing` m apart at height `height` m.
    """

    def __init__(
        self, n: int = 4, spacing: float = 0.1, speed: float = 0.05, height: float = 0.03
    ) -> None:
        if n < 1:
            raise ValueError("a marker source needs at least one marker")
        self.n = n
        self.spacing = spacing
        self.speed = speed
        self.height = height

    def __call__(self, t_s: float) -> np.ndarray:
        """Marker positions (m) at time t_s (s)."""
        x = self.speed * t_s - self.spacing * np.arange(self.n)
        return np.column_stack((x, np.zeros(self.n), np.full(self.n, self.height)))


@dataclass(frozen=True, slots=True)
class ServerClock:
    """The simulated Motive clock: ticks = ((1 + skew) · monotonic_s + offset_s) · frequency."""

    frequency_hz: int = 10_000_000
    offset_s: float = 1000.0
    skew: float = 0.0

    def ticks(self, monotonic_ns: int) -> int:
        """The server clock (ticks) at controller monotonic time `monotonic_ns`."""
        seconds = (1.0 + self.skew) * (monotonic_ns / 1e9) + self.offset_s
        return round(seconds * self.frequency_hz)

    def monotonic_ns(self, ticks: int) -> int:
        """The controller monotonic time (ns) at which the server clock reads `ticks`."""
        seconds = (ticks / self.frequency_hz - self.offset_s) / (1.0 + self.skew)
        return round(seconds * 1e9)


# ---------------------------------------------------------------------------- server


@dataclass(slots=True)
class ServerStats:
    """What the simulated server did."""

    frames_sent: int = 0
    late_frames: int = 0  # sent more than one period after their deadline
    max_lateness_ns: int = 0
    send_errors: int = 0
    frame_errors: int = 0  # frames that could not be built (the marker source failed)
    connects: int = 0
    discoveries: int = 0
    keepalives: int = 0
    echoes: int = 0
    modeldef_requests: int = 0
    requests: int = 0
    bad_datagrams: int = 0
    disconnects: int = 0  # clients that said NAT_DISCONNECT
    clients_timed_out: int = 0  # clients dropped after client_timeout_s without a keepalive
    foreign_commands: int = 0  # datagrams from another host than client_host, not answered


@dataclass(slots=True)
class SimClient:
    """A unicast client: where its frames go, and when it last held its session (monotonic
    ns). `static` ones (`add_client`) never time out."""

    address: tuple[str, int]
    alive_ns: int
    static: bool = False


class SimNatNetServer:
    """A NatNet server streaming simulated markers (see the module docstring).

    `host`/`command_port`: where it listens for commands (0 = a free port, see `command_port`);
    `client_host`: the host it serves (unicast IPv4): datagrams from any other address are not
    answered, so frames never go elsewhere; each client's frames go to the address its
    NAT_CONNECT came from (see the module docstring); `data_port`: the data port its server
    info reports (Motive reports its own; here it is the port robotctl's recorders bind by
    default, while the frames come from a free port: on one computer the recorder holds this
    one); `natnet_version` "4.1" (default), "4.2", "4.0", "3.1" or "3.0"; `fps`; `clock`: the
    server clock (frequency, offset, skew); `exposure_latency_s`: time from mid-exposure to
    transmit;
    `stream_on_connect`: start the frame clock at the first NAT_CONNECT (else at `start()`);
    `reported_clock_hz`: the clock frequency its server info states, when it is to misreport
    its clock (the ingest must notice; default: the clock's); `client_timeout_s`: how long a
    client may go without a keepalive (s); `claims_multicast`: play a Motive set to multicast
    (its default Transmission Type): the server info says multicast, and no client gets a frame
    (nothing is ever sent to a group: tests stay on 127.0.0.1).
    """

    def __init__(
        self,
        marker_source: MarkerSource | None = None,
        *,
        fps: float = 360.0,
        natnet_version: str = "4.1",
        host: str = "127.0.0.1",
        command_port: int = 1510,
        client_host: str = "127.0.0.1",
        data_port: int = 1511,
        clock: ServerClock | None = None,
        exposure_latency_s: float = 0.004,
        orientation_source: OrientationSource | None = None,
        stream_on_connect: bool = True,
        first_frame_number: int = 1,
        app_name: str = APP_NAME,
        marker_size: float = 0.014,
        reported_clock_hz: int | None = None,
        client_timeout_s: float = CLIENT_TIMEOUT_S,
        claims_multicast: bool = False,
    ) -> None:
        if not 0 < fps <= 10_000:
            raise ValueError(f"fps must be in (0, 10000], got {fps}")
        problem = unicast_problem(client_host)
        if problem is not None:
            raise ValueError(f"client host {problem}")
        for what, port in (("command port", command_port), ("data port", data_port)):
            if not 0 <= port <= 65535:
                raise ValueError(f"{what} {port} is not a UDP port (0..65535)")
        if not (math.isfinite(client_timeout_s) and client_timeout_s > 0):
            raise ValueError(f"client timeout {client_timeout_s} s must be a positive number")
        self.version = parse_version(natnet_version)
        self.marker_source = marker_source or LineMarkerSource()
        self.orientation_source = orientation_source
        self.fps = fps
        self.period_ns = round(1e9 / fps)
        self.host = host
        self.client_host = client_host
        self.data_port = data_port
        self.clock = clock or ServerClock()
        self.exposure_latency_ns = round(exposure_latency_s * 1e9)
        self.stream_on_connect = stream_on_connect
        self.first_frame_number = first_frame_number
        self.app_name = app_name
        self.marker_size = marker_size
        self.reported_clock_hz = reported_clock_hz
        self.client_timeout_ns = round(client_timeout_s * 1e9)
        self.claims_multicast = claims_multicast
        self.stats = ServerStats()
        self._requested_command_port = command_port
        self._command_socket: socket.socket | None = None
        self._data_socket: socket.socket | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._stream_lock = threading.Lock()
        self._stream_start_ns: int | None = None
        self._stream_wanted = False
        self._clients_lock = threading.Lock()
        # Held while a frame goes to the clients and while a silent one is dropped and told:
        # no frame may reach a client after its NAT_DISCONNECTBYTIMEOUT.
        self._send_lock = threading.Lock()
        # Replaced, never changed in place: the streaming thread reads it without the lock.
        self._clients: tuple[SimClient, ...] = ()
        self._foreign_told: set[str] = set()
        self._n_markers = len(np.asarray(self.marker_source(0.0)).reshape(-1, 3))
        self._models_changed = False

    # ------------------------------------------------------------------ control

    @property
    def command_port(self) -> int:
        """The UDP port the server listens on for commands (after `start()`)."""
        if self._command_socket is None:
            return self._requested_command_port
        return self._command_socket.getsockname()[1]

    @property
    def streaming(self) -> bool:
        """True once frames are being sent."""
        return self._stream_start_ns is not None

    @property
    def stream_start_ns(self) -> int | None:
        """Controller monotonic time (ns) of the first frame's deadline, i.e. of t_s = 0 of the
        marker source (frame k is due at stream_start_ns + k / fps), or None before streaming."""
        return self._stream_start_ns

    def start(self) -> SimNatNetServer:
        """Bind the sockets and start the command thread (and the stream, unless on connect)."""
        command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            command.bind((self.host, self._requested_command_port))
            data.bind((self.host, 0))
        except OSError:
            command.close()
            data.close()
            raise
        command.settimeout(0.05)
        data.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self._command_socket, self._data_socket = command, data
        self._stream_start_ns = None
        self._clients = tuple(c for c in self._clients if c.static)  # a restart forgets clients
        self._stop.clear()
        thread = threading.Thread(target=self._command_loop, name="natnet-sim-cmd", daemon=True)
        thread.start()
        self._threads.append(thread)
        if not self.stream_on_connect or self._clients:  # clients added before: as a CONNECT
            self._start_stream()
        return self

    def stop(self) -> None:
        """Stop streaming and close the sockets."""
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        self._threads.clear()
        for sock in (self._command_socket, self._data_socket):
            if sock is not None:
                sock.close()
        self._command_socket = self._data_socket = None

    def __enter__(self) -> SimNatNetServer:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    @property
    def clients(self) -> list[tuple[str, int]]:
        """The (ip, port) frames go to now: the clients that connected and still hold their
        session, and those added with `add_client`."""
        return [c.address for c in self._clients]

    def add_client(self, host: str, port: int) -> None:
        """Send frames to (host, port) as to a client that connected from there, without a
        command channel and without timing it out (a listener such as a capture replayed to a
        port); unicast IPv4 only, ValueError otherwise. Starts the stream as a CONNECT does."""
        problem = unicast_problem(host)
        if problem is not None or not 0 < port <= 65535:
            raise ValueError(f"cannot stream to {host}:{port}: {problem or 'not a UDP port'}")
        self._register((host, port), time.monotonic_ns(), static=True)
        if self.stream_on_connect and self._command_socket is not None:
            self._start_stream()

    def set_models_changed(self) -> None:
        """Set the "tracked models changed" bit on the next frame."""
        self._models_changed = True

    def exposure_ns(self, frame_number: int) -> int | None:
        """The true mid-exposure time (controller monotonic ns) of frame `frame_number`."""
        if self._stream_start_ns is None:
            return None
        k = frame_number - self.first_frame_number
        return self._stream_start_ns + k * self.period_ns - self.exposure_latency_ns

    # ------------------------------------------------------------------ packets

    def server_info_packet(self) -> bytes:
        """The NAT_SERVERINFO this server sends."""
        app_version = (3, 1, 0, 0) if self.version >= (4, 0) else (2, 1, 0, 0)
        return encode_server_info(
            self.app_name,
            app_version,
            (*self.version, 0, 0),
            self.reported_clock_hz or self.clock.frequency_hz,
            self.data_port,
            multicast=self.claims_multicast,
        )

    def model_definitions_packet(self) -> bytes:
        """The NAT_MODELDEF: one rigid body "module_i" (id i) with one marker per module."""
        names = [f"module_{i + 1}" for i in range(self._n_markers)]
        marker_sets = [(name, ["marker_1"]) for name in names]
        marker_sets.append(("all", [f"{name}_1" for name in names]))
        bodies = [
            SimRigidBodyDefinition(name, i + 1, [(0.0, 0.0, 0.0)], [f"{name}_1"])
            for i, name in enumerate(names)
        ]
        return encode_model_definitions(marker_sets, bodies, self.version)

    def frame_packet(self, frame_number: int, exposure_ns: int, transmit_ns: int) -> bytes:
        """The NAT_FRAMEOFDATA of frame `frame_number`, exposed at `exposure_ns` (monotonic)."""
        start = self._stream_start_ns
        if start is None:
            start = exposure_ns + self.exposure_latency_ns
        t_s = (exposure_ns + self.exposure_latency_ns - start) / 1e9  # k / fps for frame k
        positions = np.asarray(self.marker_source(t_s), dtype=float).reshape(-1, 3)
        if self.orientation_source is not None:
            quats = np.asarray(self.orientation_source(t_s), dtype=float).reshape(-1, 4)
        else:
            quats = np.tile((0.0, 0.0, 0.0, 1.0), (len(positions), 1))
        params = 0
        if len(positions) != self._n_markers:
            self._n_markers = len(positions)
            self._models_changed = True
        if self._models_changed:
            params |= FRAME_PARAM_MODELS_CHANGED
            self._models_changed = False
        bodies, markers, all_positions, module_sets = [], [], [], []
        for i, (p, q) in enumerate(zip(positions, quats, strict=False)):
            module_id = i + 1
            visible = bool(np.all(np.isfinite(p)))
            pos = tuple(float(v) for v in p) if visible else (0.0, 0.0, 0.0)
            bodies.append(
                SimRigidBody(module_id, pos, tuple(float(v) for v in q), 0.0, int(visible))
            )
            module_sets.append((f"module_{module_id}", [pos]))
            all_positions.append(pos)
            if visible:
                markers.append(
                    SimMarker(
                        (module_id << 16) | 1,
                        pos,
                        self.marker_size,
                        MARKER_PARAM_HAS_MODEL | MARKER_PARAM_POINT_CLOUD_SOLVED,
                    )
                )
        frame = SimFrame(
            frame_number=frame_number,
            marker_sets=[*module_sets, ("all", all_positions)],
            rigid_bodies=bodies,
            labeled_markers=markers,
            timestamp_s=t_s,
            stamp_mid_exposure=self.clock.ticks(exposure_ns),
            stamp_data_received=self.clock.ticks(exposure_ns + self.exposure_latency_ns // 2),
            stamp_transmit=self.clock.ticks(transmit_ns),
            params=params,
        )
        return encode_frame(frame, self.version)

    # ------------------------------------------------------------------ threads

    def _start_stream(self) -> None:
        with self._stream_lock:
            if self._stream_start_ns is not None:
                return
            self._stream_start_ns = time.monotonic_ns() + self.period_ns
            thread = threading.Thread(target=self._stream_loop, name="natnet-sim-data", daemon=True)
            thread.start()
            self._threads.append(thread)

    def _stream_loop(self) -> None:
        start = self._stream_start_ns
        assert start is not None and self._data_socket is not None
        sock = self._data_socket
        k = 0
        while not self._stop.is_set():
            deadline = start + k * self.period_ns
            now = time.monotonic_ns()
            if now < deadline:
                time.sleep((deadline - now) / 1e9)
                now = time.monotonic_ns()
            clients = () if self.claims_multicast else self._clients
            if not clients:  # nobody to send to: the frame clock runs on, nothing is built
                k += 1
                continue
            lateness = now - deadline
            if lateness > self.stats.max_lateness_ns:
                self.stats.max_lateness_ns = lateness
            if lateness > self.period_ns:
                self.stats.late_frames += 1
            try:
                packet = self.frame_packet(
                    self.first_frame_number + k, deadline - self.exposure_latency_ns, now
                )
            except Exception:  # a bad marker source must not end the stream silently
                self.stats.frame_errors += 1
                if self.stats.frame_errors == 1:
                    log.exception("simulated NatNet server: cannot build frame %d", k)
                k += 1
                continue
            sent = False
            with self._send_lock:
                for client in () if self.claims_multicast else self._clients:
                    try:
                        sock.sendto(packet, client.address)
                    except OSError as err:
                        self.stats.send_errors += 1
                        log.debug("simulated NatNet send to %s failed: %s", client.address, err)
                    else:
                        sent = True
            if sent:
                self.stats.frames_sent += 1
            k += 1

    def _command_loop(self) -> None:
        sock = self._command_socket
        assert sock is not None
        while not self._stop.is_set():
            self._drop_silent_clients(time.monotonic_ns())
            try:
                data, source = sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            receive_ns = time.monotonic_ns()
            if source[0] != self.client_host:
                self._foreign(source)
                continue
            try:
                reply = self._handle_command(data, receive_ns, source[:2])
            except Exception:  # a bad datagram must not stop the simulated server
                self.stats.bad_datagrams += 1
                log.exception("simulated NatNet server: bad command datagram")
                continue
            if reply is not None:
                try:
                    sock.sendto(reply, source)
                except OSError:
                    self.stats.send_errors += 1
            if self._stream_wanted:  # after the SERVERINFO reply, so it precedes the first frame
                self._stream_wanted = False
                self._start_stream()

    def _foreign(self, source: tuple[str, int]) -> None:
        """A datagram from another host than `client_host`: not answered (said once a host)."""
        self.stats.foreign_commands += 1
        if source[0] not in self._foreign_told:
            self._foreign_told.add(source[0])
            log.warning(
                "simulated NatNet server: ignoring %s:%d, it serves %s only (--client)",
                source[0],
                source[1],
                self.client_host,
            )

    def _register(self, address: tuple[str, int], now_ns: int, static: bool = False) -> None:
        """Serve `address` from now on; a client already served keeps its session as it is
        (only a keepalive renews it)."""
        with self._clients_lock:
            if any(c.address == address for c in self._clients):
                return
            self._clients = (*self._clients, SimClient(address, now_ns, static))

    def _unregister(self, address: tuple[str, int]) -> bool:
        """Stop serving `address`; True when it was served."""
        with self._clients_lock:
            kept = tuple(c for c in self._clients if c.address != address)
            gone = len(kept) != len(self._clients)
            self._clients = kept
        return gone

    def _keep_alive(self, address: tuple[str, int], now_ns: int) -> None:
        for client in self._clients:
            if client.address == address:
                client.alive_ns = now_ns

    def _drop_silent_clients(self, now_ns: int) -> None:
        """Drop the clients without a keepalive for `client_timeout_s`, telling each one."""
        silent = [
            c
            for c in self._clients
            if not c.static and now_ns - c.alive_ns > self.client_timeout_ns
        ]
        for client in silent:
            with self._send_lock:
                if not self._unregister(client.address):
                    continue
                self.stats.clients_timed_out += 1
                sock = self._command_socket
                if sock is not None:
                    try:
                        sock.sendto(_packet(NAT_DISCONNECTBYTIMEOUT, b""), client.address)
                    except OSError:
                        self.stats.send_errors += 1

    def _handle_command(
        self, data: bytes, receive_ns: int, source: tuple[str, int]
    ) -> bytes | None:
        if len(data) < 4:
            self.stats.bad_datagrams += 1
            return None
        message_id, size = struct.unpack_from("<HH", data, 0)
        payload = data[4 : 4 + size]
        if message_id == NAT_CONNECT:
            self.stats.connects += 1
            self._register(source, receive_ns)  # frames go where the CONNECT came from
            self._stream_wanted = self.stream_on_connect
            return self.server_info_packet()
        if message_id == NAT_DISCOVERY:
            # A client looking for servers (the SDK broadcasts it, then connects to the one it
            # picks): server info only, as Motive answers it; streaming waits for a CONNECT.
            self.stats.discoveries += 1
            return self.server_info_packet()
        if message_id == NAT_REQUEST_MODELDEF:
            self.stats.modeldef_requests += 1
            return self.model_definitions_packet()
        if message_id == NAT_ECHOREQUEST and len(payload) >= 8:
            self.stats.echoes += 1
            (stamp,) = struct.unpack_from("<Q", payload, 0)
            return encode_echo_response(stamp, self.clock.ticks(receive_ns))
        if message_id == NAT_KEEPALIVE:
            self.stats.keepalives += 1
            self._keep_alive(source, receive_ns)
            return None
        if message_id == NAT_REQUEST:
            self.stats.requests += 1
            command = payload.split(b"\0", 1)[0].decode("utf-8", "replace")
            if command == "FrameRate":
                return _packet(NAT_RESPONSE, struct.pack("<f", self.fps))
            return _packet(NAT_UNRECOGNIZED_REQUEST, b"")
        if message_id == NAT_DISCONNECT:
            if self._unregister(source):
                self.stats.disconnects += 1
            return None
        self.stats.bad_datagrams += 1
        return None


# ---------------------------------------------------------------------------- command line


def _check_options(args: argparse.Namespace) -> None:
    """Raise ValueError, naming the flag and a good value, for options that cannot work."""
    checks = (
        (
            math.isfinite(args.fps) and 0 < args.fps <= 10_000,
            "--fps",
            "a rate in (0, 10000], e.g. --fps 360",
        ),
        (0 <= args.command_port <= 65535, "--command-port", "a port in 0..65535 (0 = a free one)"),
        (0 < args.data_port <= 65535, "--data-port", "a port in 1..65535, e.g. --data-port 1511"),
        (args.modules >= 1, "--modules", "1 or more"),
        (
            math.isfinite(args.duration) and args.duration >= 0,
            "--duration",
            "0 (until Ctrl-C) or a positive number of seconds",
        ),
        (
            math.isfinite(args.clock_offset) and 0 <= args.clock_offset <= 1e9,
            "--clock-offset",
            "0..1e9 s, e.g. --clock-offset 1000",
        ),
        (
            math.isfinite(args.clock_skew) and abs(args.clock_skew) < 0.01,
            "--clock-skew",
            "|skew| < 0.01, e.g. --clock-skew 1e-4",
        ),
    )
    for ok, flag, good in checks:
        if not ok:
            value = getattr(args, flag[2:].replace("-", "_"))
            raise ValueError(f"{flag} {value!r} is not usable; pass {good}")
    problem = listen_problem(args.host)
    if problem is not None:
        raise ValueError(
            f"--host {problem}; pass --host 127.0.0.1 (this computer only), or the address of "
            "the one interface the recorder reaches this computer by"
        )
    problem = unicast_problem(args.client)
    if problem is not None:
        raise ValueError(
            f"--client {problem}; pass the receiving host's address, e.g. --client 127.0.0.1"
        )
    if args.command_port == args.data_port:  # a recorder here would bind the command port
        raise ValueError(
            f"--command-port and --data-port are both {args.data_port}; give the data port the "
            "client listens on, e.g. --command-port 1510 --data-port 1511"
        )


def _bind_problem(args: argparse.Namespace, err: OSError) -> str:
    """What to tell when the server could not bind --host:--command-port, with the fix."""
    where = f"{args.host}:{args.command_port}"
    if err.errno == errno.EADDRNOTAVAIL:
        return (
            f"cannot listen on {where}: --host {args.host} is not an address of this computer; "
            "pass --host 127.0.0.1, or an address `ip -4 addr` lists"
        )
    if err.errno == errno.EADDRINUSE:
        return (
            f"cannot listen on {where}: command port {args.command_port} is in use (another "
            "NatNet server or robotctl sim mocap?); stop it, or pass another --command-port "
            "(0 picks a free one)"
        )
    return f"cannot listen on {where}: {err.strerror or err}"


def _check_datagram_sizes(args: argparse.Namespace, server: SimNatNetServer) -> None:
    """Raise ValueError when the server's datagrams would not fit NatNet's 16-bit length."""
    try:
        server.model_definitions_packet()
        server.frame_packet(server.first_frame_number, 0, 0)
    except ValueError as err:
        raise ValueError(f"--modules {args.modules} is too many: {err}") from None


def _stop_on_signals() -> dict[signal.Signals, Any]:
    """Make Ctrl-C, SIGTERM and SIGHUP (unless ignored, as under nohup) end the serving loop
    with its summary, also SIGINT in a script's background job, which starts with SIGINT
    ignored. Returns the handlers they had, for `_restore_signals`."""
    from robot_ctl.interrupts import stop_signals

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    return {sig: signal.signal(sig, stop) for sig in stop_signals()}


def _restore_signals(previous: dict[signal.Signals, Any]) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def main(argv: Sequence[str] | None = None) -> int:
    """Serve simulated NatNet until Ctrl-C, SIGTERM or --duration; prints a JSON summary at the
    end."""
    parser = argparse.ArgumentParser(
        prog="python -m sim_backend.natnet_server",
        description="Simulated OptiTrack Motive (NatNet over UDP unicast).",
    )
    parser.add_argument("--fps", type=float, default=360.0, help="frames per second (360)")
    parser.add_argument(
        "--natnet", default="4.1", help="NatNet version: 4.1 (default), 4.2, 4.0, 3.1 or 3.0"
    )
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to take commands on: 127.0.0.1 (default) or one of this computer's "
        "interfaces (not 0.0.0.0)",
    )
    parser.add_argument("--command-port", type=int, default=1510, help="command port (1510)")
    parser.add_argument(
        "--client",
        default="127.0.0.1",
        help="the host served (127.0.0.1): each client there gets frames at the address its "
        "CONNECT came from; other hosts get no answer",
    )
    parser.add_argument(
        "--data-port",
        type=int,
        default=1511,
        help="the data port its server info reports (1511; robotctl's recorders bind it by "
        "default)",
    )
    parser.add_argument("--modules", type=int, default=4, help="markers/modules on the line (4)")
    parser.add_argument("--duration", type=float, default=0.0, help="seconds, 0 = until Ctrl-C")
    parser.add_argument("--clock-offset", type=float, default=1000.0, help="server clock offset s")
    parser.add_argument(
        "--clock-skew", type=float, default=0.0, help="server clock skew (1e-4 = 100 ppm)"
    )
    args = parser.parse_args(argv)
    try:
        version = args.natnet
        parse_version(version)
        _check_options(args)
        server = SimNatNetServer(
            LineMarkerSource(args.modules),
            fps=args.fps,
            natnet_version=version,
            host=args.host,
            command_port=args.command_port,
            client_host=args.client,
            data_port=args.data_port,
            clock=ServerClock(offset_s=args.clock_offset, skew=args.clock_skew),
            stream_on_connect=False,
        )
        _check_datagram_sizes(args, server)
    except ValueError as err:
        print(f"natnet_server: error: {err}", file=sys.stderr)
        return 2
    try:
        server.start()
    except OSError as err:
        print(f"natnet_server: error: {_bind_problem(args, err)}", file=sys.stderr)
        return 2
    previous = _stop_on_signals()  # before the line that tells a script it is up
    try:
        print(
            f"NatNet {version} server on {args.host}:{server.command_port}, "
            f"{args.fps:g} FPS to each client that connects from {args.client}",
            flush=True,
        )
        deadline = time.monotonic() + args.duration if args.duration > 0 else math.inf
        while time.monotonic() < deadline:
            time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        for sig in previous:  # a second signal must not cut the stop and the summary short
            signal.signal(sig, signal.SIG_IGN)
        server.stop()
    stats = server.stats
    print(
        json.dumps(
            {
                "frames_sent": stats.frames_sent,
                "late_frames": stats.late_frames,
                "max_lateness_ms": stats.max_lateness_ns / 1e6,
                "send_errors": stats.send_errors,
                "connects": stats.connects,
                "disconnects": stats.disconnects,
                "clients_timed_out": stats.clients_timed_out,
            }
        )
    )
    _restore_signals(previous)  # main() may run in a longer-lived process (tests, scripts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
