"""`robotctl run --sim` end to end: a subprocess watched over a real zenoh session on loopback."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from ports import free_port
from waiting import wait_for

from robot_ctl.cli import main
from robot_ctl.cli import run as run_module
from robot_ctl.control import realtime
from robot_ctl.control.realtime import cpu_latency_request_us
from robot_ctl.errors import ExitCode
from robot_ctl.telemetry.session import make_config


def robotctl(*args: str) -> list[str]:
    return [sys.executable, "-m", "robot_ctl.cli", *args]


def test_run_sim_streams_cmd_at_rate_loop_stats_events_and_liveliness(
    tmp_path, latency_requests_open
) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    received: dict[str, list[tuple[int, dict]]] = {}
    alive: list[str] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        kind = str(sample.key_expr).rsplit("/", 1)[-1]
        with lock:
            received.setdefault(kind, []).append(
                (time.monotonic_ns(), json.loads(sample.payload.to_bytes()))
            )

    def on_alive(sample: zenoh.Sample) -> None:
        with lock:
            alive.append(str(sample.kind).rsplit(".", 1)[-1])

    # The test listens and the robot connects to it, so the subscribers exist before the robot
    # starts and its first event (`start`) is not missed.
    session = zenoh.open(make_config(listen=[endpoint], connect=[], mode="peer"))
    subs = [
        session.declare_subscriber("robotctl/*/cmd", on_sample),
        session.declare_subscriber("robotctl/*/loop", on_sample),
        session.declare_subscriber("robotctl/*/event", on_sample),
        session.liveliness().declare_subscriber("robotctl/*/alive", on_alive, history=True),
    ]
    latency_readable = cpu_latency_request_us() is not None
    proc = subprocess.Popen(
        robotctl(
            "run", "--sim", "--gait", "body15", "--hz", "200", "--freq", "1",
            "--duration", "60", "--zenoh-connect", endpoint,
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        try:

            def gait_cmds() -> int:
                with lock:
                    return sum(m["mode"] == "gait" for _, m in received.get("cmd", []))

            assert wait_for(lambda: gait_cmds() > 50, 20), "no gait cmd stream"
            window_start = time.monotonic_ns()
            time.sleep(3.0)
            window_end = time.monotonic_ns()
            with lock:
                gait = [
                    (t, m)
                    for t, m in received["cmd"]
                    if m["mode"] == "gait" and window_start <= t <= window_end
                ]
            span_s = (gait[-1][1]["t_ns"] - gait[0][1]["t_ns"]) / 1e9
            # A tick missing from the stream is either one the loop skipped (the host stalled it
            # past a deadline: counted in `loop`'s skipped_ticks) or a message lost on the way.
            # 10 s: on a slow host this process decodes the 200 Hz streams seconds behind.
            if not wait_for(
                lambda: bool(received.get("loop")) and received["loop"][-1][0] > window_end, 10
            ):
                ended = proc.poll() is not None
                pytest.fail(
                    "loop stats stopped"
                    + (f"; the run ended: {proc.communicate(timeout=20)}" if ended else "")
                )
            with lock:
                loops_seen = list(received["loop"])
            before = [m.get("skipped_ticks", 0) for t, m in loops_seen if t < window_start]
            skipped_before = max(before, default=0)
            skipped_after = next(m.get("skipped_ticks", 0) for t, m in loops_seen if t > window_end)
            skipped = skipped_after - skipped_before
            ticks = [m["tick"] for _, m in gait]
            # The rate is taken on the robot's clock (each cmd's t_ns; monotonic clocks are shared
            # between processes), so a subscriber thread that the test machine schedules late
            # cannot fake a slow robot. Ticks received, plus those the loop says it skipped (a
            # host that stalls the loop past deadlines; 183 Hz received under injected stalls
            # of up to 25 ms): the skip count spans up to 0.2 s more than the window, so with
            # it the rate is bounded from below only.
            rate = (len(gait) - 1) / span_s
            rate_with_skips = (len(gait) - 1 + skipped) / span_s
            assert rate <= 210 and rate_with_skips >= 190, (
                f"cmd received at {rate:.1f} Hz of robot time ({rate_with_skips:.1f} Hz with the "
                f"{skipped} ticks the loop skipped), commanded 200"
            )
            missing = set(range(ticks[0], ticks[-1] + 1)) - set(ticks)
            assert len(missing) <= skipped + 2, (
                f"{len(missing)} cmd ticks missing in the window {sorted(missing)[:20]}, "
                f"of which the loop skipped {skipped}"
            )
            delays_ms = sorted((t - m["t_ns"]) / 1e6 for t, m in gait)
            median_ms = delays_ms[len(delays_ms) // 2]
            # The median shows the stream live; the max only bounds a publisher that holds
            # messages for seconds (one host stall of the parallel suite held some 797 ms).
            assert delays_ms[0] >= 0 and median_ms < 20 and delays_ms[-1] < 2000, (
                f"cmd not live: delay median {median_ms:.1f} ms, max {delays_ms[-1]:.1f} ms"
            )
            loops = [(t, m) for t, m in received.get("loop", []) if t >= window_start]
            assert len(loops) >= 12, f"only {len(loops)} loop messages in 3 s (5 Hz expected)"
            assert loops[-1][1]["hz"] == 200.0 and "lateness_p99_us" in loops[-1][1]
            assert "PUT" in alive, "liveliness token did not appear"
            if latency_readable:  # root: the run holds it at 0 µs
                assert cpu_latency_request_us() == 0 and latency_requests_open(proc.pid) == 1, (
                    "run does not hold the CPU wake-up latency"
                )

            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=20)
            assert proc.returncode == ExitCode.OK, err
            assert wait_for(lambda: "DELETE" in alive, 10), "liveliness token did not go away"
            kinds = [m["kind"] for _, m in received["event"]]
            assert "start" in kinds and kinds[-1] == "stop", kinds
            assert received["event"][-1][1]["reason"] == "SIGINT"
            assert "stopped: SIGINT" in out
        finally:
            for s in subs:
                s.undeclare()
            session.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_run_rejects_bad_flags_with_a_clear_error_and_no_motion() -> None:
    cases = [
        (["--hz", "5000"], "--hz"),
        (["--freq", "-1"], "--freq"),
        (["--gait", "walk99"], "gait"),
        (["--gait", "hybrid90_60"], "collide"),
        (["--robot", "/nonexistent/robot.yaml"], "robot.yaml"),
    ]
    for extra, needle in cases:
        args = ["run", "--sim", "--gait", "body60", "--cycles", "1", "--no-telemetry"]
        for i in range(0, len(extra), 2):
            if extra[i] in args:
                args[args.index(extra[i]) + 1] = extra[i + 1]
            else:
                args += extra[i : i + 2]
        proc = subprocess.run(robotctl(*args), capture_output=True, text=True, timeout=60)
        assert proc.returncode not in (0, 1), (extra, proc.returncode, proc.stderr)
        assert needle in proc.stderr, (extra, proc.stderr)
        assert "fix:" in proc.stderr or "usage:" in proc.stderr, proc.stderr


def test_run_refuses_a_gait_with_more_waves_than_the_robot_can_show(tmp_path) -> None:
    """xi 5 on 6 modules is sampled as xi -1: the robot would run a wave the other way."""
    gait = tmp_path / "aliased.yaml"
    gait.write_text("body_deg: 30\nxi: 5\n", encoding="utf-8")
    proc = subprocess.run(
        robotctl("run", "--sim", "--gait", str(gait), "--cycles", "1", "--no-telemetry"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == ExitCode.CONFIG, proc.stderr
    assert "xi 5 spatial waves on 6 modules" in proc.stderr and "use xi below 3" in proc.stderr
    assert "torque" not in proc.stdout.lower() and "Traceback" not in proc.stderr


def test_run_without_a_bus_says_how_to_choose_one() -> None:
    proc = subprocess.run(
        robotctl("run", "--gait", "body60", "--no-telemetry"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == ExitCode.USAGE
    assert "--sim" in proc.stderr and "--port" in proc.stderr


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--cycles", "1e307"], "--cycles 1e+307 is more than"),
        (["--duration", "1e307"], "--duration 1e+307 is more than"),
        (["--cycles", "1e-9"], "--cycles 1e-09 is shorter than one set point"),  # audit20_gaits 8
        (["--duration", "1e-9"], "--duration 1e-09 is shorter than one set point"),
        (["--hz", "300", "--duration", "0.001"], "pass --duration 0.00334 or more"),  # not 0.00333
        (["--freq", "5e-324"], "--freq 4.94066e-324 is outside 0.001..5"),
        (["--zenoh-connect", "tcp/127.0.0.1:1"], "--no-telemetry with --zenoh-connect"),
        (["--mocap-sim", "0:0", "--mocap", "127.0.0.1"], "--mocap-sim with --mocap"),
        (["--start", "1e15,0,0"], "--start 1e15,0,0 is outside ±1000 (m, m, deg)"),
        (["--baud", "0"], "--baud only applies to the real bus"),
    ],
)
def test_a_trial_length_or_frequency_no_trial_can_have_is_a_usage_error(
    flags: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Finite but absurd values once overflowed the tick count after torque was on."""
    code = main(["run", "--sim", "--gait", "body60", "--no-telemetry", *flags])
    err = capsys.readouterr().err
    assert code == ExitCode.USAGE, err
    assert needle in err and "fix:" in err, err


