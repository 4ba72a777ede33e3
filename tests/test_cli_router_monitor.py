"""`robotctl router` and `robotctl monitor` as subprocesses against real loopback zenoh sessions."""

from __future__ import annotations

import argparse
import json
import os
import pty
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
from ports import free_port
from waiting import wait_for

from robot_ctl import messages
from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.telemetry.publisher import TelemetryPublisher
from robot_ctl.telemetry.session import (
    add_zenoh_flags,
    config_from_args,
    make_config,
    open_session,
)

ROBOTCTL = "import sys; from robot_ctl.cli import main; sys.exit(main(sys.argv[1:]))"
INFO = b'{"robot":"n8","gait":"body60","version":"0.1.0"}'


class Robotctl:
    """A `robotctl ...` subprocess whose stdout lines are read by a thread."""

    def __init__(
        self, *args: str, sigint_ignored: bool = False, watch_stderr: bool = False
    ) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", ROBOTCTL, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            # As a script's background job (`robotctl router &`) is started: SIGINT ignored.
            preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
            if sigint_ignored
            else None,
        )
        self.lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        # With watch_stderr, stderr is read as it comes too, so a test can wait for a warning
        # (`says`) instead of sleeping past the time it is due.
        self._err_lines: list[str] | None = None
        if watch_stderr:
            self._err_lines = []
            self._err_reader = threading.Thread(target=self._read_stderr, daemon=True)
            self._err_reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def _read_stderr(self) -> None:
        assert self.proc.stderr is not None and self._err_lines is not None
        for line in self.proc.stderr:
            self._err_lines.append(line)

    def says(self, text: str, timeout_s: float = 20.0) -> bool:
        """With watch_stderr: True once `text` is in its stderr, False after `timeout_s`."""
        assert self._err_lines is not None, "started without watch_stderr"
        err_lines = self._err_lines
        return wait_for(lambda: text in "".join(err_lines), timeout_s)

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
        if self._err_lines is not None:
            self._err_reader.join(10)
            return "".join(self._err_lines)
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
            session.put("robotctl/n8/state", b'{"voltage_v": NaN, "t": [Infinity, 1]}')  # foreign
            assert monitor.next_line() == (
                '{"key":"robotctl/n8/state","payload":{"voltage_v":null,"t":[null,1]}}'
            )
            telemetry.close()
            assert json.loads(monitor.next_line()) == {"key": "robotctl/n8/alive", "alive": False}
        finally:
            telemetry.close()
            other.close()
            rc = monitor.stop(signal.SIGINT)
    assert rc == 0


