"""`robotctl mocap record` against the simulated NatNet server on 127.0.0.1 (unicast only)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader
from natnet_fixtures import NATNET_FIXTURES
from ports import free_udp_port

from robot_ctl.errors import ExitCode
from robot_ctl.mocap.ingest import MocapIngest, MocapTarget
from robot_ctl.mocap.packets import NatNetVersion, ServerInfo
from robot_ctl.record.writer import decode_raw_mocap
from sim_backend.natnet_server import SimNatNetServer, encode_server_info

FIXTURES = NATNET_FIXTURES


def robotctl(*args: str) -> list[str]:
    return [sys.executable, "-m", "robot_ctl.cli", *args]


def read_topics(path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages():
            out.setdefault(channel.topic, []).append(json.loads(message.data))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    out["_meta"] = [meta]
    return out


def test_records_every_frame_and_finishes_the_file_on_sigterm(tmp_path) -> None:
    data_port = free_udp_port()
    out = tmp_path / "mocap.mcap"
    with SimNatNetServer(fps=360, command_port=0, data_port=data_port) as server:
        proc = subprocess.Popen(
            robotctl(
                "mocap", "record", "--server", "127.0.0.1",
                "--command-port", str(server.command_port), "--data-port", str(data_port),
                "--out", str(out),
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        try:
            assert proc.stdout.readline().startswith("recording"), proc.stderr.read()
            time.sleep(2.0)
            proc.send_signal(signal.SIGTERM)
            stdout, stderr = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == ExitCode.OK, stderr
    topics = read_topics(out)
    frames = sorted(m["frame_number"] for m in topics["/mocap"])  # log time order may swap two
    assert len(frames) > 500, f"only {len(frames)} frames in 2 s at 360 FPS"
    assert frames == list(range(frames[0], frames[0] + len(frames))), "frames lost"
    assert len(topics["/mocap/raw"]) == len(frames)
    assert all(m["labeled_markers"] and len(m["labeled_markers"][0]["pos"]) == 3
               for m in topics["/mocap"])  # fmt: skip
    meta = topics["_meta"][0]
    assert "natnet_server" in meta and "natnet_clock" in meta
    assert json.loads(meta["natnet_clock"]["echoes"]), "echo round trips were not recorded"
    assert f"recorded {len(frames)} frames" in stdout


def test_no_server_is_a_clear_error_and_leaves_no_file(tmp_path) -> None:
    out = tmp_path / "none.mcap"
    proc = subprocess.run(
        robotctl(
            "mocap", "record", "--server", "127.0.0.1", "--command-port", str(free_udp_port()),
            "--data-port", str(free_udp_port()), "--out", str(out), "--duration", "1",
        ),
        capture_output=True,
        text=True,
        timeout=30,
    )  # fmt: skip
    assert proc.returncode == ExitCode.MOCAP, proc.stderr
    assert "fix:" in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_waiting_for_a_silent_server_stops_at_once(tmp_path, sig) -> None:
    """audit18_mocap 2: Ctrl-C while waiting for the server's info was ignored, and 2.4 s later
    the command exited 9 (no NAT_SERVERINFO). It stops now: exit 130, no file."""
    out = tmp_path / "silent.mcap"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # reads, never answers
        silent.bind(("127.0.0.1", 0))
        proc = subprocess.Popen(
            robotctl(
                "mocap", "record", "--server", "127.0.0.1",
                "--command-port", str(silent.getsockname()[1]),
                "--data-port", str(free_udp_port()), "--out", str(out),
            ),
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        try:
            silent.settimeout(20)
            silent.recv(4096)  # its CONNECT: it is waiting for the answer now
            time.sleep(0.3)
            proc.send_signal(sig)
            began = time.monotonic()
            _, stderr = proc.communicate(timeout=20)
            took = time.monotonic() - began
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == ExitCode.INTERRUPTED, stderr
    assert f"interrupted ({sig.name})" in stderr and "NAT_SERVERINFO" not in stderr, stderr
    assert took < 1.5, f"took {took:.1f} s to stop"
    assert not out.exists()


def test_existing_output_is_refused(tmp_path) -> None:
    out = tmp_path / "taken.mcap"
    out.write_bytes(b"precious")
    proc = subprocess.run(
        robotctl("mocap", "record", "--server", "127.0.0.1", "--out", str(out)),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == ExitCode.USAGE and "never overwritten" in proc.stderr
    assert out.read_bytes() == b"precious"


class ClaimingServer(SimNatNetServer):
    """The simulated Motive whose server info reports `claim` as its NatNet version."""

    def __init__(self, claim: tuple[int, int, int, int], **options) -> None:
        super().__init__(**options)
        self.claim = claim

    def server_info_packet(self) -> bytes:
        return encode_server_info(
            self.app_name, (3, 1, 0, 0), self.claim, self.clock.frequency_hz, self.data_port
        )


def record(server: SimNatNetServer, out, data_port: int, seconds: float = 1.0):
    return subprocess.run(
        robotctl(
            "mocap", "record", "--server", "127.0.0.1", "--command-port", str(server.command_port),
            "--data-port", str(data_port), "--out", str(out), "--duration", str(seconds),
        ),
        capture_output=True,
        text=True,
        timeout=30,
    )  # fmt: skip


def test_duration_counts_from_the_connect_not_from_after_the_frequency_check(tmp_path) -> None:
    """`--duration 3` recorded 3.26 s: the frames held while the clock frequency was checked
    came on top."""
    data_port = free_udp_port()
    out = tmp_path / "d.mcap"
    with SimNatNetServer(fps=120, command_port=0, data_port=data_port) as server:
        proc = record(server, out, data_port, seconds=1.0)
    assert proc.returncode == ExitCode.OK, proc.stderr
    frames = len(read_topics(out)["/mocap"])
    assert 90 <= frames <= 126, frames  # 1 s at 120 FPS, less what the connect took


def test_missing_directories_of_out_are_made_as_by_run_record(tmp_path) -> None:
    """`run --record trials/` makes trials/; `mocap record --out trials/m.mcap` refused it
    ('create it first'), though the README's next step analyses trials/*.mcap."""
    data_port = free_udp_port()
    out = tmp_path / "new" / "session" / "mocap.mcap"
    with SimNatNetServer(fps=120, command_port=0, data_port=data_port) as server:
        proc = record(server, out, data_port, seconds=0.5)
    assert proc.returncode == ExitCode.OK, proc.stderr
    assert read_topics(out)["/mocap"]
    (tmp_path / "plain").write_text("a file")
    proc = subprocess.run(
        robotctl(
            "mocap", "record", "--server", "127.0.0.1", "--out", str(tmp_path / "plain" / "m.mcap")
        ),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == ExitCode.USAGE and "is not a directory" in proc.stderr, proc.stderr


@pytest.mark.parametrize("claim", [(9, 9, 0, 0), (1, 0, 0, 0)])
def test_an_unsupported_natnet_version_is_refused_at_connect(tmp_path, claim) -> None:
    out = tmp_path / "v.mcap"
    data_port = free_udp_port()
    with ClaimingServer(claim, command_port=0, data_port=data_port) as server:
        proc = record(server, out, data_port)
    assert proc.returncode == ExitCode.MOCAP, proc.stderr
    assert f"speaks NatNet {claim[0]}.{claim[1]}.0.0" in proc.stderr
    assert "fix:" in proc.stderr and "Bitstream" in proc.stderr
    assert not out.exists()


def test_frames_in_another_layout_than_claimed_fail_and_say_why(tmp_path) -> None:
    out = tmp_path / "lie.mcap"
    data_port = free_udp_port()
    with ClaimingServer(
        (3, 0, 0, 0), natnet_version="4.1", command_port=0, data_port=data_port
    ) as server:
        proc = record(server, out, data_port)
    assert proc.returncode == ExitCode.MOCAP, proc.stderr
    assert "recorded 0 frames" in proc.stdout
    assert "but none was usable as NatNet 3.0" in proc.stderr
    assert "malformed" in proc.stderr and "fix:" in proc.stderr
    # Nothing the server sent is lost: every datagram is in /mocap/raw, byte for byte.
    assert "kept the" in proc.stderr and str(out) in proc.stderr
    topics = read_topics(out)
    assert "/mocap" not in topics and len(topics["/mocap/raw"]) > 200
    datagram, _, source = decode_raw_mocap(
        json.dumps(topics["/mocap/raw"][0], separators=(",", ":")).encode()
    )
    assert int.from_bytes(datagram[:2], "little") == 7 and source[0] == "127.0.0.1"


def test_a_data_port_other_than_the_one_the_server_reports_still_records(tmp_path) -> None:
    """Unicast: the server streams to the address the recorder's CONNECT came from, whatever
    data port its server info reports (Motive reports its own). Before: the CONNECT went from
    another socket than the one listening on --data-port, nothing arrived, and the fix said to
    listen on the reported port (taken on this computer by another recorder, if one runs)."""
    out = tmp_path / "port.mcap"
    reported, listens_on = free_udp_port(), free_udp_port()
    with SimNatNetServer(command_port=0, data_port=reported) as server:
        proc = record(server, out, listens_on)
    assert proc.returncode == ExitCode.OK, proc.stderr
    summary = proc.stdout.strip().splitlines()[-1]
    assert summary.startswith("recorded ") and ": frame gaps 0," in summary, summary
    assert int(summary.split()[1]) > 200, summary
    assert "no frames arrived" not in proc.stderr
    assert "warning: listening on data port" not in proc.stderr, proc.stderr  # unicast: moot


def test_a_stray_server_info_during_a_recording_changes_nothing(tmp_path) -> None:
    """The audit's repro: a real NatNet 3.0 server info sent once to the data port mid-run."""
    out = tmp_path / "stray.mcap"
    data_port = free_udp_port()
    stray = (FIXTURES / "python_natnet__serverinfo_packet_v3.bin").read_bytes()
    with SimNatNetServer(fps=360, command_port=0, data_port=data_port) as server:
        proc = subprocess.Popen(
            robotctl(
                "mocap", "record", "--server", "127.0.0.1",
                "--command-port", str(server.command_port), "--data-port", str(data_port),
                "--out", str(out), "--duration", "2",
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        try:
            assert proc.stdout.readline().startswith("recording"), proc.stderr.read()
            time.sleep(0.5)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
                sender.sendto(stray, ("127.0.0.1", data_port))
                sender.sendto(os.urandom(279), ("127.0.0.1", data_port))
            stdout, stderr = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == ExitCode.OK, stderr
    assert "rejected packets 2 (foreign_sender 2)" in stdout
    topics = read_topics(out)
    frames = sorted(m["frame_number"] for m in topics["/mocap"])
    assert len(frames) > 500 and frames == list(range(frames[0], frames[0] + len(frames)))
    server_meta = topics["_meta"][0]["natnet_server"]
    assert server_meta["natnet_version"] == "4.1.0.0"
    assert server_meta["high_res_clock_frequency"] == "10000000"


def test_a_motive_streaming_multicast_is_refused_at_once_with_both_fixes(tmp_path) -> None:
    """Motive's default Transmission Type is multicast; a unicast recorder then gets nothing.
    Its server info says so: refuse at once (exit 9, no file), not 'no frames arrived' later."""
    out = tmp_path / "multicast.mcap"
    with SimNatNetServer(command_port=0, data_port=free_udp_port(), claims_multicast=True) as s:
        proc = record(s, out, free_udp_port(), seconds=5.0)
    assert proc.returncode == ExitCode.MOCAP, proc.stderr
    assert "streams multicast (to 239.255.42.99:" in proc.stderr, proc.stderr
    assert "set Motive's Transmission Type to Unicast" in proc.stderr, proc.stderr
    assert "or pass --multicast 239.255.42.99 --local-ip ADDRESS" in proc.stderr, proc.stderr
    assert not out.exists()


def test_run_against_a_multicast_motive_is_refused_before_the_robot_moves(tmp_path) -> None:
    """`run --mocap` receives unicast only: its fix is Motive's setting, and nothing moves."""
    with SimNatNetServer(command_port=0, data_port=free_udp_port(), claims_multicast=True) as s:
        proc = subprocess.run(
            robotctl(
                "run", "--sim", "--gait", "body30", "--hz", "50", "--cycles", "0.5",
                "--no-telemetry", "--record", str(tmp_path),
                "--mocap", f"127.0.0.1:{s.command_port}", "--mocap-data-port", str(free_udp_port()),
            ),
            capture_output=True,
            text=True,
            timeout=60,
        )  # fmt: skip
    assert proc.returncode == ExitCode.MOCAP, proc.stderr
    assert "streams multicast" in proc.stderr and "Transmission Type to Unicast" in proc.stderr
    assert "--multicast" not in proc.stderr, proc.stderr
    assert "torque" not in proc.stdout.lower(), proc.stdout
    assert list(tmp_path.glob("*.mcap")) == []


class SilentServer(SimNatNetServer):
    """The simulated Motive answering every command but never streaming."""

    def _start_stream(self) -> None:
        pass


def test_run_with_mocap_that_gets_no_frame_warns_at_once_and_at_the_end(tmp_path) -> None:
    """`robotctl run --mocap` that recorded no frame says why and what to check: here the
    simulated OptiTrack, which its server info names (once it said to check Motive); and it
    says so 2 s into the trial, while the user can still stop it (once only at the end)."""
    with SilentServer(command_port=0, data_port=free_udp_port()) as server:
        proc = subprocess.run(
            robotctl(
                "run", "--sim", "--gait", "body30", "--hz", "50", "--cycles", "1.5",
                "--no-telemetry",
                "--record", str(tmp_path), "--mocap", f"127.0.0.1:{server.command_port}",
                "--mocap-data-port", str(free_udp_port()),
            ),
            capture_output=True,
            text=True,
            timeout=90,
        )  # fmt: skip
    assert proc.returncode == ExitCode.OK, proc.stderr
    early = "robotctl run: warning: no frames arrived on data port"
    assert early in proc.stderr, proc.stderr
    assert proc.stderr.index(early) < proc.stderr.index("warning: no mocap frame was recorded")
    assert "the server is the simulated OptiTrack, 'robotctl-sim', not Motive" in proc.stderr
    assert "fix: check that its `robotctl sim mocap`" in proc.stderr, proc.stderr


def test_run_with_mocap_says_so_when_the_stream_stops_part_way(tmp_path) -> None:
    """Motive stopped (or its network went) mid-trial: once the trial ran on silently, with
    `info` reporting no gap, and only `analyze` failed later with a wrong fix."""
    data_port = free_udp_port()
    server = SimNatNetServer(command_port=0, data_port=data_port).start()
    try:
        proc = subprocess.Popen(
            robotctl(
                "run", "--sim", "--gait", "body30", "--hz", "50", "--freq", "1",
                "--duration", "5", "--no-telemetry", "--record", str(tmp_path),
                "--mocap", f"127.0.0.1:{server.command_port}", "--mocap-data-port", str(data_port),
            ),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob("*.mcap")) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)
    finally:
        server.stop()
    try:
        _out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == ExitCode.OK, err
    assert "warning: the mocap stream stopped" in err and "before the end of the trial" in err, err
    # ... and said it while the trial ran, not only at its end (the warning comes before the
    # summary's), and `info` shows it in the file.
    live = err.index("robotctl run: warning: no mocap frames from 127.0.0.1 for 2 s")
    assert live < err.index("warning: the mocap stream stopped"), err
    # The server's info names the simulated OptiTrack: the end's fix is about it, not Motive.
    assert "check that its `robotctl sim mocap` still ran" in err, err
    assert "check that Motive kept streaming" not in err, err
    (trial,) = tmp_path.glob("*.mcap")
    info = subprocess.run(
        robotctl("info", str(trial)), capture_output=True, text=True, timeout=60
    )  # fmt: skip
    assert info.returncode == ExitCode.OK, info.stderr
    assert "mocap silent at the end: no frame in the last" in info.stdout, info.stdout


def _multicast_ingest(joined: str) -> MocapIngest:
    """A client joined to `joined`, given the server info of a Motive streaming multicast to
    239.255.42.99 as if it had arrived (no socket is opened)."""
    target = MocapTarget(
        "127.0.0.1", command_port=1510, data_port=1511, multicast_group=joined,
        local_ip="127.0.0.1",
    )  # fmt: skip
    ingest = MocapIngest(target)
    ingest.client._server_info = ServerInfo(
        "Motive", NatNetVersion(2, 1), NatNetVersion(3, 0), high_res_clock_frequency=3312787,
        data_port=1511, multicast=True, multicast_group="239.255.42.99",
    )  # fmt: skip
    return ingest


def test_a_multicast_group_other_than_motives_is_refused_at_once_naming_its_group() -> None:
    """review25G: a lab that moved Motive's group (several Motive PCs on one network) got no
    frame and, 2 s later, advice about Live mode and firewalls, while the server info (NatNet
    3.0 on: IsMulticast, MulticastGroupAddress) had already named the group to join."""
    message, fix = _multicast_ingest("239.255.42.98").transmission_problem() or ("", "")
    assert "streams to multicast group 239.255.42.99" in message and "joined 239.255.42.98" in (
        message
    )
    assert fix.startswith("pass --multicast 239.255.42.99")
    assert _multicast_ingest("239.255.42.99").transmission_problem() is None
