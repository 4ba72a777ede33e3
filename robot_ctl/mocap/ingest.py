"""Mocap ingest: NatNet frames → one encoded `/mocap` message → recorder and telemetry.

Each frame is encoded once (`messages.encode("mocap", ...)`) with `t_ns` = its mid-exposure time
on the controller's monotonic clock; the same bytes go to the trial file and to zenoh. The raw
datagram, and every other datagram the server sends to the data port (undecodable, refused or
not a frame), goes to `/mocap/raw`, so a trial can be re-parsed later. Echo round trips, server
info and model definitions are stored as metadata records when the ingest stops.
"""

from __future__ import annotations

import errno
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from robot_ctl import messages
from robot_ctl.errors import RobotCtlError, UsageError
from robot_ctl.mocap.client import MocapError, NatNetClient, SocketOpenError, is_multicast_group
from robot_ctl.mocap.clock import EchoSample
from robot_ctl.mocap.packets import SIMULATED_APP_NAME, FrameOfData, ModelDefinitions


class MocapSink(Protocol):
    """Where ingested frames go (a `TrialRecorder` satisfies it)."""

    def log_mocap(self, payload: bytes, message: dict[str, Any], t_ns: int) -> bool: ...

    def log_raw_mocap(self, datagram: bytes, receive_ns: int, source: tuple[str, int]) -> bool: ...

    def add_metadata(self, name: str, values: dict[str, Any]) -> None: ...


@dataclass(frozen=True)
class MocapTarget:
    """Where Motive is: server IP and command port, the local data port, optional multicast."""

    server: str
    command_port: int = 1510
    data_port: int = 1511
    multicast_group: str | None = None
    local_ip: str | None = None
    data_port_flag: str = "--data-port"  # the command's flag for data_port, named in fixes
    multicast_flag: str | None = "--multicast"  # the command's flag joining a group, if it has one
    simulated: bool = False  # the simulated OptiTrack of this run's own world (no Motive)
    marker_dropout: float = 0.0  # that world's chance per frame of occluding a marker


def parse_mocap_target(text: str) -> MocapTarget:
    """`HOST` or `HOST:PORT` (PORT = Motive's command port, default 1510) as a MocapTarget."""
    host, _, port = text.partition(":")
    if not host:
        raise UsageError(f"--mocap {text!r} has no host", "pass --mocap HOST or HOST:PORT")
    if not port:
        return MocapTarget(host)
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--mocap {text!r}: bad port {port!r}", "pass a port in 1..65535")
    return MocapTarget(host, command_port=int(port))


