"""Audit of the mocap command-line flags: each bad value is refused with exit 2, naming the
flag and the fix, no traceback, and nothing sent (only 127.0.0.1 is ever used here)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys

import pytest
from ports import free_udp_port

from robot_ctl.errors import ExitCode
from sim_backend import natnet_server
from sim_backend.natnet_server import SimNatNetServer


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "robot_ctl.cli", *args],
        capture_output=True,
        text=True,
        timeout=30,
    )


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--server", "0"], "0.0.0.0"),  # before: commands to 0.0.0.0, replies dropped, exit 9
        (["--server", "239.255.42.99"], "multicast"),  # before: CONNECTs to a LAN multicast group
        (["--server", "255.255.255.255"], "broadcast"),
        (["--server", "::1"], "--server"),
        (["--server", "127.0.0.1", "--data-port", "0"], "--data-port 0"),  # before: random port
        (["--server", "127.0.0.1", "--command-port", "70000"], "--command-port 70000"),
        (["--server", "127.0.0.1", "--data-port", "-1"], "--data-port -1"),
        # As `run --mocap HOST:PORT` takes it; before: exit 9 "Name or service not known".
        (["--server", "127.0.0.1:1510"], "fix: pass --server 127.0.0.1 --command-port 1510"),
        (["--server", "http://motive.lab"], "fix: pass --server motive.lab"),
    ],
)
def test_mocap_record_refuses_bad_flags_by_name(tmp_path, flags, named) -> None:
    out = tmp_path / "x.mcap"
    proc = run("mocap", "record", *flags, "--out", str(out), "--duration", "1")
    assert proc.returncode == ExitCode.USAGE, proc.stderr
    assert named in proc.stderr and "fix:" in proc.stderr and "--server" in proc.stderr + flags[0]
    assert "Traceback" not in proc.stderr and not out.exists()


def test_mocap_record_on_a_data_port_in_use_names_the_flag(tmp_path) -> None:
    out = tmp_path / "busy.mcap"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        proc = run(
            "mocap", "record", "--server", "127.0.0.1", "--data-port", str(port),
            "--out", str(out), "--duration", "1",
        )  # fmt: skip
    assert proc.returncode == ExitCode.USAGE, proc.stderr
    assert f"data port {port} is in use" in proc.stderr and "pass a free --data-port" in proc.stderr
    assert "Traceback" not in proc.stderr and not out.exists()


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--fps", "0"], "--fps"),  # before: ValueError traceback, exit 1
        (["--fps", "-1"], "--fps"),
        (["--fps", "100000"], "--fps"),
        (["--fps", "nan"], "--fps"),
        (["--command-port", "70000"], "--command-port"),  # before: OverflowError traceback
        (["--data-port", "0"], "--data-port"),  # before: every send failed, exit 0
        (["--data-port", "70000"], "--data-port"),  # before: stream thread died, exit 0
        (["--client", "not-an-address"], "--client"),  # before: every send failed, exit 0
        (["--client", "239.255.42.99"], "--client"),  # before: streamed to a multicast group
        (["--client", "0.0.0.0"], "--client"),
        (["--modules", "0"], "--modules"),
        (["--modules", "1000"], "--modules"),  # before: frames too big, nothing sent, exit 0
        (["--duration", "-1"], "--duration"),  # before: ran for ever
        (["--clock-skew", "nan"], "--clock-skew"),  # before: stream thread died, exit 0
        (["--clock-offset", "-5"], "--clock-offset"),
        (["--natnet", "2.5"], "2.5"),
    ],
)
def test_standalone_sim_server_refuses_bad_flags_by_name(capsys, flags, named) -> None:
    argv = ["--command-port", "0", "--duration", "0.01", *flags]
    assert natnet_server.main(argv) == 2
    captured = capsys.readouterr()
    assert named in captured.err and "error:" in captured.err
    assert "NatNet" not in captured.out  # it never started


def test_sim_mocap_refuses_a_broadcast_client() -> None:
    """Before: `robotctl sim mocap --client 255.255.255.255` started and would have streamed
    to the broadcast address once a client connected."""
    proc = run(
        "sim", "mocap", "--command-port", "0", "--client", "255.255.255.255", "--duration", "1"
    )
    assert proc.returncode == ExitCode.USAGE, proc.stderr
    assert "--client 255.255.255.255: the simulated OptiTrack sends unicast only" in proc.stderr
    assert "fix:" in proc.stderr
    assert "Traceback" not in proc.stderr and "NatNet" not in proc.stdout


@pytest.mark.parametrize("host", ["255.255.255.255", "239.255.42.99", "0.0.0.0", "nohost"])
def test_sim_server_streams_unicast_only(host) -> None:
    with pytest.raises(ValueError, match="client host"):
        SimNatNetServer(client_host=host)
    server = SimNatNetServer()
    with pytest.raises(ValueError, match="cannot stream"):
        server.add_client(host, 1511)


def test_local_ip_without_multicast_is_refused_not_ignored(tmp_path, capsys) -> None:
    from robot_ctl.cli import main

    out = tmp_path / "m.mcap"
    code = main(["mocap", "record", "--server", "127.0.0.1", "--local-ip", "127.0.0.1",
                 "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "--local-ip without --multicast" in err and "fix:" in err, err
    assert not out.exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_the_simulated_motive_stops_with_its_summary_on_a_signal_also_in_the_background(
    sig: signal.Signals,
) -> None:
    """audit20_newcomer 9: started as a script's background job (`... &`, SIGINT ignored) it
    ignored `kill -INT`, and SIGTERM killed it without its summary."""
    command_port, data_port = free_udp_port(), free_udp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_backend.natnet_server", "--command-port", str(command_port),
         "--data-port", str(data_port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        assert "NatNet 4.1 server on" in proc.stdout.readline()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "frames_sent" in json.loads(out.strip().splitlines()[-1]), out


def test_the_simulated_motive_in_process_gives_back_the_signal_handlers_it_had() -> None:
    """review20 1: main() left its KeyboardInterrupt handlers on SIGTERM and SIGHUP behind."""
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGHUP)}
    argv = ["--command-port", str(free_udp_port()), "--data-port", str(free_udp_port()),
            "--duration", "0.1"]  # fmt: skip
    assert natnet_server.main(argv) == 0
    assert {sig: signal.getsignal(sig) for sig in before} == before
