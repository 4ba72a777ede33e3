"""`robotctl run --sim --record DIR --mocap HOST:PORT`: one trial file with every stream in it."""

from __future__ import annotations

import json
import resource
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from children import RUN_60_S, bytecode_unwritten, run_killing_child
from mcap.reader import make_reader
from ports import free_udp_port

from robot_ctl.errors import ExitCode
from sim_backend.natnet_server import SimNatNetServer


def test_recorded_trial_holds_commands_states_events_and_mocap(tmp_path) -> None:
    data_port = free_udp_port()
    with SimNatNetServer(fps=360, command_port=0, data_port=data_port) as server:
        proc = subprocess.run(
            [
                sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--gait", "body45",
                "--modules", "4", "--hz", "100", "--freq", "1", "--cycles", "2",
                "--no-telemetry", "--record", str(tmp_path),
                "--mocap", f"127.0.0.1:{server.command_port}",
                "--mocap-data-port", str(data_port), "--surface", "felt", "--mu", "0.3",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )  # fmt: skip
    assert proc.returncode == ExitCode.OK, proc.stderr
    files = list(tmp_path.glob("*_body45_n4.mcap"))
    assert len(files) == 1, list(tmp_path.iterdir())
    assert f"trial recorded to {files[0]}" in proc.stdout
    counts: dict[str, int] = {}
    gait_cmds = []
    frames = []
    skipped = 0
    last_cmd: dict = {}
    state_after_cmd = []  # (tick of the last cmd before a state, the state's tick)
    with open(files[0], "rb") as f:
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/cmd":
                cmd = last_cmd = json.loads(message.data)
                if cmd["mode"] == "gait":
                    gait_cmds.append(cmd["tick"])
            elif channel.topic == "/state" and last_cmd:
                state_after_cmd.append((last_cmd["tick"], json.loads(message.data)["tick"]))
            elif channel.topic == "/mocap":
                frames.append(json.loads(message.data)["frame_number"])
            elif channel.topic == "/loop":
                skipped = json.loads(message.data).get("skipped_ticks", 0)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = [a.name for a in reader.iter_attachments()]
    # Every gait tick 0..200 is recorded, but for those a stalled host made the loop skip
    # (counted in /loop: 7 of them under injected stalls of up to 25 ms).
    assert gait_cmds[-1] == 200 and len(set(gait_cmds)) + skipped >= 200, (len(gait_cmds), skipped)
    for topic in ("/state", "/loop", "/event", "/mocap/raw", "/markers"):
        assert counts.get(topic, 0) > 0, (topic, counts)
    # A state carries the tick of the slot it was read in: the cmd just before it (audit 16:
    # it was one more, so 201 followed the gait's last tick 200).
    assert state_after_cmd and all(cmd == state for cmd, state in state_after_cmd), [
        pair for pair in state_after_cmd if pair[0] != pair[1]
    ][:5]
    # Log time is mid-exposure on the controller clock: early frames (before the echo clock
    # fit) may interleave by a frame or two, but none may be missing.
    frames.sort()
    assert frames == list(range(frames[0], frames[0] + len(frames))), "mocap frames were lost"
    assert len(frames) > 360 * 2, len(frames)
    trial = meta["trial"]
    assert trial["gait"] == "body45" and trial["surface"] == "felt" and trial["mu"] == "0.3"
    assert "natnet_server" in meta
    assert "robot_n4.yaml" in attachments and "ax12a.yaml" in attachments
    info = subprocess.run(
        [sys.executable, "-m", "robot_ctl.cli", "info", str(files[0]), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert info.returncode == 0, info.stderr
    assert "/mocap" in info.stdout


def recovered_topics(trial: Path, fixed: Path) -> list[str]:
    """`robotctl recover TRIAL FIXED` (must exit 0); the topic of each message in FIXED."""
    done = subprocess.run(
        [sys.executable, "-m", "robot_ctl.cli", "recover", str(trial), str(fixed)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == ExitCode.OK, done.stderr
    with open(fixed, "rb") as f:
        return [channel.topic for _, channel, _ in make_reader(f).iter_messages()]


def test_a_killed_recorder_stops_the_robot_and_says_how_to_recover_the_file(tmp_path) -> None:
    """The recording process SIGKILLed mid-trial: the run stops safely with exit 8, says the
    trial file was left unfinished and how to rebuild it, and `recover` gets the trial back."""
    code, out, err, _ = run_killing_child(
        [*RUN_60_S, "--record", str(tmp_path)], b"robot_ctl.sidecar", after_s=3.0
    )
    assert code == ExitCode.DATA, err
    assert "stopped: the telemetry/recording process ended" in err, err
    # Said once, and how it ended in words (review29B 5: "(exit status -9): [Errno 32] Broken
    # pipe", then reason and fix again after "robotctl run:").
    assert "the telemetry/recording process ended (killed by SIGKILL)" in err, err
    assert "Broken pipe" not in err and err.count("any messages it left are above") == 1, err
    (trial,) = tmp_path.glob("*_body45_n4.mcap")
    assert f"trial file {trial} was left unfinished" in err and "robotctl recover" in err, err
    assert "trial recorded to" not in out + err
    topics = recovered_topics(trial, tmp_path / "fixed.mcap")
    assert topics.count("/cmd") > 100, topics.count("/cmd")


def _file_size_limit(limit_bytes: int) -> None:
    """In the child: writes past `limit_bytes` fail with EFBIG, as on a full disk (ENOSPC)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))


def test_a_full_disk_stops_the_robot_and_keeps_what_was_recorded(tmp_path) -> None:
    proc = subprocess.run(
        [
            sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--gait", "body45",
            "--modules", "4", "--hz", "100", "--duration", "60", "--no-telemetry",
            "--record", str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=90,
        preexec_fn=lambda: _file_size_limit(400_000),
        env=bytecode_unwritten(),
    )  # fmt: skip
    assert proc.returncode == ExitCode.DATA, proc.stderr
    (trial,) = tmp_path.glob("*_body45_n4.mcap")
    assert f"the trial recorder failed writing {trial}" in proc.stderr, proc.stderr
    assert "free disk space" in proc.stderr and "robotctl recover" in proc.stderr
    assert "gave no summary" not in proc.stderr  # one explanation, not three
    topics = recovered_topics(trial, tmp_path / "fixed.mcap")
    assert topics.count("/cmd") > 50, topics.count("/cmd")


@pytest.mark.parametrize("simulated", [False, True])
def test_a_mocap_data_port_in_use_refuses_the_run_naming_its_flag(tmp_path, simulated) -> None:
    """The fix names run's own flag: --mocap-data-port, or for the simulated OptiTrack the data
    port of --mocap-sim (it once said '--data-port', and 'make Motive stream to it', which
    unicast does not need)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        mocap = (
            ["--mocap-sim", f"0:{port}"]
            if simulated
            else ["--mocap", "127.0.0.1", "--mocap-data-port", str(port)]
        )
        proc = subprocess.run(
            [
                sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--gait", "body45",
                "--modules", "4", "--cycles", "1", "--no-telemetry", "--record", str(tmp_path),
                *mocap,
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )  # fmt: skip
    assert proc.returncode == ExitCode.USAGE, proc.stderr
    assert f"data port {port} is in use" in proc.stderr, proc.stderr
    if simulated:
        assert "data port in --mocap-sim CMD_PORT:DATA_PORT" in proc.stderr, proc.stderr
        assert "Motive" not in proc.stderr and "--data-port" not in proc.stderr
    else:
        # Unicast asks nothing of Motive: it streams to the port the CONNECT comes from.
        assert "or pass a free --mocap-data-port" in proc.stderr, proc.stderr
        assert "make Motive stream to it" not in proc.stderr
    assert "Traceback" not in proc.stderr
    assert "torque" not in proc.stdout.lower(), proc.stdout
    assert list(tmp_path.glob("*.mcap")) == []


_STOPPED_SUBSCRIBER = """
import sys, threading, time
from robot_ctl.telemetry.session import make_config, open_session
from robot_ctl.errors import UsageError
deadline = time.monotonic() + 30
receiving = threading.Event()
while True:
    try:
        config = make_config(connect=[sys.argv[1]])
        # A small receive buffer: once stopped, the socket fills at once (the kernel's default
        # grows to megabytes, which a short run under load may never fill).
        config.insert_json5("transport/link/tcp/so_rcvbuf", "4096")
        with open_session(config) as session:
            session.declare_subscriber("robotctl/**", lambda sample: receiving.set())
            receiving.wait(30)  # the run sends to this subscriber: stopping it now backs it up
            print("receiving", flush=True)
            time.sleep(120)
    except UsageError:  # the run is not listening yet
        if time.monotonic() > deadline:
            raise
        time.sleep(0.1)
"""


@pytest.mark.slow  # waits out zenoh's reconnects and leases: 10-16 s
def test_a_stuck_subscriber_gives_no_false_mocap_silence_warning(tmp_path) -> None:
    """A remote subscriber that stops reading (here a process stopped with SIGSTOP) holds up
    the run's zenoh close for seconds: that time was once counted as mocap silence ('the mocap
    stream stopped 9 s before the end') although the file's /mocap ran up to the stop."""
    from ports import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [
            sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--gait", "body15",
            "--hz", "50", "--duration", "2", "--record", str(tmp_path),
            "--zenoh-listen", endpoint,
        ],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    subscriber = subprocess.Popen(
        [sys.executable, "-c", _STOPPED_SUBSCRIBER, endpoint],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        assert subscriber.stdout is not None
        assert subscriber.stdout.readline().strip() == "receiving"
        subscriber.send_signal(signal.SIGSTOP)
        started = time.monotonic()
        _, err = proc.communicate(timeout=90)
        held_s = time.monotonic() - started
    finally:
        subscriber.send_signal(signal.SIGCONT)
        subscriber.kill()
        subscriber.wait()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == ExitCode.OK, err
    # The stopped subscriber held the close up until its lease ran out (10 s after the stop) or
    # zenoh's close gave up: the run alone ends about 5 s after the stop.
    assert held_s > 8.0, f"the stopped subscriber held nothing up ({held_s:.1f} s): {err}"
    assert "mocap stream stopped" not in err, f"{err}\n(the run took {held_s:.1f} s)"


def test_a_trial_file_left_open_makes_the_summary_say_exit_8_from_its_first_line() -> None:
    """audit19_trials 3: with the recorder killed during the final write, run printed
    'stopped: completed (exit 0)' on stdout and then exited 8."""
    from robot_ctl.cli.run import unfinished_recording_fails
    from robot_ctl.control.trial import TrialResult

    done = TrialResult(ExitCode.OK, "completed")
    failed = unfinished_recording_fails(done, recording=True, closed=False)
    assert failed.exit_code is ExitCode.DATA
    assert failed.summary_lines()[0] == "stopped: completed (exit 8)"
    assert unfinished_recording_fails(done, recording=True, closed=True) is done
    assert unfinished_recording_fails(done, recording=False, closed=False) is done
    stopped = TrialResult(ExitCode.BUS, "bus fault")  # its own failure is the one to report
    assert unfinished_recording_fails(stopped, recording=True, closed=False) is stopped


@pytest.mark.parametrize("name", ["ax12a.yaml", "telemetry_info.json", "my robot.conf"])
def test_analyze_uses_the_recorded_robot_whatever_its_file_was_called(
    tmp_path: Path, name: str
) -> None:
    """review26R: analyze took the robot config from the first attachment ending in .yaml, so a
    robot saved as my_n4.YAML or .conf fell back to the shipped one (another geometry), and
    one saved as ax12a.yaml (telemetry_info.json: review26H) was overwritten by the run's own
    attachment of that name."""
    from robot_ctl.analysis import analyze_trial
    from robot_ctl.config import default_robot_path
    from robot_ctl.record.reader import open_trial

    shipped = default_robot_path(4).read_text(encoding="utf-8")
    assert "module_length_m: 0.17 " in shipped
    robot = tmp_path / name
    robot.write_text(shipped.replace("module_length_m: 0.17 ", "module_length_m: 0.19 "))
    trials = tmp_path / "trials"
    proc = subprocess.run(
        [
            sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--robot", str(robot),
            "--gait", "body15", "--hz", "50", "--freq", "2", "--cycles", "1", "--no-telemetry",
            "--record", str(trials),
        ],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == ExitCode.OK, proc.stderr
    (path,) = trials.glob("*.mcap")
    with open_trial(path) as trial:
        names = [a.name for a in trial.attachments()]
    stored = name if name == "my robot.conf" else f"robot_{name}"  # not the run's own files
    assert {stored, "ax12a.yaml", "telemetry_info.json"} <= set(names), names
    result = analyze_trial(path)
    assert result.trial.robot.geometry.module_length_m == 0.19, result.notes
    assert result.trial.robot_source == f"attachment {stored}"


def test_state_angles_are_the_joints_in_the_frame_of_the_commands(tmp_path: Path) -> None:
    """review29R 1: /state position_rad was the servo's own angle (tick 512 = 0, direction
    ignored) beside /cmd goal_rad through the robot config: on a calibrated robot a servo
    standing at its goal read 3.5° off it, and a reversed one read with the opposite sign."""
    import numpy as np
    import yaml

    from robot_ctl.cli import main
    from robot_ctl.config import default_robot_path

    config = yaml.safe_load(default_robot_path(4).read_text())
    config["modules"][0]["retract"].update(
        zero_offset_ticks=530, direction=-1, min_ticks=291, max_ticks=769
    )
    config["modules"][1]["body"]["zero_offset_ticks"] = 500
    robot = tmp_path / "calibrated.yaml"
    robot.write_text(yaml.safe_dump(config, sort_keys=False))
    trials = tmp_path / "trials"
    run = ["run", "--sim", "--robot", str(robot), "--gait", "hybrid30_30", "--cycles", "1"]
    assert main([*run, "--freq", "1", "--no-telemetry", "--record", str(trials)]) == 0
    (trial,) = trials.glob("*.mcap")
    goals: dict[int, dict[int, float]] = {}  # tick -> servo -> goal_rad
    read: list[tuple[str, int, int, float, int]] = []  # mode, tick, servo, rad, ticks
    with trial.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/cmd", "/state"]):
            body = json.loads(message.data)
            if channel.topic == "/cmd" and body["mode"] == "gait":
                goals[body["tick"]] = dict(zip(body["ids"], body["goal_rad"], strict=True))
            elif channel.topic == "/state":
                assert body["schema"] == "robotctl.state/2", body["schema"]  # /1: servo frame
                for s in body["servos"]:
                    read.append(
                        (
                            body["mode"],
                            body["tick"],
                            s["id"],
                            s["position_rad"],
                            s["position_ticks"],
                        )
                    )
    at_rest = {servo: (rad, ticks) for mode, _, servo, rad, ticks in read if mode == "ramp_out"}
    assert abs(at_rest[4][0]) < 0.01 and abs(at_rest[4][1] - 500) <= 2, at_rest[4]
    assert abs(at_rest[3][0]) < 0.01 and abs(at_rest[3][1] - 530) <= 2, at_rest[3]
    for servo in (3, 4):  # in the gait each reading follows its goal, sign and all
        gait = [(t, rad) for mode, t, s, rad, _ in read if s == servo and mode == "gait"]
        pairs = [(goals[t][servo], rad) for t, rad in gait if t in goals]
        goal, angle = np.array(pairs).T
        assert np.corrcoef(goal, angle)[0, 1] > 0.9, servo
        assert np.mean(np.abs(angle - goal)) < 0.1, servo