class MocapIngest:
    """Runs a NatNet client and forwards every frame to a recorder and/or a publisher.

    `publish(kind, payload)` is e.g. `TelemetryPublisher.publish`; both sinks are optional.
    """

    def __init__(
        self,
        target: MocapTarget,
        recorder: MocapSink | None = None,
        publish: Callable[[str, bytes], object] | None = None,
    ) -> None:
        self.target = target
        self.recorder = recorder
        self.publish = publish
        self.frames = 0
        self._bound_data_port: int | None = None  # once started (kept after the stop)
        self.frames_with_markers = 0  # frames holding a measured (not occluded) labeled marker
        self.last_frame_ns: int | None = None  # receive time (monotonic ns) of the newest frame
        self.last_frame_number: int | None = None
        self._echoes: list[dict[str, int]] = []
        self._lock = threading.Lock()
        self.client = NatNetClient(
            target.server,
            command_port=target.command_port,
            data_port=target.data_port,
            multicast_group=target.multicast_group,
            local_ip=target.local_ip,
            on_frame=self._on_frame,
            on_echo=self._on_echo,
            on_datagram=self._on_datagram if recorder is not None else None,
            on_model_definitions=self._on_models if recorder is not None else None,
        )

    def start(
        self, server_info_timeout_s: float = 3.0, clock_timeout_s: float = 1.0
    ) -> MocapIngest:
        """Start receiving; wait for the server's info (raises MocapError if none comes).

        The server info (NatNet version: what `/mocap/raw` needs to be parsed again) goes into the
        recording at once, and the model definitions when they come, so that a recording cut
        off by SIGKILL or power loss keeps them. Then waits up to `clock_timeout_s` for the first
        echo clock fit and for the frames to confirm (or correct) the server's clock frequency,
        so that frame times use one method from the start of the trial (frames are recorded
        meanwhile all the same).
        """
        try:
            self.client.start()
        except SocketOpenError as err:
            raise self._socket_problem(err) from err.__cause__
        self._bound_data_port = int(self.client.data_address[1])
        try:
            info = self.client.wait_for_server_info(server_info_timeout_s)
        except BaseException:
            self.client.stop()
            raise
        problem = self.transmission_problem()
        if problem is not None:  # no frame could ever come: stop before anything is recorded
            self.client.stop()
            raise MocapError(*problem)
        if self.recorder is not None:
            self.recorder.add_metadata("natnet_server", info.to_message())
        deadline = time.monotonic() + clock_timeout_s
        client = self.client
        while time.monotonic() < deadline and (
            client.clock.estimate is None or client.frequency_pending
        ):
            time.sleep(0.01)
        return self

    def _socket_problem(self, err: SocketOpenError) -> RobotCtlError:
        """The error to give when the client could not open its sockets: a data port already
        taken on this computer is the user's choice to mend (exit 2), naming their flag."""
        cause = err.__cause__
        flag = self.target.data_port_flag
        if isinstance(cause, OSError) and cause.errno == errno.EADDRINUSE:
            # Unicast needs nothing of Motive: it streams to the port our CONNECT comes from.
            multicast = self.target.multicast_group is not None and not self.target.simulated
            return UsageError(
                f"data port {self.target.data_port} is in use on this computer (another "
                "robotctl mocap record, robotctl run --mocap or NatNet client?)",
                f"stop the other client, or pass a free {flag}"
                + (" and set Motive's data port to it" if multicast else ""),
            )
        if self.target.local_ip is None:
            return MocapError(err.message, f"pick a free {flag}")
        return MocapError(
            err.message,
            f"pick a free {flag}, and check that --local-ip {self.target.local_ip} is an address "
            "of this computer",
        )

    def stop(self) -> None:
        """Stop the client and store server info, model definitions (the last ones: they replace
        those recorded when they came) and clock data (its echoes) as metadata."""
        self.client.stop()
        if self.recorder is None:
            return
        info = self.client.server_info
        if info is not None:
            self.recorder.add_metadata("natnet_server", info.to_message())
        history = self.client.server_info_history
        if len(history) > 1:  # the server changed version mid-recording: /mocap/raw needs both
            self.recorder.add_metadata(
                "natnet_server_history",
                {
                    "infos": [
                        {"taken_at_ns": taken_ns, **server.to_message()}
                        for taken_ns, server in history
                    ]
                },
            )
        models = self.client.model_definitions
        if models is not None:
            self.recorder.add_metadata("natnet_models", models.to_message())
        estimate = self.client.clock.estimate
        with self._lock:
            echoes = list(self._echoes)
        self.recorder.add_metadata(
            "natnet_clock",
            {
                "estimate": estimate.to_message() if estimate is not None else None,
                "echoes": echoes,
                "stats": self.stats_message(),
            },
        )

    def stats_message(self) -> dict[str, Any]:
        """Frames received, frame-number gaps and rejected packets by reason."""
        stats = self.client.stats
        verdict = self.client.frequency_verdict
        return {
            "frames": self.frames,
            "frames_with_markers": self.frames_with_markers,
            "frame_datagrams": stats.frame_datagrams,
            "frames_without_version": stats.frames_without_version,
            "frame_gaps": stats.frame_gaps,
            "out_of_order": stats.out_of_order,
            "resyncs": stats.resyncs,
            "server_info_changes": stats.server_info_changes,
            "rejected": dict(stats.rejected),
            "clock_frequency": verdict.to_message() if verdict is not None else None,
        }

    @property
    def data_port(self) -> int:
        """The local port frames arrive on: the bound one once started, also after the stop
        (`target.data_port` 0 asks for a free one), else the target's."""
        if self._bound_data_port is not None:
            return self._bound_data_port
        return self.target.data_port

    def transmission_problem(self) -> tuple[str, str] | None:
        """(message, fix) when the server info says the server streams multicast and this
        client listens unicast, or the other way round, or to another multicast group than
        the client joined: Motive sends frames one way only (its Transmission Type, multicast
        by default) and to one group, so none would ever come. None when they agree, or when
        the server info does not say (NatNet 2.x)."""
        info = self.client.server_info
        if info is None or info.multicast is None:
            return None
        target = self.target
        where = f"{target.server}:{target.command_port}"
        if info.multicast and target.multicast_group is None:
            group = info.multicast_group or "its multicast group"
            fix = "set Motive's Transmission Type to Unicast (Edit > Settings > Streaming)"
            if target.multicast_flag is not None:
                fix += (
                    f", or pass {target.multicast_flag} {group} --local-ip ADDRESS (this "
                    "computer's address on the network to Motive)"
                )
            return (
                f"the NatNet server {where} streams multicast (to {group}:{info.data_port}, its "
                "server info says), but this client receives unicast: no frame would come",
                fix,
            )
        if (
            info.multicast
            and target.multicast_group is not None
            and info.multicast_group is not None
            and is_multicast_group(info.multicast_group)
            and info.multicast_group != target.multicast_group
        ):
            return (
                f"the NatNet server {where} streams to multicast group {info.multicast_group} "
                f"(its server info says), but this client joined {target.multicast_group}: no "
                "frame would come",
                f"pass {target.multicast_flag or '--multicast'} {info.multicast_group} (Motive's "
                "group is set in Edit > Settings > Streaming)",
            )
        if not info.multicast and target.multicast_group is not None:
            return (
                f"the NatNet server {where} streams unicast (its server info says), but this "
                f"client listens to multicast group {target.multicast_group}: no frame would come",
                f"drop {target.multicast_flag or '--multicast'} and --local-ip (unicast needs "
                "nothing set in Motive), or set Motive's Transmission Type to Multicast",
            )
        return None

    @property
    def simulated_server(self) -> bool:
        """True when the stream is the simulated OptiTrack, not Motive: this run's own world
        (`target.simulated`), or a server whose info names it (`SIMULATED_APP_NAME`: `robotctl
        sim mocap`, `python -m sim_backend.natnet_server`)."""
        info = self.client.server_info
        return self.target.simulated or (info is not None and info.app_name == SIMULATED_APP_NAME)

    def no_frames_problem(self, waited_s: float) -> tuple[str, str] | None:
        """(message, fix) saying why no frame was taken in `waited_s` s, or None if some were.

        Tells apart: frames came but none decoded or passed the checks (the rejection reasons),
        and no frame came at all (in multicast naming the data port the server reports, when it
        is another than ours); what to check is Motive's, or the simulated OptiTrack's.
        """
        if self.frames:
            return None
        stats = self.client.stats
        target = self.target
        info = self.client.server_info
        where = f"{target.server}:{target.command_port}"
        if stats.frame_datagrams:
            version = self.client.natnet_version
            reasons = ", ".join(f"{k} {v}" for k, v in sorted(stats.rejected.items()))
            fix = (
                f"the simulated OptiTrack ({SIMULATED_APP_NAME!r}) should never do this: report "
                "it as a robotctl bug (its datagrams are kept in /mocap/raw), and check that "
                "nothing else sends to the data port"
                if self.simulated_server
                else "the server streams another NatNet layout than its server info claims: set "
                "Motive's bitstream version (Edit > Settings > Streaming) to the one it reports, "
                "and check that nothing else sends to the data port"
            )
            return (
                f"{stats.frame_datagrams} frame datagrams from {where} arrived in "
                f"{waited_s:.1f} s but none was usable as NatNet {version} "
                f"(rejected datagrams: {reasons or 'none'})",
                fix,
            )
        reported = info.data_port if info is not None else None
        # Unicast frames go to the port our CONNECT came from: only a multicast group's port
        # has to match the server's.
        if target.multicast_group and reported and reported != target.data_port:
            return (
                f"no frames arrived on data port {target.data_port} in {waited_s:.1f} s; "
                f"the server {where} reports data port {reported}",
                f"pass {target.data_port_flag} {reported} (or set Motive's data port to "
                f"{target.data_port})",
            )
        port = self.data_port
        message = f"no frames arrived on data port {port} from {where} in {waited_s:.1f} s"
        if target.simulated:
            return (
                message,
                "the simulated OptiTrack runs in this run's world process, which sent none: it "
                "died or gets no CPU; rerun on a quieter machine",
            )
        if self.simulated_server:
            return (
                f"{message} (the server is the simulated OptiTrack, {SIMULATED_APP_NAME!r}, not "
                "Motive)",
                "check that its `robotctl sim mocap` (or `python -m sim_backend.natnet_server`) "
                "still runs (--duration and Ctrl-C end it) and serves this computer: it answers "
                "and streams only to its --client, 127.0.0.1 by default",
            )
        return (
            message,
            "check that Motive is in Live mode and streams frame data (Edit > Settings > "
            "Streaming: Broadcast Frame Data), "
            + ("to the multicast group" if target.multicast_group else "unicast")
            + f", and that a firewall lets UDP port {self.data_port} in",
        )

    def __enter__(self) -> MocapIngest:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def _on_echo(self, sample: EchoSample) -> None:
        with self._lock:
            self._echoes.append(sample.to_message())

    def _on_models(self, models: ModelDefinitions) -> None:
        assert self.recorder is not None
        self.recorder.add_metadata("natnet_models", models.to_message())

    def _on_datagram(self, raw: bytes, receive_ns: int, source: tuple[str, int]) -> None:
        assert self.recorder is not None
        self.recorder.log_raw_mocap(raw, receive_ns, source)

    def _on_frame(
        self, frame: FrameOfData, raw: bytes, receive_ns: int, source: tuple[str, int]
    ) -> None:
        t_ns, method = self.client.clock.mid_exposure_ns(frame, receive_ns)
        message = frame.to_message()
        message["time_method"] = method
        message["receive_ns"] = receive_ns
        payload = messages.encode("mocap", message, t_ns)
        self.frames += 1
        if any(not marker.occluded for marker in frame.labeled_markers):
            self.frames_with_markers += 1
        self.last_frame_ns, self.last_frame_number = receive_ns, frame.frame_number
        if self.recorder is not None:
            self.recorder.log_mocap(payload, message, t_ns)
        if self.publish is not None:
            self.publish("mocap", payload)