def test_a_simulator_flag_given_zero_on_the_real_bus_is_refused(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """`--servo-rpm 0` was taken for "not given" and silently ignored on the real bus."""
    code = main(["run", "--port", "/dev/null", "--gait", "body60", "--servo-rpm", "0"])
    err = capsys.readouterr().err
    assert code == ExitCode.USAGE and "--servo-rpm only applies to the simulator" in err, err


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--mocap-data-port", "1600"], "--mocap-data-port without --mocap"),
        (["--mocap", "127.0.0.1", "--mocap-data-port", "0"], "is not a UDP port"),
        (["--mocap", "127.0.0.1", "--mocap-data-port", "70000"], "is not a UDP port"),
    ],
)
def test_mocap_data_port_is_refused_without_mocap_or_out_of_range(
    flags: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["run", "--sim", "--gait", "body60", "--cycles", "1", "--no-telemetry", *flags])
    err = capsys.readouterr().err
    assert code == ExitCode.USAGE, err
    assert needle in err and "fix:" in err, err


def test_run_called_in_process_leaves_the_caller_on_normal_scheduling() -> None:
    """`run` puts its loop thread on SCHED_FIFO and one CPU; called from a longer-lived process
    (a script, a test) it must hand the thread back as it found it, or every thread started
    afterwards inherits real-time priority on one CPU (an emulator thread then starves)."""
    policy, cpus, interval = (
        os.sched_getscheduler(0),
        os.sched_getaffinity(0),
        sys.getswitchinterval(),
    )
    code = main(
        ["run", "--sim", "--gait", "body15", "--hz", "50", "--cycles", "0.2", "--no-telemetry"]
    )
    assert code == ExitCode.OK
    assert os.sched_getscheduler(0) == policy
    assert os.sched_getaffinity(0) == cpus
    assert sys.getswitchinterval() == interval


