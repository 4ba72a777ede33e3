"""`robotctl mocap record` against the simulated NatNet server on 127.0.0.1 (unicast only)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

from mcap.reader import make_reader

from robot_ctl.errors import ExitCode
from sim_backend.natnet_server import SimNatNetServer


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
