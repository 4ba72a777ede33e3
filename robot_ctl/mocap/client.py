"""NatNet client: command channel, data on unicast or multicast, one receive thread.

Lifecycle: `start()` opens the sockets and the receive thread, which sends NAT_CONNECT (again
every `connect_retry_s` until NAT_SERVERINFO arrives), then NAT_REQUEST_MODELDEF (again whenever a
frame has the "tracked models changed" bit), NAT_KEEPALIVE every `keepalive_interval_s` in unicast,
and NAT_ECHOREQUEST (a burst, then every `ECHO_EARLY_INTERVAL_S` for `ECHO_EARLY_S`, then every
`echo_interval_s`) whose replies feed `ClockSync`.
`stop()` sends NAT_DISCONNECT, ends the thread and closes the sockets; the client is also a
context manager.

Unicast: Motive sends each client's frames to the address (ip, port) its NAT_CONNECT came from,
from Motive's data port, and holds the client only while NAT_KEEPALIVEs come from that address
(it drops one silent for about 10 s, and says NAT_DISCONNECTBYTIMEOUT). So in unicast one socket,
bound to `data_port`, sends every command and takes both the replies (from the server's command
port) and the frames (from any other port of the server); as libNatNet does. Multicast: frames
come to the group on the data socket, commands go from a socket of their own.

Every datagram from either socket goes through `decoder.parse_packet`; anything it rejects is
counted in `stats.rejected[reason]` and skipped, and an exception raised by a callback is counted
in `stats.callback_errors`: nothing raises out of the receive loop. Frames are decoded with the
NatNet version of NAT_SERVERINFO (or `natnet_version` when given); frames that arrive before any
version is known are held (up to `UNDECODED_KEPT`) and read once it is, and counted in
`stats.frames_without_version` until then. The callbacks run on the receive
thread and must return quickly (hand the frame to a queue).

Who may say what (each refusal is counted in `stats.rejected` under the key given):
- command traffic (the command socket's, or in unicast what comes from the server's command
  port) is taken only from the server's (ip, command port) ("foreign_sender"); the data path
  takes only frames ("unexpected_on_data_socket", "server_info_on_data_socket") and only from the
  server's IP ("foreign_sender"), and once a frame came, only from that frame's (ip, port) until
  that source is silent for `DATA_SOURCE_SILENCE_S`;
- NAT_SERVERINFO is taken once, while connecting: a NatNet version outside `SUPPORTED_NATNET`, or
  an impossible clock frequency or data port, refuses the server (`wait_for_server_info` raises
  MocapError) instead of decoding frames wrongly. A later identical one is counted in
  `stats.server_info_repeats`; a different one from the server is refused ("server_info_changed")
  but kept: if the server's frames then stop decoding in the old version and decode in its
  version (Motive restarted with another bitstream version), it is taken
  (`stats.server_info_changes`, `server_info_history`), else it changes nothing;
- frames whose number or stamps cannot follow the stream (`sanity.FrameSanity`) are refused under
  the reason it gives, so gap statistics and recorded times stay meaningful.

The server's clock frequency is checked against its frames' own stamps (`frequency`): until the
first frames of a server info confirm it, the stamp checks leave the mid-exposure stamp out, and
the accepted frames are held back (at most `FREQUENCY_HOLD_S`, then handed on as they are), so
that `on_frame` times every frame with a checked frequency; each restarted stream is checked
again (meanwhile the frequency checked before is used). A frequency they refute is replaced by
the one they measure (`frequency_verdict`; `mocap.watch.StreamWatch` tells the user), so the
echo fit and the frame times stay right.
"""

from __future__ import annotations

import ipaddress
import logging
import selectors
import socket
import struct
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from robot_ctl import __version__
from robot_ctl.errors import ExitCode, RobotCtlError, UsageError
from robot_ctl.mocap.clock import ClockSync, EchoSample
from robot_ctl.mocap.decoder import OLDEST_VERSION, parse_packet
from robot_ctl.mocap.frequency import FrequencyCheck, FrequencyVerdict
from robot_ctl.mocap.packets import (
    HEADER,
    MAX_NAME_BYTES,
    EchoResponse,
    EmptyMessage,
    FrameOfData,
    MessageId,
    ModelDefinitions,
    NatNetVersion,
    Rejected,
    ServerInfo,
)
from robot_ctl.mocap.sanity import REORDER_WINDOW, FrameSanity, frame_point

log = logging.getLogger(__name__)

FrameCallback = Callable[[FrameOfData, bytes, int, tuple[str, int]], None]
"""on_frame(frame, raw datagram bytes, receive time ns on time.monotonic_ns, (source ip, port))."""
DatagramCallback = Callable[[bytes, int, tuple[str, int]], None]
"""on_datagram(raw datagram bytes, receive time ns on time.monotonic_ns, (source ip, port))."""

RECEIVE_BUFFER_BYTES = 65536  # larger than any UDP/IPv4 datagram: nothing is cut short
CLIENT_NATNET_VERSION = NatNetVersion(4, 1)
MAX_PENDING_ECHOES = 64
MAX_DRAIN_PER_WAKE = 512
NEWEST_MAJOR = 4  # NatNet 4.x (Motive 3.x) is the newest layout family the decoder knows
SUPPORTED_NATNET = f"{OLDEST_VERSION[0]}.{OLDEST_VERSION[1]} to {NEWEST_MAJOR}.x"
MIN_CLOCK_HZ = 1_000  # NAT_SERVERINFO clock frequencies outside this range are corrupt
MAX_CLOCK_HZ = 100_000_000_000
BROADCAST = ipaddress.IPv4Address("255.255.255.255")
DATA_SOURCE_SILENCE_S = 1.0  # after this long without frames, another source port may take over
RECONNECT_AFTER_S = 2.0  # without frames this long after connecting, CONNECT again ...
RECONNECT_EVERY_S = 1.0  # ... this often, until frames come (a restarted server forgot us)
UNDECODED_KEPT = 4096  # frame datagrams held while they do not decode (11 s at 360 FPS)
MODELDEF_UNREADABLE_TRIES = 3  # NAT_MODELDEF replies that do not decode before it stops asking
FREQUENCY_HOLD_S = 1.0  # longest a stream's first frames wait for the clock frequency check
# After the burst, echoes come this often (one per ClockSync bucket) for this long before they
# slow to `echo_interval_s`: the skew shows only over a lever arm of seconds, and in a trial two
# in three echoes come back slow (1-17 ms, a busy recorder), so more echoes find the fast ones
# sooner (simulated such echoes of a 150 ppm clock: frames 0.24 ms off at most, not 0.91 ms).
ECHO_EARLY_S = 10.0
ECHO_EARLY_INTERVAL_S = 0.25