def test_run_without_the_latency_hold_still_runs_and_says_once_how_to_get_it(
    tmp_path, monkeypatch, capsys
) -> None:
    """A lab PC where the user may not write /dev/cpu_dma_latency: the trial runs all the same
    and stderr says, once, what was not held and how to allow it."""
    refusing = str(tmp_path)  # a directory: cannot be opened for writing, even by root
    monkeypatch.setattr(
        run_module, "CpuWakeLatencyHold", lambda: realtime.CpuWakeLatencyHold(refusing)
    )
    code = main(
        ["run", "--sim", "--gait", "body15", "--hz", "50", "--cycles", "0.2", "--no-telemetry"]
    )
    err = capsys.readouterr().err
    assert code == ExitCode.OK, err
    assert err.count("CPU wake-up latency not held") == 1, err
    assert refusing in err and "udev" in err


@pytest.mark.parametrize("case", ["SIGHUP", "SIGTERM", "nohup"])
def test_a_signal_to_the_whole_process_group_stops_the_trial_safely(tmp_path, case: str) -> None:
    """A closed terminal or ssh session (SIGHUP) and a service manager (SIGTERM: systemd,
    `docker stop`) signal every process of the group: the recorder and the world leave the stop
    to `run`, which ends as for Ctrl-C, trial file finished and world summary printed; under
    `nohup` (SIGHUP ignored) the trial carries on to its end."""
    from robot_ctl.record.info import trial_info

    ignore = signal.SIG_IGN if case == "nohup" else signal.SIG_DFL
    proc = subprocess.Popen(
        robotctl("run", "--sim", "--gait", "body15", "--hz", "50", "--freq", "1",
                 "--duration", "4" if case == "nohup" else "60", "--no-telemetry",
                 "--record", str(tmp_path)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGHUP, ignore),
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob("*.mcap")) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.5)  # into the gait
        os.killpg(proc.pid, signal.SIGTERM if case == "SIGTERM" else signal.SIGHUP)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == ExitCode.OK, err
    (trial,) = tmp_path.glob("*.mcap")
    assert trial_info(trial)["finished"]
    stopped = "completed" if case == "nohup" else case
    assert f"stopped: {stopped}" in out and f"trial recorded to {trial}" in out, out
    assert "sim world" in out, out
    assert "Traceback" not in err and "world failed" not in err, err
    assert "torque may still be ON" not in out + err


