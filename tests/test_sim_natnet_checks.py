"""The simulated OptiTrack: markers flagged as Motive flags measured
ones, discovery answered without streaming, the standalone server's --host, --client
and port checks, no made-up markers before the world has a state, and a silence of the
simulated stream not blamed on Motive."""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest
from natnet_fixtures import NATNET_FIXTURES
from ports import free_udp_port

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.mocap.decoder import decode_packet
from robot_ctl.mocap.packets import FrameOfData, NatNetVersion, ServerInfo
from sim_backend import natnet_server
from sim_backend.natnet_server import LineMarkerSource, SimNatNetServer

# /proc/net/fib_trie of the machine these tests were written on (lo 127.0.0.1/8, eth0
# 192.0.2.2/24): the kernel's routes, with the broadcast address of each network.
FIB_TRIE = """Main:
  +-- 0.0.0.0/0 3 0 5
     |-- 0.0.0.0
        /0 universe UNICAST
     +-- 127.0.0.0/8 2 0 2
        +-- 127.0.0.0/31 1 0 0
           |-- 127.0.0.0
              /8 host LOCAL
           |-- 127.0.0.1
              /32 host LOCAL
        |-- 127.255.255.255
           /32 link BROADCAST
     +-- 192.0.2.0/24 2 0 2
        +-- 192.0.2.0/30 2 0 2
           |-- 192.0.2.0
              /24 link UNICAST
           |-- 192.0.2.2
              /32 host LOCAL
        |-- 192.0.2.255
           /32 link BROADCAST
Local:
  +-- 0.0.0.0/0 3 0 5
     |-- 0.0.0.0
        /0 universe UNICAST
"""


def test_simulated_markers_carry_the_params_motive_gives_measured_markers() -> None:
    """Motive flags a rigid body's measured markers HasModel | PointCloudSolved (0x0A in the
    real NatNet 3.0 capture); the simulator flagged them ModelSolved, as filled in by the
    solver."""
    v3 = NatNetVersion(3, 0)
    real = decode_packet(
        (NATNET_FIXTURES / "python_natnet__mocapframe_packet_v3.bin").read_bytes(), v3
    )
    assert isinstance(real, FrameOfData)
    measured = {m.params for m in real.labeled_markers if m.model_id != 0}
    assert measured == {0x0A}
    server = SimNatNetServer(LineMarkerSource(4), natnet_version="3.0")
    frame = decode_packet(server.frame_packet(1, 0, 0), v3)
    assert isinstance(frame, FrameOfData) and len(frame.labeled_markers) == 4
    assert {m.params for m in frame.labeled_markers} == measured


def test_a_discovery_is_answered_with_server_info_and_starts_no_stream() -> None:
    """NAT_DISCOVERY asks who is there (the SDK broadcasts it, then CONNECTs to the server it
    picks): only a CONNECT starts the unicast stream, to the address the CONNECT came from."""
    data_port = free_udp_port()
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as command,
    ):
        sink.bind(("127.0.0.1", data_port))
        sink.settimeout(0.4)
        command.bind(("127.0.0.1", free_udp_port()))
        command.settimeout(2.0)
        with SimNatNetServer(command_port=free_udp_port(), data_port=data_port) as server:
            address = ("127.0.0.1", server.command_port)
            command.sendto(struct.pack("<HH", natnet_server.NAT_DISCOVERY, 0), address)
            assert isinstance(decode_packet(command.recv(65536)), ServerInfo)
            with pytest.raises(TimeoutError):
                sink.recv(65536)  # no frame in 0.4 s
            assert not server.streaming
            assert (server.stats.discoveries, server.stats.connects) == (1, 0)
            sink.settimeout(2.0)
            sink.sendto(struct.pack("<HH", natnet_server.NAT_CONNECT, 0), address)
            assert isinstance(decode_packet(sink.recv(65536)), ServerInfo)
            assert isinstance(decode_packet(sink.recv(65536), NatNetVersion(4, 1)), FrameOfData)


def test_the_kernels_broadcast_addresses_are_read_from_its_routes() -> None:
    from sim_backend.natnet_server import broadcast_addresses

    found = {str(a) for a in broadcast_addresses(FIB_TRIE)}
    assert found == {"127.255.255.255", "192.0.2.255", "255.255.255.255"}
    assert {str(a) for a in broadcast_addresses("")} == {"127.255.255.255", "255.255.255.255"}


def test_the_loopback_broadcast_address_is_no_unicast_client() -> None:
    """127.255.255.255 passed as unicast: frames sent there failed (EACCES) and were only
    counted as send errors."""
    problem = natnet_server.unicast_problem("127.255.255.255")
    assert problem is not None and "broadcast" in problem
    assert natnet_server.unicast_problem("127.0.0.1") is None


def _serve(capsys: pytest.CaptureFixture[str], *flags: str) -> tuple[int, str]:
    ports = ["--command-port", str(free_udp_port()), "--data-port", str(free_udp_port())]
    code = natnet_server.main(["--duration", "0.2", *ports, *flags])
    return code, capsys.readouterr().err