def natnet_version_supported(version: NatNetVersion) -> bool:
    """True for NatNet versions the decoder reads (2.0 up to 4.x)."""
    return version >= OLDEST_VERSION and version.major <= NEWEST_MAJOR


class MocapError(RobotCtlError):
    """The NatNet server cannot be reached or does not answer."""

    exit_code = ExitCode.MOCAP


class SocketOpenError(MocapError):
    """This computer refused the client's sockets (a data port in use, a foreign local ip);
    the OSError is the `__cause__`."""


@dataclass(slots=True)
class ClientStats:
    """Counters of the receive loop (a copy is returned by `NatNetClient.stats`)."""

    datagrams: int = 0
    bytes: int = 0
    frames: int = 0  # frames accepted and handed to on_frame
    frame_datagrams: int = 0  # NAT_FRAMEOFDATA datagrams from the server, decodable or not
    frames_without_version: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    frame_gaps: int = 0  # frame numbers skipped in the stream and not delivered late since
    gap_events: int = 0
    out_of_order: int = 0  # accepted frames numbered below the newest one (reordering)
    first_frame_number: int | None = None
    last_frame_number: int | None = None
    resyncs: int = 0  # times a restarted stream (new frame numbering) was taken as reference
    server_info_repeats: int = 0  # identical NAT_SERVERINFO after the first (harmless)
    server_info_changes: int = 0  # later, different NAT_SERVERINFO taken (frames proved it)
    callback_errors: int = 0
    socket_errors: int = 0
    connects_sent: int = 0
    server_timeouts: int = 0  # NAT_DISCONNECTBYTIMEOUT from the server (it had dropped us)
    keepalives_sent: int = 0
    modeldef_requests: int = 0
    echoes_sent: int = 0
    echoes_received: int = 0
    echoes_unmatched: int = 0
    receive_buffer_bytes: int = 0

    @property
    def rejected_total(self) -> int:
        """All rejected datagrams, every reason together."""
        return sum(self.rejected.values())

    def count_rejected(self, reason: str) -> None:
        """Count one refused datagram under `reason`."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def _is_ipv4(text: str) -> bool:
    try:
        return isinstance(ipaddress.ip_address(text), ipaddress.IPv4Address)
    except ValueError:
        return False


def is_multicast_group(text: str) -> bool:
    """True for the dotted address of an IPv4 multicast group."""
    return _is_ipv4(text) and ipaddress.ip_address(text).is_multicast


def check_server_ip(server: str, ip: str) -> None:
    """Refuse a NatNet server address that no single Motive answers from (raises UsageError).

    `ip` is `server` resolved. Commands go unicast to the server and only its replies are
    believed, so an empty, unspecified (0.0.0.0), broadcast or multicast address can never work
    (and would send the commands to every host of the network).
    """
    address = ipaddress.IPv4Address(ip)
    if address.is_unspecified or address.is_multicast or address == BROADCAST:
        kind = (
            "an unspecified (0.0.0.0)"
            if address.is_unspecified
            else "a multicast"
            if address.is_multicast
            else "the broadcast"
        )
        shown = f"{server!r}" if server == ip else f"{server!r} ({ip})"
        raise UsageError(
            f"NatNet server {shown} is {kind} address, not one server",
            "give Motive's own unicast IP address, e.g. 192.168.0.106 (a stream sent to a "
            "multicast group is received with `robotctl mocap record --multicast GROUP`)",
        )


def _check_port(what: str, port: int, allow_zero: bool) -> None:
    if not isinstance(port, int) or not (0 if allow_zero else 1) <= port <= 65535:
        raise UsageError(f"{what} {port!r} is not a UDP port", f"give a {what} in 1..65535")


class NatNetClient:
    """A NatNet client for Motive (or the simulated server); see the module docstring.

    `server`: the server's IP; `command_port`/`data_port`: its command port and the local port
    data arrives on (0 = any free port, see `data_address`; in unicast the commands go from it
    too, so that the server streams there); `multicast_group`: join this group for data (on the
    interface `local_ip`) instead of unicast; `on_frame`: called per decoded
    frame; `on_datagram`: called, before decoding, with every datagram the server sent to the data
    socket, decodable or not (for `/mocap/raw`, so a trial can be re-parsed by a later decoder).
    `natnet_version` overrides the version used to decode frames (needed when there is no
    command channel: `use_command_channel=False`, e.g. when listening to a replayed capture).
    """

    def __init__(
        self,
        server: str,
        command_port: int = 1510,
        data_port: int = 1511,
        multicast_group: str | None = None,
        local_ip: str | None = None,
        on_frame: FrameCallback | None = None,
        *,
        natnet_version: str | NatNetVersion | None = None,
        use_command_channel: bool = True,
        on_server_info: Callable[[ServerInfo], None] | None = None,
        on_model_definitions: Callable[[ModelDefinitions], None] | None = None,
        on_echo: Callable[[EchoSample], None] | None = None,
        on_datagram: DatagramCallback | None = None,
        echo_interval_s: float = 1.0,
        echo_burst: int = 10,
        echo_burst_interval_s: float = 0.02,
        keepalive_interval_s: float = 1.0,
        connect_retry_s: float = 0.5,
        modeldef_retry_s: float = 0.5,
        socket_buffer_bytes: int = 4 * 1024 * 1024,
        clock: ClockSync | None = None,
        client_name: str = "robotctl",
    ) -> None:
        _check_port("command port", command_port, allow_zero=False)
        _check_port("data port", data_port, allow_zero=True)
        if multicast_group is not None and not is_multicast_group(multicast_group):
            raise UsageError(
                f"multicast group {multicast_group!r} is not an IPv4 multicast address",
                "use Motive's group (Edit > Settings > Streaming), e.g. --multicast 239.255.42.99",
            )
        if local_ip is not None and not _is_ipv4(local_ip):
            raise UsageError(
                f"local IP {local_ip!r} is not an IPv4 address",
                "give the address of the interface facing Motive, e.g. --local-ip 192.168.0.10",
            )
        self.server = server
        self.command_port = command_port
        self.data_port = data_port
        self.multicast_group = multicast_group
        self.local_ip = local_ip
        self.on_frame = on_frame
        self.on_server_info = on_server_info
        self.on_model_definitions = on_model_definitions
        self.on_echo = on_echo
        self.on_datagram = on_datagram
        self.use_command_channel = use_command_channel
        self.version_override = (
            NatNetVersion.parse(natnet_version) if natnet_version is not None else None
        )
        self.echo_interval_ns = round(echo_interval_s * 1e9)
        self.echo_burst = echo_burst
        self.echo_burst_interval_ns = round(echo_burst_interval_s * 1e9)
        self.keepalive_interval_ns = round(keepalive_interval_s * 1e9)
        self.connect_retry_ns = round(connect_retry_s * 1e9)
        self.modeldef_retry_ns = round(modeldef_retry_s * 1e9)
        self.socket_buffer_bytes = socket_buffer_bytes
        self.clock = clock if clock is not None else ClockSync()
        self.client_name = client_name

        self._server_ip = server
        self._stats = ClientStats()
        self._server_info: ServerInfo | None = None
        self._server_info_candidate: ServerInfo | None = None  # a different one, not yet proven
        self._unreadable_server_info: str | None = None  # why the last one did not decode
        self._unusable_infos_told: list[ServerInfo] = []  # later server infos refused, said so
        # Frame datagrams that did not decode since the last one that did: read again when a
        # new server info is taken (a server restarted in another version streams before it
        # answers the CONNECT that fetches its info).
        self._undecoded: deque[tuple[bytes, int, tuple[str, int], str]] = deque(
            maxlen=UNDECODED_KEPT
        )
        self.server_info_history: list[tuple[int, ServerInfo]] = []  # (taken at ns, info)
        self._model_definitions: ModelDefinitions | None = None
        self._server_info_event = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._command_socket: socket.socket | None = None
        self._data_socket: socket.socket | None = None
        self._selector: selectors.BaseSelector | None = None
        self._pending_echoes: OrderedDict[int, None] = OrderedDict()
        self._send_lock = threading.Lock()
        self._next_connect_ns = 0
        self._next_keepalive_ns = 0
        self._next_echo_ns = 0
        self._echo_burst_left = echo_burst
        self._echo_early_until_ns: int | None = None  # None: from the first echo after the burst
        self._modeldef_wanted = False
        self._last_modeldef_request_ns = -(1 << 62)
        self._modeldef_unreadable = 0  # replies of this server info that did not decode
        self._refusal: MocapError | None = None
        self._sanity = FrameSanity()
        self._frequency_check: FrequencyCheck | None = None  # the current stream's
        self._verdict: FrequencyVerdict | None = None  # the latest one of this server info
        self._checked_frequency_hz: float | None = None  # the frequency the frames confirmed
        self._held: list[tuple[FrameOfData, bytes, int, tuple[str, int]]] = []  # see _deliver
        self._holding = True  # False once this server info's hold ran out
        self._restart_run: list[tuple[FrameOfData, bytes, int, tuple[str, int], str]] = []
        self._missing: set[int] = set()  # frame numbers of recent gaps a late frame may fill
        self._data_source: tuple[str, int] | None = None
        self._data_source_ns = 0
        self._server_info_ns = 0  # when NAT_SERVERINFO was taken (monotonic ns)

    # ------------------------------------------------------------------ public API

    @property
    def stats(self) -> ClientStats:
        """A snapshot of the receive-loop counters."""
        return replace(self._stats, rejected=dict(self._stats.rejected))

    @property
    def server_info(self) -> ServerInfo | None:
        """The last NAT_SERVERINFO, or None before the server answered."""
        return self._server_info

    @property
    def frequency_verdict(self) -> FrequencyVerdict | None:
        """The server's clock frequency against the one its frames show: the latest verdict
        of this server info's streams (None before the first, and for servers without a
        frequency or without frame stamps)."""
        return self._verdict

    @property
    def frequency_pending(self) -> bool:
        """True while the server reports a clock frequency its frames did not yet measure."""
        return self._frequency_check is not None and self._verdict is None

    @property
    def model_definitions(self) -> ModelDefinitions | None:
        """The last NAT_MODELDEF, or None before one arrived."""
        return self._model_definitions

    @property
    def natnet_version(self) -> NatNetVersion | None:
        """The version frames are decoded with (override, else the server's), or None."""
        if self.version_override is not None:
            return self.version_override
        return self._server_info.natnet_version if self._server_info else None

    @property
    def data_address(self) -> tuple[str, int]:
        """The local (ip, port) the data socket is bound to (after `start()`)."""
        if self._data_socket is None:
            raise MocapError("the NatNet client is not started", "call start() first")
        return self._data_socket.getsockname()[:2]

    @property
    def command_address(self) -> tuple[str, int] | None:
        """The local (ip, port) commands go from (in unicast the data socket's), or None
        without a command channel."""
        return self._command_socket.getsockname()[:2] if self._command_socket else None

    def start(self) -> NatNetClient:
        """Open the sockets and start the receive thread; returns self. Raises MocapError."""
        if self._thread is not None:
            return self
        try:
            self._server_ip = socket.gethostbyname(self.server)
        except OSError as err:
            raise MocapError(
                f"cannot resolve the NatNet server {self.server!r}: {err}",
                "give Motive's IP address, e.g. 192.168.0.106",
            ) from err
        check_server_ip(self.server, self._server_ip)
        try:
            self._open_sockets()
        except OSError as err:
            self._close_sockets()
            raise SocketOpenError(
                f"cannot open the NatNet sockets (data port {self.data_port}, "
                f"local ip {self.local_ip or 'default'}): {err.strerror or err}",
                "pick another data port, or check that the local ip is an address of this computer",
            ) from err
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="natnet-client", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the receive thread, send a DISCONNECT and close the sockets; frames still held
        for the frequency check then go to `on_frame`, on the caller's thread. The DISCONNECT
        comes after the thread, which could otherwise still send a CONNECT or keepalive after
        it (the server would then stream to a closed port until its client timeout)."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout_s)
        stopped = not self._thread.is_alive()
        self._thread = None
        self._send(MessageId.DISCONNECT)  # nothing without a command socket
        self._close_sockets()
        if stopped:  # frames still held for the frequency check go on: none is dropped
            self._release_held()
        elif self._held:  # the thread may still be handing them on: never twice
            log.warning(
                "the NatNet receive thread did not stop within %.1f s: %d frames held for the "
                "clock frequency check were not handed on",
                timeout_s,
                len(self._held),
            )

    def __enter__(self) -> NatNetClient:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def wait_for_server_info(self, timeout_s: float = 2.0) -> ServerInfo:
        """Block until NAT_SERVERINFO arrived; raises MocapError after `timeout_s` seconds, or
        at once when the server's info was refused (unsupported NatNet version, corrupt)."""
        self._server_info_event.wait(timeout_s)
        if self._refusal is not None:
            raise self._refusal
        if self._server_info is None and self._unreadable_server_info is not None:
            raise MocapError(
                f"{self.server}:{self.command_port} answered with a NAT_SERVERINFO robotctl "
                f"cannot read ({self._unreadable_server_info}), and no readable one within "
                f"{timeout_s} s",
                "check that only Motive (or another NatNet server) answers on that address and "
                "command port, and that it is a NatNet version robotctl reads "
                f"({SUPPORTED_NATNET})",
            )
        if self._server_info is None:
            raise MocapError(
                f"no NAT_SERVERINFO from {self.server}:{self.command_port} within {timeout_s} s",
                "check that Motive streams (Edit > Settings > Streaming), the server address "
                "and its command port (Motive's default 1510), and that a firewall does not "
                "block UDP",
            )
        return self._server_info

    def request_model_definitions(self) -> None:
        """Ask the server for its model definitions (the reply updates `model_definitions`)."""
        self._modeldef_wanted = True
        self._last_modeldef_request_ns = time.monotonic_ns()
        self._stats.modeldef_requests += 1
        self._send(MessageId.REQUEST_MODELDEF)

    @property
    def refusal(self) -> MocapError | None:
        """Why the server's NAT_SERVERINFO was refused (None if it was not)."""
        return self._refusal

    def process_datagram(
        self,
        data: bytes,
        source: tuple[str, int],
        receive_ns: int,
        *,
        on_command_socket: bool = False,
    ) -> None:
        """Handle one received datagram as the receive loop does (never raises).

        `on_command_socket`: it is command traffic: it came to the command socket, or in unicast
        (one socket) from the server's command port; else it is on the data path.
        """
        stats = self._stats
        stats.datagrams += 1
        stats.bytes += len(data)
        message_id = int.from_bytes(data[:2], "little") if len(data) >= 2 else None
        if not self._sender_allowed(source, receive_ns, on_command_socket, message_id):
            stats.count_rejected("foreign_sender")
            log.debug("dropped NatNet datagram from %s (not the server)", source)
            return
        if message_id == MessageId.FRAMEOFDATA:
            stats.frame_datagrams += 1
        if not on_command_socket:
            self._call(self.on_datagram, data, receive_ns, source)
        message = parse_packet(data, self.natnet_version)
        if isinstance(message, Rejected) and message_id == MessageId.FRAMEOFDATA:
            message = self._try_server_info_candidate(data, message, receive_ns)
            if isinstance(message, Rejected):
                self._keep_undecoded(data, receive_ns, source, message.reason)
        elif isinstance(message, FrameOfData):
            self._undecoded.clear()
        if isinstance(message, Rejected):
            if message.message_id == MessageId.SERVERINFO and on_command_socket:
                self._unreadable_server_info = f"{message.reason}: {message.detail}"
            if message.message_id == MessageId.MODELDEF and self._modeldef_wanted:
                self._give_up_unreadable_models(message)
            if message.reason == "no_version" and message.message_id == MessageId.FRAMEOFDATA:
                stats.frames_without_version += 1
            else:
                stats.count_rejected(message.reason)
                log.debug("rejected NatNet datagram from %s: %s", source, message.detail)
            return
        if not on_command_socket and not isinstance(message, FrameOfData):
            if isinstance(message, ServerInfo):
                stats.count_rejected("server_info_on_data_socket")
            else:
                stats.count_rejected("unexpected_on_data_socket")
            return
        if isinstance(message, FrameOfData):
            self._handle_frame(message, data, receive_ns, source)
        elif isinstance(message, EchoResponse):
            self._handle_echo(message, receive_ns)
        elif isinstance(message, ServerInfo):
            self._handle_server_info(message)
        elif isinstance(message, ModelDefinitions):
            self._model_definitions = message
            self._modeldef_wanted = False
            self._call(self.on_model_definitions, message)
        elif (
            isinstance(message, EmptyMessage)
            and message.message_id == MessageId.DISCONNECTBYTIMEOUT
        ):
            self._dropped_by_server(receive_ns)

    def _dropped_by_server(self, now_ns: int) -> None:
        """The server dropped this client (no keepalive reached it for too long: a stalled
        host, a lost network): CONNECT again at once, so that its frames come back."""
        self._stats.server_timeouts += 1
        log.warning(
            "the NatNet server %s:%d dropped this client (it had no keepalive from it for too "
            "long): connecting again",
            self.server,
            self.command_port,
        )
        if self._server_info is not None and self._refusal is None:
            self._send_connect(now_ns, round(RECONNECT_EVERY_S * 1e9))

    # ------------------------------------------------------------------ handlers

    def _sender_allowed(
        self,
        source: tuple[str, int],
        receive_ns: int,
        on_command_socket: bool,
        message_id: int | None,
    ) -> bool:
        """Only the server talks to us: its command port on the command socket, its IP (and
        the port its frames come from) on the data socket."""
        if on_command_socket:
            return source[0] == self._server_ip and source[1] == self.command_port
        if source[0] != self._server_ip:
            return False
        if self._data_source is None or source == self._data_source:
            return True
        silence_ns = receive_ns - self._data_source_ns
        # Another port of the server's host: only when the known source fell silent (restart).
        return message_id == MessageId.FRAMEOFDATA and silence_ns > DATA_SOURCE_SILENCE_S * 1e9

    def _handle_frame(
        self, frame: FrameOfData, data: bytes, receive_ns: int, source: tuple[str, int]
    ) -> None:
        stats = self._stats
        point = frame_point(frame, receive_ns, self._checked_frequency_hz)
        reason, new_reference = self._sanity.check(point)
        if reason is not None:
            stats.count_rejected(reason)
            log.debug("implausible NatNet frame %d from %s: %s", point.number, source, reason)
            # Keep the refused frames that may be the start of a restarted stream: when their
            # run resyncs they are handed on too, so a restart loses nothing.
            run = self._sanity.run_length
            if run <= 1:
                self._restart_run = []
            if run >= 1:
                self._restart_run.append((frame, data, receive_ns, source, reason))
            return
        held, self._restart_run = self._restart_run, []
        if new_reference and stats.last_frame_number is not None and held:
            for earlier, earlier_data, earlier_ns, earlier_source, earlier_reason in held:
                stats.rejected[earlier_reason] -= 1
                if not stats.rejected[earlier_reason]:
                    del stats.rejected[earlier_reason]
                self._accept_frame(earlier, earlier_data, earlier_ns, earlier_source, new_reference)
                new_reference = False
        self._accept_frame(frame, data, receive_ns, source, new_reference)

    def _accept_frame(
        self,
        frame: FrameOfData,
        data: bytes,
        receive_ns: int,
        source: tuple[str, int],
        new_reference: bool,
    ) -> None:
        """Count an accepted frame (gaps, reordering, restarts) and hand it to on_frame."""
        stats = self._stats
        self._data_source, self._data_source_ns = source, receive_ns
        stats.frames += 1
        stats.resyncs = self._sanity.resyncs
        number = frame.frame_number
        last = stats.last_frame_number
        if last is None:
            stats.first_frame_number = number
            stats.last_frame_number = number
        elif new_reference:  # a restarted stream: its jump is no gap
            log.info("NatNet frame numbering restarted: %d after %d", number, last)
            if self._frequency_check is not None:  # check the new stream's clock again
                self._frequency_check = FrequencyCheck(self._frequency_check.reported_hz)
                self._holding = False  # without holding its frames back
            stats.last_frame_number = number
            self._missing.clear()
            # A restarted server may run another clock: echo again at once to find out.
            self._echo_burst_left = self.echo_burst
            self._echo_early_until_ns = None
            self._next_echo_ns = 0
        elif number == last + 1:
            stats.last_frame_number = number
        elif number > last:
            stats.frame_gaps += number - last - 1
            stats.gap_events += 1
            stats.last_frame_number = number
            self._missing.update(range(max(last + 1, number - REORDER_WINDOW), number))
        else:
            stats.out_of_order += 1
            if number in self._missing:  # a late frame fills its gap: it was not lost
                self._missing.discard(number)
                stats.frame_gaps -= 1
        if len(self._missing) > 4 * REORDER_WINDOW:  # forget gaps too old to be filled
            self._missing = {n for n in self._missing if n >= number - REORDER_WINDOW}
        self._check_frequency(frame, receive_ns)
        if (
            frame.tracked_models_changed
            and self._command_socket is not None
            and self._modeldef_unreadable < MODELDEF_UNREADABLE_TRIES  # not given up on
            and receive_ns - self._last_modeldef_request_ns >= self.modeldef_retry_ns
        ):
            self.request_model_definitions()
        self._deliver(frame, data, receive_ns, source)

    def _deliver(
        self, frame: FrameOfData, data: bytes, receive_ns: int, source: tuple[str, int]
    ) -> None:
        """Hand the frame to on_frame, after the frames held back for the frequency check:
        while it is pending they are held, for at most FREQUENCY_HOLD_S of receive time."""
        held = self._held
        if self.frequency_pending and self._holding:
            if not held or receive_ns - held[0][2] < FREQUENCY_HOLD_S * 1e9:
                held.append((frame, data, receive_ns, source))
                return
            self._holding = False  # no verdict in time: frames go on as they come
        self._release_held()
        self._call(self.on_frame, frame, data, receive_ns, source)

    def _release_expired_hold(self, now: int) -> int:
        """Hand on the held frames once they waited FREQUENCY_HOLD_S, even when no frame comes
        after them (a stream that stopped); returns the ns until that is due."""
        if not self._held:
            return 50_000_000
        due = self._held[0][2] + round(FREQUENCY_HOLD_S * 1e9)
        if now < due:
            return due - now
        self._holding = False
        self._release_held()
        return 50_000_000

    def _release_held(self) -> None:
        held, self._held = self._held, []
        for item in held:
            self._call(self.on_frame, *item)

    def _check_frequency(self, frame: FrameOfData, receive_ns: int) -> None:
        """Feed the frame's stamps to the frequency check; at its verdict, time frames with the
        frequency the frames confirmed or measured (and say so when it is not the server's)."""
        check = self._frequency_check
        if check is None:
            return
        verdict = check.add(frame.timestamp, frame.stamp_camera_mid_exposure, receive_ns)
        if verdict is None:
            return
        if verdict.refuted and self._take_candidate_clock(verdict, receive_ns):
            return  # published as the new server info's (confirmed) verdict
        self._use_checked_frequency(verdict.used_hz)
        self._verdict = verdict  # published only now: a taken candidate's refutation never is
        if self.clock.frequency_hz != verdict.used_hz:  # refuted, or confirmed after a refutation
            self.clock.set_frequency(verdict.used_hz)
        if not verdict.refuted:
            return
        log.info(  # the user is told by mocap.watch.StreamWatch
            "the NatNet server %s:%d reports a clock frequency of %d Hz, but its frames' "
            "stamps advance %.0f ticks per second of their timestamps: frames are timed with "
            "%.0f Hz",
            self.server,
            self.command_port,
            verdict.reported_hz,
            verdict.measured_hz,
            verdict.measured_hz,
        )

    def _use_checked_frequency(self, frequency_hz: float) -> None:
        """Check mid-exposure stamps with `frequency_hz` from now on (afresh if it changed)."""
        if frequency_hz != self._checked_frequency_hz:  # None too: the kept ones may be older
            self._sanity.forget_exposure_stamps()
        self._checked_frequency_hz = frequency_hz

    def _take_candidate_clock(self, verdict: FrequencyVerdict, now_ns: int) -> bool:
        """A refuted frequency where a different server info from the server is pending with
        the version in use and the frequency the frames measured: the server restarted on
        another clock (Motive on another computer), and its new info is right: take it (True)."""
        candidate, current = self._server_info_candidate, self._server_info
        frequency = candidate.high_res_clock_frequency if candidate is not None else None
        if candidate is None or current is None or not frequency:
            return False
        if candidate.natnet_version != current.natnet_version:
            return False
        confirmed = FrequencyVerdict(frequency, verdict.measured_hz, None)
        if not confirmed.confirmed:
            return False
        self._adopt_candidate(
            candidate,
            now_ns,
            f"the NatNet server {self.server}:{self.command_port} changed its clock frequency "
            f"from {verdict.reported_hz:.0f} to {frequency} Hz (Motive restarted on another "
            "computer?): frames are timed with the new one",
        )
        assert self._frequency_check is not None
        self._frequency_check.verdict = self._verdict = confirmed  # its frames measured it
        self._use_checked_frequency(float(frequency))
        self._holding = False
        return True

    def _handle_echo(self, echo: EchoResponse, receive_ns: int) -> None:
        if echo.client_stamp not in self._pending_echoes:
            self._stats.echoes_unmatched += 1
            return
        del self._pending_echoes[echo.client_stamp]
        self._stats.echoes_received += 1
        sample = self.clock.add_echo(echo.client_stamp, echo.server_ticks, receive_ns)
        self._call(self.on_echo, sample)

    def _give_up_unreadable_models(self, rejected: Rejected) -> None:
        """A NAT_MODELDEF that does not decode: asked again, it would come the same, every
        `modeldef_retry_s` for the whole session. After MODELDEF_UNREADABLE_TRIES say so once and
        stop asking (the frames do not need it; the trial file then lacks natnet_models)."""
        self._modeldef_unreadable += 1
        if self._modeldef_unreadable < MODELDEF_UNREADABLE_TRIES:
            return
        self._modeldef_wanted = False
        log.warning(
            "the NatNet server's model definitions do not decode as NatNet %s (%s: %s), %d "
            "times: no longer asked for; frames are recorded all the same, without the models' "
            "names (fix: set Motive's bitstream version, Edit > Settings > Streaming, to one "
            "robotctl reads, 4.2 or older)",
            self.natnet_version,
            rejected.reason,
            rejected.detail,
            self._modeldef_unreadable,
        )

    def _handle_server_info(self, info: ServerInfo) -> None:
        if self._server_info is not None or self._refusal is not None:
            if info == self._server_info:
                self._stats.server_info_repeats += 1
            else:  # taken only once frames prove it (`_try_server_info_candidate`)
                self._stats.count_rejected("server_info_changed")
                problem = self._server_info_problem(info) if self._refusal is None else None
                if self._refusal is None and problem is None:
                    self._server_info_candidate = info
                elif problem is not None and info not in self._unusable_infos_told[-16:]:
                    # Once per server info, not at every CONNECT; the last 16 remembered.
                    self._unusable_infos_told = [*self._unusable_infos_told[-15:], info]
                    log.warning(
                        "the NatNet server now reports what robotctl cannot use: %s; frames it "
                        "sends in another layout are kept in /mocap/raw only (fix: %s)",
                        problem.message,
                        problem.fix,
                    )
            return
        problem = self._server_info_problem(info)
        if problem is not None:
            self._refusal = problem
            self._server_info_event.set()
            return
        self._server_info_ns = time.monotonic_ns()
        self._next_connect_ns = 0  # the connect retries are over: a later CONNECT may go at once
        self._take_server_info(info, self._server_info_ns)  # and the frames that came before it
        self._server_info_event.set()

    def _take_server_info(self, info: ServerInfo, now_ns: int) -> None:
        """Decode with `info` from now on (version, clock), ask for its models, and read the
        held frame datagrams again in its version; `server_info_history` gets it at the first
        of them taken (where `/mocap/raw` is in its version), else at `now_ns`."""
        self._server_info = info
        if info.high_res_clock_frequency:
            self.clock.set_frequency(info.high_res_clock_frequency)
            self._frequency_check = FrequencyCheck(info.high_res_clock_frequency)
        else:
            self._frequency_check = None
        self._verdict = None
        self._checked_frequency_hz = None
        self._holding = True
        self._modeldef_unreadable = 0
        self.request_model_definitions()
        self._next_echo_ns = 0
        self._call(self.on_server_info, info)
        first_ns = self._read_undecoded_again(info.natnet_version)
        self.server_info_history.append((now_ns if first_ns is None else first_ns, info))

    def _try_server_info_candidate(
        self, data: bytes, rejected: Rejected, receive_ns: int
    ) -> FrameOfData | Rejected:
        """A frame that does not decode in the current version, with a different server info
        from the server pending: when the frame decodes in that info's version, the server has
        changed (Motive restarted with another bitstream version): take the new info."""
        candidate, current = self._server_info_candidate, self._server_info
        if candidate is None or current is None or self.version_override is not None:
            return rejected
        if candidate.natnet_version == current.natnet_version:
            return rejected
        message = parse_packet(data, candidate.natnet_version)
        if not isinstance(message, FrameOfData):
            return rejected
        self._adopt_candidate(
            candidate,
            receive_ns,
            f"the NatNet server now speaks NatNet {candidate.natnet_version} (was "
            f"{current.natnet_version}; Motive restarted with another bitstream version?): its "
            f"frames are read as {candidate.natnet_version}, from the first one that did not "
            f"decode ({len(self._undecoded)} held)",
        )
        return message

    def _adopt_candidate(self, candidate: ServerInfo, now_ns: int, why: str) -> None:
        """Take the pending server info that the frames proved (`why` says how, on stderr)."""
        self._server_info_candidate = None
        self._stats.server_info_changes += 1
        log.warning("%s", why)
        self._take_server_info(candidate, now_ns)

    def _read_undecoded_again(self, version: NatNetVersion) -> int | None:
        """Decode the held frame datagrams (oldest first) in `version`, which the server now
        reports, and take those that decode; they are no longer counted as refused. Returns
        the receive time (ns) of the first one taken, or None."""
        held, self._undecoded = list(self._undecoded), deque(maxlen=UNDECODED_KEPT)
        first_ns = None
        for data, receive_ns, source, reason in held:
            frame = parse_packet(data, version)
            if not isinstance(frame, FrameOfData):
                continue
            if first_ns is None:
                first_ns = receive_ns
            if reason == "no_version":
                self._stats.frames_without_version -= 1
            else:
                self._uncount_rejected(reason)
            self._handle_frame(frame, data, receive_ns, source)
        return first_ns

    def _keep_undecoded(
        self, data: bytes, receive_ns: int, source: tuple[str, int], reason: str
    ) -> None:
        """Hold a frame datagram that did not decode: one that came before the server info
        (read once it comes), or one the current version cannot read; then, without a new
        server info pending, ask the server for one at once (it may have restarted in another
        NatNet version)."""
        if self.version_override is not None:
            return
        if self._server_info is None:
            if reason == "no_version" and self._refusal is None:
                self._undecoded.append((data, receive_ns, source, reason))
            return
        self._undecoded.append((data, receive_ns, source, reason))
        if self._server_info_candidate is None and receive_ns >= self._next_connect_ns:
            self._send_connect(receive_ns, round(RECONNECT_EVERY_S * 1e9))

    def _send_connect(self, now_ns: int, next_after_ns: int) -> None:
        """Send NAT_CONNECT now; the next may go `next_after_ns` later."""
        self._stats.connects_sent += 1
        self._send(MessageId.CONNECT, self._connect_payload())
        self._next_connect_ns = now_ns + next_after_ns

    def _uncount_rejected(self, reason: str) -> None:
        left = self._stats.rejected.get(reason, 0) - 1
        if left > 0:
            self._stats.rejected[reason] = left
        else:
            self._stats.rejected.pop(reason, None)

    def _server_info_problem(self, info: ServerInfo) -> MocapError | None:
        """Why this NAT_SERVERINFO cannot be used, or None."""
        where = f"the NatNet server {self.server}:{self.command_port} ({info.app_name!r})"
        version = info.natnet_version
        if self.version_override is None and not natnet_version_supported(version):
            return MocapError(
                f"{where} speaks NatNet {version}; robotctl reads NatNet {SUPPORTED_NATNET}",
                "set Motive's streaming bitstream version to 4.1 or 3.1 (Edit > Settings > "
                "Streaming, or Motive 3.x 'Bitstream Version'), or use a robotctl that knows "
                f"NatNet {version}",
            )
        frequency = info.high_res_clock_frequency
        if frequency is not None and not MIN_CLOCK_HZ <= frequency <= MAX_CLOCK_HZ:
            return MocapError(
                f"{where} reports a clock frequency of {frequency} Hz, outside "
                f"{MIN_CLOCK_HZ}..{MAX_CLOCK_HZ} Hz: its server info is corrupt",
                "check that only Motive answers on that address and command port",
            )
        if info.data_port is not None and info.data_port == 0:
            return MocapError(
                f"{where} reports data port 0: its server info is corrupt",
                "check that only Motive answers on that address and command port",
            )
        return None

    def _call(self, callback: Callable[..., None] | None, *args: object) -> None:
        if callback is None:
            return
        try:
            callback(*args)
        except Exception:  # a callback bug must not stop the receive loop
            self._stats.callback_errors += 1
            log.exception("NatNet client callback %r failed", callback)

    # ------------------------------------------------------------------ sockets

    def _default_bind_ip(self) -> str:
        if self.local_ip:
            return self.local_ip
        return "127.0.0.1" if _is_loopback(self._server_ip) else "0.0.0.0"

    def _open_sockets(self) -> None:
        bind_ip = self._default_bind_ip()
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        self._data_socket = data
        data.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.socket_buffer_bytes)
        self._stats.receive_buffer_bytes = data.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        if self.multicast_group:
            data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            data.bind(("", self.data_port))
            interface = socket.inet_aton(self.local_ip or "0.0.0.0")
            membership = socket.inet_aton(self.multicast_group) + interface
            data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        else:
            data.bind((bind_ip, self.data_port))
        data.setblocking(False)
        selector = selectors.DefaultSelector()
        self._selector = selector
        selector.register(data, selectors.EVENT_READ)
        if self.use_command_channel and not self.multicast_group:
            # Motive streams unicast to where the CONNECT came from and holds the session by
            # the keepalives from there: every command goes from the data socket.
            self._command_socket = data
        elif self.use_command_channel:
            command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            self._command_socket = command
            command.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.socket_buffer_bytes)
            command.bind((bind_ip, 0))
            command.setblocking(False)
            selector.register(command, selectors.EVENT_READ)

    def _close_sockets(self) -> None:
        if self._selector is not None:
            self._selector.close()
            self._selector = None
        for sock in (self._command_socket, self._data_socket):
            if sock is not None:
                sock.close()  # twice for the one unicast socket: closing again does nothing
        self._command_socket = None
        self._data_socket = None

    def _send(self, message_id: int, payload: bytes = b"") -> bool:
        sock = self._command_socket
        if sock is None:
            return False
        packet = HEADER.pack(message_id, len(payload)) + payload
        try:
            with self._send_lock:
                sock.sendto(packet, (self._server_ip, self.command_port))
        except OSError as err:
            self._stats.socket_errors += 1
            log.debug("NatNet send of message %d failed: %s", message_id, err)
            return False
        return True

    def _connect_payload(self) -> bytes:
        name = self.client_name.encode("utf-8")[: MAX_NAME_BYTES - 1]
        numbers = [int(p) for p in __version__.split(".")[:4] if p.isdigit()]
        app_version = bytes([*numbers, 0, 0, 0, 0][:4])
        return name.ljust(MAX_NAME_BYTES, b"\0") + app_version + bytes(CLIENT_NATNET_VERSION)

    # ------------------------------------------------------------------ loop

    def _timers(self, now: int) -> int:
        """Send what is due; returns the ns until the next timer."""
        if self._command_socket is None:
            return 50_000_000
        due: list[int] = []
        if self._refusal is not None:
            return 50_000_000
        if self._server_info is None:
            if now >= self._next_connect_ns:
                self._send_connect(now, self.connect_retry_ns)
            due.append(self._next_connect_ns)
        else:
            if self._modeldef_wanted and now - self._last_modeldef_request_ns >= (
                self.modeldef_retry_ns
            ):
                self.request_model_definitions()
            # A server that restarted forgot this client: when frames stop, CONNECT again (a
            # server that is still up only answers with the same server info again).
            silent_since = max(self._data_source_ns, self._server_info_ns)
            if now - silent_since >= RECONNECT_AFTER_S * 1e9:
                if now >= self._next_connect_ns:
                    self._send_connect(now, round(RECONNECT_EVERY_S * 1e9))
                due.append(self._next_connect_ns)
            else:
                due.append(silent_since + round(RECONNECT_AFTER_S * 1e9))
            if not self.multicast_group and self.keepalive_interval_ns > 0:
                if now >= self._next_keepalive_ns:
                    self._stats.keepalives_sent += 1
                    self._send(MessageId.KEEPALIVE)
                    self._next_keepalive_ns = now + self.keepalive_interval_ns
                due.append(self._next_keepalive_ns)
            if self.echo_interval_ns > 0:
                if now >= self._next_echo_ns:
                    self._send_echo()
                    if self._echo_burst_left > 0:
                        self._echo_burst_left -= 1
                        self._next_echo_ns = now + self.echo_burst_interval_ns
                    else:
                        self._next_echo_ns = now + self._echo_interval_after_burst(now)
                due.append(self._next_echo_ns)
        return max(0, min(due, default=now + 50_000_000) - now)

    def _echo_interval_after_burst(self, now_ns: int) -> int:
        """The wait (ns) to the next echo after one sent at `now_ns` past the burst:
        ECHO_EARLY_INTERVAL_S (or `echo_interval_s` if shorter) for ECHO_EARLY_S, then
        `echo_interval_s`."""
        if self._echo_early_until_ns is None:
            self._echo_early_until_ns = now_ns + round(ECHO_EARLY_S * 1e9)
        if now_ns < self._echo_early_until_ns:
            return min(self.echo_interval_ns, round(ECHO_EARLY_INTERVAL_S * 1e9))
        return self.echo_interval_ns

    def _send_echo(self) -> None:
        stamp = time.monotonic_ns()
        self._pending_echoes[stamp] = None
        while len(self._pending_echoes) > MAX_PENDING_ECHOES:
            self._pending_echoes.popitem(last=False)
        if self._send(MessageId.ECHOREQUEST, struct.pack("<Q", stamp)):
            self._stats.echoes_sent += 1

    def _drain(self, sock: socket.socket, buffer: bytearray, view: memoryview) -> None:
        shared = self._command_socket is self._data_socket  # unicast: one socket for both
        on_command_socket = sock is self._command_socket
        command = (self._server_ip, self.command_port)
        for _ in range(MAX_DRAIN_PER_WAKE):
            try:
                size, source = sock.recvfrom_into(buffer)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as err:  # e.g. ICMP port unreachable reported on the socket
                self._stats.socket_errors += 1
                log.debug("NatNet receive error: %s", err)
                return
            receive_ns = time.monotonic_ns()
            if shared:  # a frame is data whichever of the server's ports it came from
                on_command_socket = source[:2] == command and not (
                    size >= 2 and buffer[0] | buffer[1] << 8 == MessageId.FRAMEOFDATA
                )
            self.process_datagram(
                bytes(view[:size]), source[:2], receive_ns, on_command_socket=on_command_socket
            )

    def _run(self) -> None:
        buffer = bytearray(RECEIVE_BUFFER_BYTES)
        view = memoryview(buffer)
        selector = self._selector
        assert selector is not None
        while not self._stop.is_set():
            try:
                now = time.monotonic_ns()
                wait_ns = min(self._release_expired_hold(now), self._timers(now))
                events = selector.select(min(wait_ns, 50_000_000) / 1e9)
                for key, _mask in events:
                    self._drain(key.fileobj, buffer, view)  # type: ignore[arg-type]
            except Exception:  # the loop must survive anything; count it and go on
                self._stats.socket_errors += 1
                log.exception("NatNet receive loop error")
                time.sleep(0.01)