def test_a_second_ctrl_c_while_the_trial_file_closes_is_waited_out(
    tmp_path, monkeypatch, capsys
) -> None:
    """The robot is at rest and the trial file is closing (a few seconds after a Ctrl-C) when
    the user presses Ctrl-C again: the close goes on, and the command still prints its summary
    and exits with the trial's code; it had exited 130, "interrupted before it finished",
    with no summary and no torque warning."""
    from robot_ctl.record.info import trial_info
    from robot_ctl.sidecar.link import SidecarLink

    real_close = SidecarLink.close

    def close_with_a_ctrl_c(self: SidecarLink) -> None:
        os.kill(os.getpid(), signal.SIGINT)
        real_close(self)

    monkeypatch.setattr(SidecarLink, "close", close_with_a_ctrl_c)
    code = main(
        ["run", "--sim", "--gait", "body15", "--hz", "50", "--cycles", "0.3", "--no-telemetry",
         "--record", str(tmp_path)]
    )  # fmt: skip
    out, err = capsys.readouterr()
    assert code == ExitCode.OK, err
    (trial,) = tmp_path.glob("*.mcap")
    assert "stopped: completed" in out and f"trial recorded to {trial}" in out, out
    assert "SIGINT: the trial is over; finishing the trial file" in err, err
    assert trial_info(trial)["finished"]


def test_a_third_ctrl_c_stops_waiting_for_the_close_and_still_prints_the_summary(
    tmp_path, monkeypatch, capsys
) -> None:
    """review20 5: the close may take up to minutes (a recorder far behind); a signal after the
    first noted one stops the waiting: the summary comes, with what that means for the file."""
    from robot_ctl.sidecar.link import SidecarLink

    real_close = SidecarLink.close
    links: list[SidecarLink] = []

    def close_with_two_ctrl_c(self: SidecarLink) -> None:
        links.append(self)
        os.kill(os.getpid(), signal.SIGINT)  # noted: "wait, or press Ctrl-C again"
        os.kill(os.getpid(), signal.SIGINT)  # stops the waiting
        real_close(self)

    monkeypatch.setattr(SidecarLink, "close", close_with_two_ctrl_c)
    try:
        code = main(
            ["run", "--sim", "--gait", "body15", "--hz", "50", "--cycles", "0.3",
             "--no-telemetry", "--record", str(tmp_path)]
        )  # fmt: skip
    finally:
        for link in links:  # the sidecar the test left waiting
            real_close(link)
    out, err = capsys.readouterr()
    assert "press Ctrl-C again to stop waiting" in err, err
    assert "the close was cut short" in err and "robotctl recover" in err, err
    assert "stopped: completed" in out + err, out + err
    assert code == ExitCode.DATA  # the trial file was not seen closed
    # Nothing is known of the recorder: it had been said to have left the file unfinished and
    # to have ended without its summary, killed? (review29B 4).
    assert "was left unfinished" not in out + err and "(killed?)" not in err, out + err
    assert err.count("the close was cut short") == 1, err


def test_the_status_line_goes_quiet_when_the_terminal_is_gone() -> None:
    """After a hang-up writes to the tty fail (EIO); the trial must not fail with them."""

    class GoneTerminal:
        writes = 0

        def isatty(self) -> bool:
            return True

        def write(self, text: str) -> int:
            self.writes += 1
            raise OSError(5, "Input/output error")

        def flush(self) -> None:
            pass

    tty = GoneTerminal()
    status = run_module.StatusLine(tty)  # type: ignore[arg-type]
    status.start()
    status.update("cycle 1")
    status.update("cycle 2")
    status.finish()
    assert tty.writes == 1 and not status.enabled


