"""What the ingest tells the user when its server is the simulated OptiTrack (`robotctl sim
mocap`: its server info names it "robotctl-sim"; Motive's says "Motive"): what to check is
that simulator, not Motive or cameras (real UDP on 127.0.0.1)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from ports import free_udp_port
from waiting import wait_for

from robot_ctl.mocap.ingest import MocapIngest, MocapTarget
from robot_ctl.mocap.packets import SIMULATED_APP_NAME
from robot_ctl.mocap.watch import StreamWatch
from sim_backend.natnet_server import LineMarkerSource, SimNatNetServer


class SilentServer(SimNatNetServer):
    """Answers every command, never streams (a server whose stream does not reach us)."""

    def _start_stream(self) -> None:
        pass


def connected(server: SimNatNetServer) -> MocapIngest:
    """A started ingest of `server` (as `robotctl mocap record` has: not this run's world)."""
    ingest = MocapIngest(MocapTarget("127.0.0.1", server.command_port, free_udp_port()))
    return ingest.start(server_info_timeout_s=2.0, clock_timeout_s=0.1)


def test_the_simulator_is_the_one_whose_server_info_says_so() -> None:
    assert SimNatNetServer().app_name == SIMULATED_APP_NAME


@pytest.mark.parametrize("app_name", [SIMULATED_APP_NAME, "Motive"])
def test_no_frames_from_a_simulated_server_says_to_check_the_simulator(app_name) -> None:
    """Before: 'check that Motive is in Live mode and streams frame data' for `sim mocap` too."""
    with SilentServer(command_port=0, data_port=free_udp_port(), app_name=app_name) as server:
        ingest = connected(server)
        try:
            problem = ingest.no_frames_problem(0.5)
        finally:
            ingest.stop()
    assert problem is not None
    message, fix = problem
    if app_name == "Motive":
        assert "Motive is in Live mode" in fix and "simulated" not in message + fix
        return
    assert "simulated OptiTrack" in message and "not Motive" in message, message
    assert "robotctl sim mocap" in fix and "Motive" not in fix, fix


def test_no_frames_after_the_stop_names_the_port_the_ingest_bound() -> None:
    """`run --sim` lets the ingest bind a free data port (0) and asks for the no-frames message
    after the ingest stopped: it named 'data port 0' (review23a 3)."""
    with SilentServer(command_port=0, data_port=free_udp_port()) as server:
        ingest = MocapIngest(MocapTarget("127.0.0.1", server.command_port, 0))
        ingest.start(server_info_timeout_s=2.0, clock_timeout_s=0.1)
        bound = ingest.data_port
        ingest.stop()
    assert bound != 0 and ingest.data_port == bound
    problem = ingest.no_frames_problem(0.5)
    assert problem is not None and f"data port {bound} " in problem[0], problem


class Switchable:
    """Module markers that vanish (occluded: NaN) once `lost` is set."""

    def __init__(self) -> None:
        self.line = LineMarkerSource(4)
        self.lost = threading.Event()

    def __call__(self, t_s: float) -> np.ndarray:
        positions = self.line(t_s)
        return np.full_like(positions, np.nan) if self.lost.is_set() else positions


def test_the_stream_watch_says_what_to_check_of_a_simulated_server() -> None:
    """Frames without markers, then none at all, from `sim mocap`: before, the fixes named the
    cameras and Motive."""
    said: list[str] = []
    markers = Switchable()
    server = SimNatNetServer(markers, fps=120, command_port=0, data_port=free_udp_port()).start()
    try:
        ingest = connected(server)
        try:
            watch = StreamWatch(ingest, said.append, silence_s=0.3)

            def poll_until(text: str, timeout_s: float) -> bool:
                def told() -> bool:
                    watch.poll()
                    return any(text in s for s in said)

                return wait_for(told, timeout_s)

            assert wait_for(lambda: ingest.frames_with_markers > 30, 2.0)
            markers.lost.set()
            assert poll_until("hold no measured marker", 3.0), said
            server.stop()
            assert poll_until("no mocap frames from", 2.0), said
        finally:
            ingest.stop()
    finally:
        server.stop()
    markerless = next(s for s in said if "hold no measured marker" in s)
    silence = next(s for s in said if "no mocap frames from" in s)
    for text in (markerless, silence):
        assert "the server is the simulated OptiTrack, not Motive" in text, text
        assert "robotctl sim mocap" in text, text
    assert "cameras" not in markerless and "Motive is still running" not in silence
