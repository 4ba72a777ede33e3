"""What a consumer on another process sees of `robotctl replay` over a router (review24c).

1. A replay whose router goes away mid-replay says so at once, and at the end how many
   messages went out while it was down (it said nothing: exit 0, a report counting every
   message replayed, while the monitors behind the router got only the part before the loss).
2. `robotctl monitor --json` ("one line per message") prints a replayed `/mocap/raw` (key
   `robotctl/<robot>/mocap/raw`, a leaf of two levels), as it prints `/markers`.
"""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from cmd_messages import one_servo_cmd

from robot_ctl import messages
from robot_ctl.record import TrialRecorder
from robot_ctl.telemetry.session import make_config, open_session, tcp_listener_at

ROBOTCTL = "import sys; from robot_ctl.cli import main; sys.exit(main(sys.argv[1:]))"
T0 = 7_000_000_000_000
PORTS = iter(range(17960, 17999))


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{next(PORTS)}"


def _spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", ROBOTCTL, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _record(path: Path, span_s: float, robot: str, raw: bool = False) -> int:
    """A trial of cmd at 200 Hz with start/stop events (and /mocap/raw, /markers at 100 Hz)."""
    n = 0
    with TrialRecorder(path, {"gait": "body60", "robot": robot}, {}) as rec:
        start = messages.encode("event", {"kind": "start", "reason": "trial start"}, T0)
        rec.log("event", start, T0)
        n += 1
        for tick in range(int(span_s * 200)):
            t = T0 + 1 + tick * 5_000_000
            rec.log("cmd", one_servo_cmd(tick, t, mode="gait"), t)
            n += 1
            if raw and tick % 2 == 0:
                rec.log("mocap/raw", b'{"schema":"robotctl.mocap_raw/1","size":0}', t)
                rec.log("markers", b'{"points":[]}', t)
        t_end = T0 + int(span_s * 1e9)
        stop = messages.encode("event", {"kind": "stop", "reason": "completed"}, t_end)
        rec.log("event", stop, t_end)
        n += 1
    return n


def _client(endpoint: str) -> zenoh.Config:
    config = make_config(connect=[endpoint], mode="client")
    config.insert_json5("connect/timeout_ms", "2000")
    return config


def _router(endpoint: str) -> subprocess.Popen[str]:
    router = _spawn("router", "--listen", endpoint)
    assert router.stdout is not None
    line = router.stdout.readline()
    assert line.startswith("robotctl router: listening on"), line
    return router


@pytest.mark.slow
def test_a_replay_whose_router_goes_away_says_so(tmp_path: Path) -> None:
    trial = tmp_path / "trial.mcap"
    total = _record(trial, span_s=3.0, robot="rv24c")
    endpoint = _endpoint()
    router = _router(endpoint)
    got: queue.SimpleQueue[str] = queue.SimpleQueue()
    try:
        with open_session(_client(endpoint)) as session:
            session.declare_subscriber("robotctl/**", lambda s: got.put(str(s.key_expr)))
            replay = _spawn("replay", str(trial), "--zenoh-connect", endpoint, "--json")
            deadline = time.monotonic() + 30
            while got.qsize() < 100 and time.monotonic() < deadline:  # 0.5 s into the trial
                time.sleep(0.01)
            router.send_signal(signal.SIGKILL)
            router.wait(5)
            out, err = replay.communicate(timeout=20)
    finally:
        if router.poll() is None:
            router.kill()
            router.wait()
    received = got.qsize()
    report = json.loads(out.strip().splitlines()[-1])
    # The consumer behind the router missed most of the trial ...
    assert report["messages"] == total and received < total / 2, (received, report)
    # ... and the replay says so, as `robotctl run` does: at once, and counted at the end.
    assert replay.returncode == 0, err
    assert f"lost the zenoh connection to {endpoint}" in err, err
    missed = report["unlinked_messages"]
    assert total - received - 200 <= missed <= total - received, (missed, received, report)
    assert f"warning: {missed} of {total} messages" in err, err
    assert report["unlinked_trial_s"] > 1.0, report


@pytest.mark.slow
def test_monitor_json_prints_a_replayed_mocap_raw(tmp_path: Path) -> None:
    trial = tmp_path / "raw.mcap"
    _record(trial, span_s=0.5, robot="rv24c2", raw=True)
    endpoint = _endpoint()
    lines: list[str] = []
    monitor = _spawn("monitor", "--zenoh-listen", endpoint, "--json", "--duration", "4")

    def read() -> None:
        assert monitor.stdout is not None
        lines.extend(monitor.stdout)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + 30
    while not tcp_listener_at(endpoint) and time.monotonic() < deadline:  # the monitor is up
        time.sleep(0.05)
    replay = subprocess.run(
        [
            sys.executable, "-c", ROBOTCTL, "replay", str(trial), "--zenoh-connect", endpoint,
            "--topics", "/cmd", "/mocap/raw", "/markers", "--json",
        ],
        capture_output=True, text=True, timeout=20,
    )  # fmt: skip
    assert replay.returncode == 0, replay.stderr
    monitor.wait(10)
    reader.join(5)
    keys = [json.loads(line)["key"] for line in lines if line.strip()]
    by_key = {key: keys.count(key) for key in set(keys)}
    assert by_key.get("robotctl/rv24c2/markers") == 50, by_key  # shown
    assert by_key.get("robotctl/rv24c2/mocap/raw") == 50, by_key  # it was dropped