def test_a_monitor_stopped_while_behind_says_how_many_it_did_not_show(
    robot_endpoint: str,
) -> None:
    """A `replay --rate max` outruns any viewer: a script that stops its monitor must learn
    that the output is short (the soak audit's kept 23 % of a trial, silently)."""
    sent = 30000
    with (
        open_session(make_config(listen=[robot_endpoint])) as session,
        TelemetryPublisher(session, "n8", INFO) as telemetry,
    ):
        monitor = subprocess.Popen(
            [
                sys.executable,
                "-c",
                ROBOTCTL,
                "monitor",
                "--zenoh-connect",
                robot_endpoint,
                "--json",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert monitor.stdout is not None
        assert json.loads(monitor.stdout.readline())["alive"] is True
        payload = messages.encode("cmd", {"tick": 1, "phase": 0.5, "goal_rad": [0.1] * 18})
        for _ in range(sent):  # unread, its output pipe fills: the monitor falls behind for sure
            telemetry.publish("cmd", payload)
        time.sleep(0.3)
        monitor.send_signal(signal.SIGINT)
        out, err = monitor.communicate(timeout=60)
    assert monitor.returncode == 0, err
    note = [line for line in err.splitlines() if "not yet shown" in line]
    assert note, err
    behind = int(note[0].split("stopped with ")[1].split()[0])
    shown = len(out.splitlines())
    assert behind > 0 and shown + behind <= sent, (shown, behind)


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


def test_monitor_bad_flags() -> None:
    proc = run_robotctl("monitor", "--robot", "a/b")
    assert proc.returncode == 2 and "--robot 'a/b'" in proc.stderr
    proc = run_robotctl("monitor", "--zenoh-connect", "localhost")
    assert proc.returncode == 2 and "--zenoh-connect" in proc.stderr
    proc = run_robotctl("monitor", "--zenoh-connect", "tcp//127.0.0.1:27447")
    assert proc.returncode == 2 and "contains '/'" in proc.stderr, proc.stderr
    assert "tcp/HOST:PORT" in proc.stderr
    proc = run_robotctl("monitor", "--count", "abc")
    assert proc.returncode == 2 and "_positive_int" not in proc.stderr
    assert "argument --count: expected a whole number >= 1" in proc.stderr, proc.stderr
    proc = run_robotctl("monitor", "--duration", "soon")
    assert (
        proc.returncode == 2 and "argument --duration: expected a finite number > 0" in proc.stderr
    )
    proc = run_robotctl("router", "--auth", "")
    assert proc.returncode == 2 and "argument --auth: is empty ('')" in proc.stderr, proc.stderr


def viewer_session_args(endpoint: str) -> argparse.Namespace:
    """The parsed flags of `robotctl monitor --zenoh-connect ENDPOINT`."""
    parser = argparse.ArgumentParser()
    add_zenoh_flags(parser)
    return parser.parse_args(["--zenoh-connect", endpoint])


def test_run_through_a_router_reaches_monitors(router: Robotctl, router_endpoint: str) -> None:
    """The README topology: router, `run --zenoh-connect R`, `monitor --zenoh-connect R`.

    With peer sessions on both sides the router relayed nothing; data, the liveliness token and
    the info queryable must all pass through it.
    """
    monitor = Robotctl("monitor", "--zenoh-connect", router_endpoint, "--json")
    config = config_from_args(viewer_session_args(router_endpoint), role="viewer")
    alive: queue.SimpleQueue[bool] = queue.SimpleQueue()
    try:
        with open_session(config) as viewer:
            viewer.liveliness().declare_subscriber(
                "robotctl/*/alive", lambda s: alive.put(s.kind == zenoh.SampleKind.PUT)
            )
            run_argv = [
                *("run", "--sim", "--gait", "body60"),
                *("--hz", "50", "--freq", "1", "--cycles", "1"),
            ]
            run = subprocess.Popen(
                [sys.executable, "-c", ROBOTCTL, *run_argv, "--zenoh-connect", router_endpoint],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            try:
                assert alive.get(timeout=30) is True, "no liveliness token through the router"
                replies = [r.ok for r in viewer.get("robotctl/*/info", timeout=5) if r.ok]
                assert replies, "the info queryable did not answer through the router"
                info = json.loads(replies[0].payload.to_bytes())
                assert str(replies[0].key_expr) == "robotctl/centipede-n6/info"
                assert (info["robot"], info["gait"]) == ("centipede-n6", "body60")
                _, run_err = run.communicate(timeout=60)
            finally:
                if run.poll() is None:
                    run.kill()
                    run.wait()
            assert run.returncode == 0, run_err
            assert alive.get(timeout=10) is False
        lines = []
        while {"key": "robotctl/centipede-n6/alive", "alive": False} not in lines:
            lines.append(json.loads(monitor.next_line()))
    finally:
        monitor.stop()
    while not monitor.lines.empty():  # the token may go before the last messages arrive
        lines.append(json.loads(monitor.lines.get()))
    assert lines[0] == {"key": "robotctl/centipede-n6/alive", "alive": True}
    kinds = [line["key"].rsplit("/", 1)[1] for line in lines if "payload" in line]
    assert kinds.count("cmd") > 100 and "loop" in kinds and "state" in kinds
    events = [line["payload"]["kind"] for line in lines if line["key"].endswith("/event")]
    assert events[0] == "start" and events[-1] == "stop", events


ALIVE_KEY = "robotctl/centipede-n6/alive"


def run_seen_through_router(
    endpoint: str, duration_s: float
) -> tuple[Robotctl, Robotctl, subprocess.Popen[str], list[dict]]:
    """A router, a `monitor --json` on it and a `run --sim` through it, once the monitor saw
    the run alive: (router, monitor, run, the monitor's lines so far)."""
    router = Robotctl("router", "--listen", endpoint)
    assert router.next_line().startswith("robotctl router: listening on")
    monitor = Robotctl("monitor", "--json", "--zenoh-connect", endpoint)
    run = subprocess.Popen(
        [
            *(sys.executable, "-c", ROBOTCTL, "run", "--sim", "--gait", "body15"),
            *("--hz", "50", "--duration", f"{duration_s:g}", "--zenoh-connect", endpoint),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[dict] = []
    try:
        while {"key": ALIVE_KEY, "alive": True} not in lines:
            lines.append(json.loads(monitor.next_line(timeout_s=30)))
    except BaseException:
        stop_all(run, monitor, router)
        raise
    return router, monitor, run, lines


def stop_all(run: subprocess.Popen[str], monitor: Robotctl, router: Robotctl) -> None:
    """Kill the run if it still runs; stop the monitor and the router."""
    if run.poll() is None:
        run.kill()
        run.wait()
    monitor.stop()
    router.stop()


@pytest.mark.slow  # waits out zenoh's reconnects and leases: 10-16 s
def test_a_router_lost_mid_run_is_named_by_run_and_monitor_and_both_reconnect(
    router_endpoint: str,
) -> None:
    """The router stops for a few seconds while a run publishes through it: the monitor says
    the connection is lost (the robot is unknown, not GONE), the run warns that its telemetry
    has no route, and both say when it is back; the trial's stop event still arrives."""
    router, monitor, run, lines = run_seen_through_router(router_endpoint, 9)
    alive_key = ALIVE_KEY
    try:
        time.sleep(1.0)
        router.stop()
        time.sleep(2.0)
        router = Robotctl("router", "--listen", router_endpoint)
        _, run_err = run.communicate(timeout=60)
        while {"key": alive_key, "alive": False} not in lines:
            lines.append(json.loads(monitor.next_line(timeout_s=20)))
    finally:
        stop_all(run, monitor, router)
    assert run.returncode == 0, run_err
    assert f"warning: lost the zenoh connection to {router_endpoint}" in run_err, run_err
    assert f"connected again to {router_endpoint} after" in run_err, run_err
    assert f"live telemetry had no zenoh connection to {router_endpoint} for" in run_err
    monitor_err = monitor.stderr()
    assert f"lost the connection to {router_endpoint}; still trying" in monitor_err, monitor_err
    assert f"connected again to {router_endpoint} after" in monitor_err, monitor_err
    alive = [line["alive"] for line in lines if line["key"] == alive_key]
    assert alive.count(True) >= 2 and alive[-1] is False and alive.count(False) == 1, alive
    events = [line["payload"]["kind"] for line in lines if line["key"].endswith("/event")]
    assert events[-1] == "stop", events


@pytest.mark.slow  # waits out zenoh's reconnects and leases: 10-16 s
def test_a_robot_that_ended_while_the_router_was_down_is_gone_once_it_is_back(
    router_endpoint: str,
) -> None:
    """No liveliness news comes for a run that ended during the outage: once the link is back
    and the liveliness history has had its time, the monitor shows it gone."""
    router, monitor, run, lines = run_seen_through_router(router_endpoint, 1)
    alive_key = ALIVE_KEY
    try:
        router.stop()
        run.communicate(timeout=60)
        router = Robotctl("router", "--listen", router_endpoint)
        while {"key": alive_key, "alive": False} not in lines:
            lines.append(json.loads(monitor.next_line(timeout_s=20)))
    finally:
        stop_all(run, monitor, router)
    monitor_err = monitor.stderr()
    assert f"connected again to {router_endpoint} after" in monitor_err, monitor_err
    events = [line["payload"]["kind"] for line in lines if line["key"].endswith("/event")]
    assert "stop" not in events, "the stop event was sent while the router was down"


def read_all(fd: int, into: list[bytes]) -> None:
    """Read a pty master until the child side closes (EIO on Linux)."""
    while True:
        try:
            chunk = os.read(fd, 4096)
        except OSError:
            return
        if not chunk:
            return
        into.append(chunk)


@pytest.mark.slow  # waits out zenoh's reconnects and leases: 10-16 s
def test_every_monitor_view_says_why_nothing_arrives(tmp_path: Path, router_endpoint: str) -> None:
    """After 5 s of silence each view says why: nothing listens there, a router refused the
    session (credentials), something accepts TCP but does not speak zenoh (each attempt gives
    up after 2 s, not zenoh's 10), or nobody connected to a listening monitor. Side by side."""
    users = tmp_path / "users.txt"
    users.write_text("alice:s3cret\n")
    router = Robotctl("router", "--listen", router_endpoint, "--auth", str(users))
    nobody = f"tcp/127.0.0.1:{free_port()}"
    listen = f"tcp/127.0.0.1:{free_port()}"
    mute = socket.socket()  # accepts TCP (the kernel's backlog) and never answers
    mute.bind(("127.0.0.1", 0))
    mute.listen(16)
    not_zenoh = f"tcp/127.0.0.1:{mute.getsockname()[1]}"
    try:
        assert "user/password required" in router.next_line()
        duration = ["--duration", "6.5"]
        views = {
            "plain": ["monitor", "--zenoh-connect", nobody, *duration],
            "json": ["monitor", "--zenoh-connect", nobody, "--json", *duration],
            "auth": ["monitor", "--zenoh-connect", router_endpoint, "--json", *duration],
            "listen": ["monitor", "--zenoh-listen", listen, *duration],
            "not zenoh": ["monitor", "--zenoh-connect", not_zenoh, "--json", *duration],
        }
        procs = {
            name: subprocess.Popen(
                [sys.executable, "-c", ROBOTCTL, *argv],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for name, argv in views.items()
        }
        master, child = pty.openpty()
        terminal = subprocess.Popen(
            [sys.executable, "-c", ROBOTCTL, "monitor", "--zenoh-connect", nobody, *duration],
            stdout=child,
            stderr=subprocess.PIPE,
        )
        os.close(child)
        screen: list[bytes] = []
        reader = threading.Thread(target=read_all, args=(master, screen), daemon=True)
        reader.start()
        results = {name: proc.communicate(timeout=30) for name, proc in procs.items()}
        assert terminal.wait(30) == 0
        reader.join(10)
        os.close(master)
    finally:
        router.stop(signal.SIGTERM)
        mute.close()
    for name, proc in procs.items():
        assert proc.returncode == 0, (name, results[name])
    out, err = results["plain"]
    assert f"robotctl monitor: watching robotctl/*/** via {nobody}" in out
    assert f"nothing from robotctl/*/** via {nobody} in 5 s: nothing accepts connections" in out
    assert "waiting for telemetry" in out
    out, err = results["json"]
    assert out == "", "stdout carries only JSON lines"
    assert f"nothing from robotctl/*/** via {nobody} in 5 s: nothing accepts connections" in err
    out, err = results["auth"]
    assert out == ""
    assert f"{router_endpoint} accepts connections but refused the zenoh session" in err, err
    assert "--auth" in err and "user and password" in err
    out, err = results["not zenoh"]
    assert f"{not_zenoh} accepts TCP connections but did not answer as zenoh within 2 s" in err
    assert "--auth" not in err, err
    out, err = results["listen"]
    assert f"watching robotctl/*/** listening on {listen}" in out, out
    assert "via the network" not in out
    assert f"no robot connected: start robotctl run --zenoh-connect {listen}" in out
    drawn = b"".join(screen).decode("utf-8", "replace")
    assert "waiting for any robot" in drawn
    assert f"nothing from robotctl/*/** via {nobody} in 5 s: nothing accepts" in drawn, drawn[-500:]


def test_monitor_started_before_the_run_gets_it_when_it_comes_up(robot_endpoint: str) -> None:
    """The local setup: a monitor (a client) waiting for a run that listens (a peer)."""
    monitor = Robotctl("monitor", "--zenoh-connect", robot_endpoint, "--json", "--count", "50")
    try:
        time.sleep(1.0)  # the monitor finds nothing to connect to yet and keeps trying
        assert monitor.proc.poll() is None
        run = run_robotctl(
            "run", "--sim", "--gait", "body15", "--hz", "50", "--freq", "1", "--cycles", "1",
            "--zenoh-listen", robot_endpoint,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr
        lines = [json.loads(monitor.next_line()) for _ in range(51)]
        assert monitor.proc.wait(10) == 0
    finally:
        monitor.stop()
    # The token and the first samples come on separate subscriptions: either may come first.
    assert {"key": "robotctl/centipede-n6/alive", "alive": True} in lines
    assert all(line["key"].startswith("robotctl/centipede-n6/") for line in lines)


@pytest.mark.parametrize("command", ["router", "monitor"])
def test_a_closed_terminal_sighup_ends_it_as_ctrl_c_does(command: str) -> None:
    """Audit 16: SIGHUP (the terminal or ssh session closed, the normal end of a monitor or a
    router) gave exit 130 "interrupted before it finished"; Ctrl-C and SIGTERM give 0."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    flag = "--listen" if command == "router" else "--zenoh-listen"
    proc = Robotctl(command, flag, endpoint)
    try:
        assert "listening on" in proc.next_line(timeout_s=30.0)
    finally:
        code = proc.stop(signal.SIGHUP, timeout_s=10.0)
    assert code == 0, proc.stderr()


def test_a_monitor_given_several_connect_endpoints_says_it_uses_one() -> None:
    """Audit 16: a client connects to one of its endpoints, so a monitor given two showed the
    robots behind one only, without a word."""
    ends = [f"tcp/127.0.0.1:{free_port()}" for _ in range(2)]
    argv = ["monitor", "--json", "--duration", "0.5"]
    for end in ends:
        argv += ["--zenoh-connect", end]
    proc = subprocess.run(
        [sys.executable, "-m", "robot_ctl.cli", *argv], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert "uses one of the 2 --zenoh-connect endpoints" in proc.stderr, proc.stderr
    assert "fix: connect every run to one router" in proc.stderr


@pytest.mark.parametrize("command", ["router", "monitor"])
def test_started_in_the_background_it_still_stops_on_sigint(command: str) -> None:
    """A script's `robotctl router &` has SIGINT ignored from birth; `kill -INT` must still stop
    it (Python raises no KeyboardInterrupt then, so the handler is explicit)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    flag = "--listen" if command == "router" else "--zenoh-listen"
    proc = Robotctl(command, flag, endpoint, sigint_ignored=True)
    try:
        assert "listening on" in proc.next_line(timeout_s=30.0)
        assert proc.proc.poll() is None, proc.stderr()
    finally:
        code = proc.stop(signal.SIGINT, timeout_s=10.0)
    assert code == 0


START_UP_INTERRUPTED = """
import os, signal, sys, time
import robot_ctl.cli as cli
real_build_parser = cli.build_parser
def slow_start(*given):  # the SIGINT arrives while the commands and zenoh are imported
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(10)
    return real_build_parser(*given)
cli.build_parser = slow_start
sys.exit(cli.main(sys.argv[1:]))
"""


def test_started_in_the_background_a_sigint_while_it_starts_up_stops_it() -> None:
    """A `kill -INT` that reaches a background job (SIGINT ignored from birth) before its
    command has installed a handler (the imports take a second or more on a busy machine) is
    not lost: the command says it was interrupted before it started, exit 130."""
    result = subprocess.run(
        [sys.executable, "-c", START_UP_INTERRUPTED, "router", "--listen", "tcp/127.0.0.1:1"],
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    assert result.returncode == ExitCode.INTERRUPTED, result.stderr
    assert "interrupted (Ctrl-C) before it started" in result.stderr


@pytest.mark.slow  # waits out zenoh's reconnects and leases: 10-16 s
def test_router_says_when_its_connect_endpoint_is_not_reached_lost_and_back() -> None:
    upstream = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there yet
    proc = Robotctl(
        "router",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--zenoh-connect",
        upstream,
        watch_stderr=True,
    )
    other = None
    try:
        assert proc.next_line().startswith("robotctl router: listening on")
        # The 5 s hint, seen before the upstream router is up (it once slept 6.5 s for it).
        assert proc.says(f"warning: not connected to {upstream} after 5 s", timeout_s=7.5)
        other = Robotctl("router", "--listen", upstream)
        assert other.next_line().startswith(f"robotctl router: listening on {upstream}")
        assert proc.next_line(timeout_s=20) == f"robotctl router: connected to {upstream}"
        other.stop()
        # The loss is seen within 0.5 s: before a new upstream router could be up.
        assert proc.says(f"warning: lost the connection to {upstream}", timeout_s=2.0)
        other = Robotctl("router", "--listen", upstream)
        assert proc.next_line(timeout_s=20) == f"robotctl router: connected to {upstream}"
    finally:
        proc.stop()
        if other is not None:
            other.stop()
    err = proc.stderr()
    assert f"warning: not connected to {upstream} after 5 s" in err, err
    assert "nothing accepts connections" in err and "still trying" in err, err
    assert f"warning: lost the connection to {upstream}; still trying" in err, err


def test_a_peer_monitor_on_a_router_is_told_to_be_a_client(
    router: Robotctl, router_endpoint: str
) -> None:
    """A monitor that listens and connects is a zenoh peer, and the router will not relay a
    peer robot's data to it: its quiet hint says so and how to fix it."""
    listen = f"tcp/127.0.0.1:{free_port()}"
    monitor = Robotctl(
        "monitor", "--zenoh-listen", listen, "--zenoh-connect", router_endpoint,
        "--json", "--duration", "6.5", watch_stderr=True,
    )  # fmt: skip
    try:
        monitor.says("drop --zenoh-listen")  # the quiet hint, 5 s in: no need to wait the rest
    finally:
        code = monitor.stop(signal.SIGINT)
    err = monitor.stderr()
    assert code == 0, err
    assert "a router does not relay between peers" in err, err
    assert "drop --zenoh-listen" in err


def test_monitor_json_onto_a_full_disk_stops_with_exit_8(robot_endpoint: str) -> None:
    """Once a traceback and exit 1. /dev/full answers every write with ENOSPC."""
    with (
        open_session(make_config(listen=[robot_endpoint])) as session,
        TelemetryPublisher(session, "n8", INFO) as telemetry,
        open("/dev/full", "w") as full,
    ):
        argv = ["monitor", "--zenoh-connect", robot_endpoint, "--json"]
        proc = subprocess.Popen(
            [sys.executable, "-c", ROBOTCTL, *argv], stdout=full, stderr=subprocess.PIPE, text=True
        )
        try:
            deadline = time.monotonic() + 30
            while proc.poll() is None and time.monotonic() < deadline:
                telemetry.publish("cmd", messages.encode("cmd", {"tick": 1, "phase": 0.5}))
                time.sleep(0.005)
            _, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 8, err
    assert "cannot write the monitor's output: No space left" in err, err
    assert "Traceback" not in err and "Exception ignored" not in err, err


def test_a_monitor_waiting_for_a_run_sees_its_start_event_and_first_command(
    robot_endpoint: str,
) -> None:
    """The monitor first, then the run it connects to: 5 of 7 such monitors once missed the
    `start` event (the run sent it a few ms after its listener opened)."""
    monitor = Robotctl("monitor", "--zenoh-connect", robot_endpoint, "--json")
    try:
        time.sleep(1.0)  # the monitor is retrying: nothing listens yet
        run = subprocess.run(
            [
                sys.executable, "-c", ROBOTCTL, "run", "--sim", "--gait", "body15", "--hz", "50",
                "--cycles", "0.5", "--zenoh-listen", robot_endpoint,
            ],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr
        seen: list[dict] = []
        while not any(line.get("payload", {}).get("kind") == "stop" for line in seen):
            seen.append(json.loads(monitor.next_line()))
    finally:
        monitor.stop(signal.SIGINT)
    events = [line["payload"]["kind"] for line in seen if line["key"].endswith("/event")]
    first_cmd = next(line["payload"] for line in seen if line["key"].endswith("/cmd"))
    assert events[0] == "start" and events[-1] == "stop", events
    assert first_cmd["tick"] == 0 and first_cmd["mode"] == "ramp_in", first_cmd


def test_a_second_robot_of_the_same_name_is_refused(robot_endpoint: str, tmp_path: Path) -> None:
    """Two robots built from one shipped config share its name: their runs once merged into
    one view (commands alternating, a second start mid-trial), both exiting 0."""
    with (
        open_session(make_config(listen=[robot_endpoint])) as session,
        TelemetryPublisher(session, "centipede-n6", INFO),
    ):
        with open_session(make_config(connect=[robot_endpoint])) as other:
            with pytest.raises(UsageError, match="already live on this zenoh network"):
                TelemetryPublisher(other, "centipede-n6", INFO).start()
            TelemetryPublisher(other, "centipede-n4", INFO).start().close()  # another name
        run = subprocess.run(
            [
                sys.executable, "-c", ROBOTCTL, "run", "--sim", "--gait", "body60",
                "--cycles", "0.5", "--record", str(tmp_path), "--zenoh-connect", robot_endpoint,
            ],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert run.returncode == 2, run.stderr
    assert "robot 'centipede-n6' is already live" in run.stderr and "name:" in run.stderr
    assert "torque" not in run.stdout.lower() and list(tmp_path.glob("*.mcap")) == []


def test_a_monitor_of_a_robot_name_nobody_has_names_the_robots_that_are_live(
    robot_endpoint: str,
) -> None:
    """`monitor --robot n7` beside a live n6 had said that no robot publishes there and asked
    whether a run was up and connected: one was, under another name."""
    with open_session(make_config(listen=[robot_endpoint])) as session:
        telemetry = TelemetryPublisher(session, "n6", INFO).start()
        try:
            argv = ["monitor", "--robot", "n7", "--zenoh-connect", robot_endpoint, "--json"]
            proc = run_robotctl(*argv, "--duration", "6.5")
        finally:
            telemetry.close()
    assert proc.returncode == 0, proc.stderr
    assert (
        "nothing from robotctl/n7/** via "
        f"{robot_endpoint} in 5 s: robot(s) n6 is live there, not n7: check --robot"
    ) in proc.stderr, proc.stderr