def test_the_standalone_server_listens_on_this_computer_only(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from sim_backend.natnet_server import listen_problem  # before anything could listen

    assert listen_problem("127.0.0.1") is None
    for host in ("0.0.0.0", "239.255.42.99", "127.255.255.255", "localhost"):
        assert listen_problem(host) is not None, host
    code, err = _serve(capsys, "--host", "0.0.0.0")
    assert code == 2 and "--host 0.0.0.0 takes commands on every interface" in err, err
    assert "pass --host 127.0.0.1" in err
    code, err = _serve(capsys, "--host", "198.51.100.7")  # TEST-NET-2: nobody's address
    assert code == 2 and "--host 198.51.100.7 is not an address of this computer" in err, err


def test_the_standalone_server_refuses_a_broadcast_client_and_one_port_for_both(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, err = _serve(capsys, "--client", "127.255.255.255")
    assert code == 2 and "--client 127.255.255.255 is the broadcast address" in err, err
    port = str(free_udp_port())
    code, err = _serve(capsys, "--command-port", port, "--data-port", port)
    assert code == 2 and f"--command-port and --data-port are both {port}" in err, err


def test_markers_before_the_world_has_a_state_are_unseen() -> None:
    """Before the first servo sample there is no pose: the markers are left out (NaN), not
    served at the origin (a made-up pose, measured as motion)."""
    from sim_backend.markers import MarkerConfig, MarkerSynth
    from sim_backend.world import SimWorld, WorldConfig

    robot = load_robot(default_robot_path())
    world = SimWorld(robot, WorldConfig(start_pose=(0.5, 0.2, 0.0)))
    synth = MarkerSynth(world.bodies_at, robot.n_modules, MarkerConfig())
    assert np.isnan(synth.positions(0.01)).all()
    from robot_ctl.control.jointmap import JointMap

    world.feed(0.02, np.zeros(JointMap(robot).size))
    world.flush()
    seen = synth.positions(0.02)
    assert np.isfinite(seen).all() and seen[0, 0] > 0.5  # the head, ahead of the centre


APP_NAME = {True: "robotctl-sim", False: "Motive"}  # this run's world, or Motive


@pytest.mark.parametrize("simulated", [True, False])
def test_a_silent_simulated_stream_is_not_blamed_on_motive(simulated: bool) -> None:
    from robot_ctl.mocap.ingest import MocapIngest, MocapTarget
    from robot_ctl.mocap.watch import StreamWatch

    data_port = free_udp_port()
    # Not this run's world: a server whose info says "Motive" (the simulator's says otherwise).
    server = SimNatNetServer(
        command_port=free_udp_port(), data_port=data_port, app_name=APP_NAME[simulated]
    ).start()
    target = MocapTarget("127.0.0.1", server.command_port, data_port, simulated=simulated)
    ingest = MocapIngest(target)
    try:
        ingest.start()
        deadline = time.monotonic() + 5.0
        while not ingest.frames and time.monotonic() < deadline:
            time.sleep(0.02)
        assert ingest.frames, "no frame came"
        server.stop()
        said: list[str] = []
        watch = StreamWatch(ingest, said.append, silence_s=0.2)
        deadline = time.monotonic() + 5.0
        while not said and time.monotonic() < deadline:
            watch.poll()
            time.sleep(0.05)
    finally:
        server.stop()
        ingest.stop()
    assert said and said[0].startswith("warning: no mocap frames from 127.0.0.1"), said
    if simulated:
        assert "Motive" not in said[0] and "this run's world process" in said[0]
    else:
        assert "check that Motive is still running" in said[0]


@pytest.mark.parametrize("simulated", [True, False])
def test_a_stream_that_loses_every_marker_is_told_at_once_and_when_they_return(
    simulated: bool,
) -> None:
    """Frames without any measured marker (a simulated world behind real time, or Motive losing
    the robot) were told only in the run's summary; now while they come, and when they end."""
    from robot_ctl.mocap.ingest import MocapIngest, MocapTarget
    from robot_ctl.mocap.watch import StreamWatch

    line = LineMarkerSource(n=4)

    def lost_between_1_and_3_s(t_s: float) -> np.ndarray:
        markers = line(t_s)
        return np.full_like(markers, np.nan) if 1.0 <= t_s < 3.0 else markers

    data_port = free_udp_port()
    server = SimNatNetServer(
        command_port=free_udp_port(),
        data_port=data_port,
        marker_source=lost_between_1_and_3_s,
        app_name=APP_NAME[simulated],
    ).start()
    target = MocapTarget("127.0.0.1", server.command_port, data_port, simulated=simulated)
    ingest = MocapIngest(target)
    said: list[str] = []
    try:
        ingest.start()
        watch = StreamWatch(ingest, said.append)
        deadline = time.monotonic() + 8.0
        while len(said) < 2 and time.monotonic() < deadline:
            watch.poll()
            time.sleep(0.1)
    finally:
        server.stop()
        ingest.stop()
    assert len(said) == 2, said
    warning, again = said
    assert warning.startswith("warning: ") and "hold no measured marker" in warning, warning
    if simulated:
        assert "the simulated world is behind real time" in warning and "Motive" not in warning
    else:
        assert "enabled in Motive" in warning
    assert again.startswith("mocap frames hold markers again, after "), again
    assert watch.summary()["markerless_spells"] == 1
    assert 0 < ingest.frames_with_markers < ingest.frames