def test_a_terminal_that_stops_reading_never_blocks_the_control_loop() -> None:
    """audit20_corereview 8: Ctrl-S (XOFF) in the terminal blocked the status write, and with it
    the real-time loop: no command, no readback, no alarm check, torque on. The loop's update
    now hands the text over and returns; finish waits a bounded time."""

    class StoppedTerminal:
        def __init__(self) -> None:
            self.resume = threading.Event()
            self.written: list[str] = []

        def isatty(self) -> bool:
            return True

        def write(self, text: str) -> int:
            self.resume.wait()  # the tty's output is stopped until Ctrl-Q
            self.written.append(text)
            return len(text)

        def flush(self) -> None:
            pass

    tty = StoppedTerminal()
    status = run_module.StatusLine(tty)  # type: ignore[arg-type]
    status.start()
    start = time.monotonic()
    for k in range(1000):
        status.update(f"cycle {k}")
    updates_s = time.monotonic() - start
    status.finish()
    finish_s = time.monotonic() - start - updates_s
    assert updates_s < 0.5, f"1000 updates took {updates_s:.3f} s behind a stopped terminal"
    assert finish_s < status.FINISH_WAIT_S + 0.5
    tty.resume.set()  # Ctrl-Q: the write under way ends; what finish gave up on is dropped,
    deadline = time.monotonic() + 5  # or it would land on (and erase) the summary's first line
    while not tty.written and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.1)
    (only,) = tty.written  # the write that was blocked, nothing after it
    assert only.startswith("\r\x1b[2Kcycle "), tty.written


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(p) for p in f.read().split()]
    except OSError:
        return []


def test_sigterm_during_the_start_up_is_exit_130_with_nothing_moved_and_no_file(tmp_path) -> None:
    """Between the flags and the trial (the world and the recorder starting, about a second),
    SIGTERM ends the command as Ctrl-C does, instead of killing it outright."""
    proc = subprocess.Popen(
        robotctl("run", "--sim", "--gait", "body60", "--hz", "50", "--cycles", "1",
                 "--no-telemetry", "--record", str(tmp_path)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not _children(proc.pid) and time.monotonic() < deadline:  # the world's process
            time.sleep(0.005)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == ExitCode.INTERRUPTED, (proc.returncode, out, err)
    assert "interrupted (SIGTERM) before the trial started: nothing moved" in err, err
    assert "Traceback" not in err and "before it finished" not in err, err
    assert "ramp" not in out and list(tmp_path.glob("*.mcap")) == []


def test_a_run_told_to_connect_where_no_zenoh_answers_stops_before_motion_naming_it(
    tmp_path: Path,
) -> None:
    with socket.socket() as mute:
        mute.bind(("127.0.0.1", 0))
        mute.listen(4)
        endpoint = f"tcp/127.0.0.1:{mute.getsockname()[1]}"
        proc = subprocess.run(
            robotctl("run", "--sim", "--gait", "body60", "--zenoh-connect", endpoint),
            capture_output=True,
            text=True,
            timeout=60,
            cwd=tmp_path,
        )
    assert proc.returncode == ExitCode.USAGE, proc.stderr
    assert f"{endpoint} accepts TCP connections but did not answer as zenoh" in proc.stderr
    assert proc.stdout == "", "the trial never started"


@pytest.mark.slow  # waits out zenoh's reconnects and leases: 10-16 s
def test_a_run_that_listens_and_cannot_reach_its_router_says_only_that_route_is_missing(
    tmp_path: Path,
) -> None:
    """A peer run opens without its --zenoh-connect endpoint; monitors on its own listen
    endpoint still get everything, so the warning names the route that is missing."""
    nobody = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.run(
        robotctl(
            *("run", "--sim", "--gait", "body15", "--hz", "50", "--duration", "6.5"),
            *("--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--zenoh-connect", nobody),
        ),
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert proc.returncode == ExitCode.OK, proc.stderr
    assert f"warning: not connected to {nobody} after 5 s (nothing accepts connections" in (
        proc.stderr
    )
    assert f"reaches no monitor through {nobody} (those on this run's --zenoh-listen" in (
        proc.stderr
    )
    assert f"no zenoh connection to {nobody} for" in proc.stderr
    assert f"monitors through {nobody} missed that time" in proc.stderr


def test_simulated_servos_slowed_by_servo_rpm_give_the_speed_warning(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """`--servo-rpm 10` halved the step without a word: the warning only knew the AX-12A."""
    argv = ["run", "--sim", "--gait", "body60", "--servo-rpm", "10", "--cycles", "0.1"]
    assert main([*argv, "--hz", "50", "--no-telemetry"]) == ExitCode.OK
    err = capsys.readouterr().err
    assert "more than the simulated servos turn (60 deg/s, 10 rpm)" in err, err
    assert "at most 0.159 Hz keeps up" in err, err
