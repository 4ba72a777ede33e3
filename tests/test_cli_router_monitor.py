"""`robotctl router` and `robotctl monitor` as subprocesses against real loopback zenoh sessions."""

from __future__ import annotations

import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from robot_ctl import messages
from robot_ctl.errors import UsageError
from robot_ctl.telemetry.publisher import TelemetryPublisher
from robot_ctl.telemetry.session import make_config, open_session

ROBOTCTL = "import sys; from robot_ctl.cli import main; sys.exit(main(sys.argv[1:]))"
INFO = b'{"robot":"n8","gait":"body60","version":"0.1.0"}'


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Robotctl:
    """A `robotctl ...` subprocess whose stdout lines are read by a thread."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", ROBOTCTL, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def next_line(self, timeout_s: float = 10.0) -> str:
        try:
            return self.lines.get(timeout=timeout_s)
        except queue.Empty:
            self.stop()
            pytest.fail(f"no output within {timeout_s} s; stderr: {self.stderr()}")

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise

    def stderr(self) -> str:
        if self.proc.poll() is None:
            return "(still running)"
        assert self.proc.stderr is not None
        return self.proc.stderr.read()


def run_robotctl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", ROBOTCTL, *args], capture_output=True, text=True, timeout=30
    )


@pytest.fixture
def router_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def client_config(
    endpoint: str, user: str | None = None, password: str | None = None
) -> zenoh.Config:
    config = make_config(connect=[endpoint], mode="client")
    config.insert_json5("connect/timeout_ms", "1000")
    config.insert_json5("connect/exit_on_failure", "true")
    if user is not None:
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return config


def message_passes(publisher: zenoh.Session, subscriber: zenoh.Session) -> bool:
    got: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    subscriber.declare_subscriber("robotctl/lab/event", lambda s: got.put(s.payload.to_bytes()))
    payload = messages.encode("event", {"kind": "info", "reason": "through the router"})
    end = time.monotonic() + 5.0
    while time.monotonic() < end:  # the subscription needs a moment to reach the publisher
        publisher.put("robotctl/lab/event", payload)
        try:
            return got.get(timeout=0.1) == payload
        except queue.Empty:
            continue
    return False


@pytest.fixture
def router(router_endpoint: str) -> Iterator[Robotctl]:
    proc = Robotctl("router", "--listen", router_endpoint)
    assert proc.next_line().startswith(f"robotctl router: listening on {router_endpoint}")
    yield proc
    proc.stop()


def test_router_routes_between_clients(router: Robotctl, router_endpoint: str) -> None:
    with (
        open_session(client_config(router_endpoint)) as pub,
        open_session(client_config(router_endpoint)) as sub,
    ):
        assert message_passes(pub, sub)
    assert router.stop(signal.SIGINT) == 0
    assert router.next_line() == "robotctl router: stopped"


def test_router_auth_lets_only_known_users_through(tmp_path: Path, router_endpoint: str) -> None:
    users = tmp_path / "users.txt"
    users.write_text("# lab members\nalice:s3cret:x\nbob:hunter2\n")
    router = Robotctl("router", "--listen", router_endpoint, "--auth", str(users))
    try:
        banner = router.next_line()
        assert "user/password required (2 users" in banner
        with (
            open_session(client_config(router_endpoint, "alice", "s3cret:x")) as pub,
            open_session(client_config(router_endpoint, "bob", "hunter2")) as sub,
        ):
            assert message_passes(pub, sub)
        started = time.monotonic()
        for user, password in (("alice", "wrong"), (None, None)):
            config = client_config(router_endpoint, user, password)
            with (
                pytest.raises(UsageError, match="cannot open the zenoh session"),
                open_session(config),
            ):
                pass  # pragma: no cover
        assert time.monotonic() - started < 10.0
    finally:
        assert router.stop(signal.SIGTERM) == 0


def test_router_bad_flags_are_usage_and_config_errors(tmp_path: Path) -> None:
    proc = run_robotctl("router", "--listen", "tcp/127.0.0.1")
    assert proc.returncode == 2
    assert "--zenoh-listen 'tcp/127.0.0.1'" in proc.stderr and "HOST:PORT" in proc.stderr
    proc = run_robotctl("router", "--auth", str(tmp_path / "missing.txt"))
    assert proc.returncode == 3 and "--auth" in proc.stderr
    proc = run_robotctl("router", "--bogus")
    assert proc.returncode == 2


@pytest.fixture
def robot_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def test_monitor_json_prints_each_message_and_liveliness(robot_endpoint: str) -> None:
    with open_session(make_config(listen=[robot_endpoint])) as session:
        telemetry = TelemetryPublisher(session, "n8", INFO).start()
        other = TelemetryPublisher(session, "n4", INFO).start()
        monitor = Robotctl("monitor", "--robot", "n8", "--zenoh-connect", robot_endpoint, "--json")
        try:
            assert json.loads(monitor.next_line()) == {"key": "robotctl/n8/alive", "alive": True}
            sent = [
                ("cmd", messages.encode("cmd", {"tick": 7, "phase": 1.0, "cycle": 0.16})),
                ("loop", messages.encode("loop", {"ticks": 8, "hz": 200.0, "overruns": 0})),
                ("event", messages.encode("event", {"kind": "fault", "reason": "bus timeout"})),
            ]
            for kind, payload in sent:
                other.publish(kind, payload)  # another robot: filtered out by --robot n8
                telemetry.publish(kind, payload)
            lines = [monitor.next_line() for _ in sent]
            expected = [f'{{"key":"robotctl/n8/{k}","payload":{p.decode()}}}' for k, p in sent]
            assert sorted(lines) == sorted(expected)
            telemetry.close()
            assert json.loads(monitor.next_line()) == {"key": "robotctl/n8/alive", "alive": False}
        finally:
            telemetry.close()
            other.close()
            rc = monitor.stop(signal.SIGINT)
    assert rc == 0


def test_monitor_count_exits_by_itself(robot_endpoint: str) -> None:
    with (
        open_session(make_config(listen=[robot_endpoint])) as session,
        TelemetryPublisher(session, "n8", INFO) as telemetry,
    ):
        monitor = Robotctl("monitor", "--zenoh-connect", robot_endpoint, "--json", "--count", "2")
        assert json.loads(monitor.next_line())["alive"] is True
        for tick in range(2):
            telemetry.publish("cmd", messages.encode("cmd", {"tick": tick}))
        keys = [json.loads(monitor.next_line())["key"] for _ in range(2)]
        assert monitor.proc.wait(10) == 0
    assert keys == ["robotctl/n8/cmd", "robotctl/n8/cmd"]


def test_monitor_json_says_on_stderr_where_it_listens_and_when_nothing_comes() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nobody listens here
    proc = run_robotctl("monitor", "--zenoh-connect", endpoint, "--json", "--duration", "6.5")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "", "stdout carries only JSON lines"
    assert f"watching robotctl/*/** via {endpoint}" in proc.stderr, proc.stderr
    assert f"nothing from robotctl/*/** via {endpoint} in 5 s" in proc.stderr, proc.stderr


def test_monitor_bad_flags() -> None:
    proc = run_robotctl("monitor", "--robot", "a/b")
    assert proc.returncode == 2 and "--robot 'a/b'" in proc.stderr
    proc = run_robotctl("monitor", "--zenoh-connect", "localhost")
    assert proc.returncode == 2 and "--zenoh-connect" in proc.stderr
