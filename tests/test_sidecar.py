"""The trial's sidecar process: frames, delivery to zenoh and MCAP, back-pressure and failures.

Every test runs the real `python -m robot_ctl.sidecar` child, a real zenoh session on loopback
and real MCAP files.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st
from ports import free_port

from robot_ctl import messages
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.trial import TrialPlan, TrialRunner
from robot_ctl.errors import ExitCode
from robot_ctl.gait import parse_gait
from robot_ctl.record.reader import open_trial
from robot_ctl.sidecar import RecordSpec, SidecarGone, SidecarLink, SidecarSpec, TelemetrySpec
from robot_ctl.sidecar.framing import FrameError, FrameReader, frame
from robot_ctl.sidecar.link import PIPE_SIZE_BYTES, SidecarError
from robot_ctl.telemetry import keys
from robot_ctl.telemetry.session import make_config, open_session
from sim_backend.loopback import LoopbackBus


def cmd(k: int, pad: int = 0) -> bytes:
    return messages.encode("cmd", {"tick": k, "pad": "x" * pad}, 1000 + k)


def record_spec(path: Path) -> SidecarSpec:
    return SidecarSpec(record=RecordSpec(str(path), {"test": "sidecar"}, {"a.yaml": b"a: 1\n"}))


def recorded(path: Path, topic: str = "/cmd") -> list[bytes]:
    with open_trial(path) as trial:
        return [m.payload for m in trial.iter_messages([topic])]


@given(
    st.lists(st.tuples(st.sampled_from(messages.KINDS), st.binary(max_size=300)), max_size=20),
    st.lists(st.integers(min_value=1, max_value=97), min_size=1, max_size=10),
)
@settings(max_examples=150, deadline=None)
def test_frames_reassemble_however_the_stream_is_cut(items, cuts) -> None:
    stream = b"".join(frame(kind, payload, 7 * i) for i, (kind, payload) in enumerate(items))
    reader = FrameReader()
    got = []
    pos, k = 0, 0
    while pos < len(stream):
        step = cuts[k % len(cuts)]
        got += list(reader.feed(stream[pos : pos + step]))
        pos, k = pos + step, k + 1
    assert [(messages.KINDS[c], p) for c, _, p in got] == items
    assert [t for _, t, _ in got] == [7 * i for i in range(len(items))]
    assert reader.pending_bytes == 0


def test_a_stream_that_is_not_frames_is_refused() -> None:
    with pytest.raises(FrameError, match="unknown frame kind code 77"):
        list(FrameReader().feed(bytes([77]) + bytes(12)))


def test_messages_reach_zenoh_and_the_trial_file_byte_identical(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "t.mcap"
    spec = SidecarSpec(
        telemetry=TelemetrySpec("sc", '{"robot":"sc"}', listen=[endpoint]),
        record=RecordSpec(str(path), {"test": "sidecar"}, {"a.yaml": b"a: 1\n"}),
    )
    got: queue.SimpleQueue[tuple[bytes, float]] = queue.SimpleQueue()
    alive: queue.SimpleQueue[bool] = queue.SimpleQueue()
    payloads = [cmd(k) for k in range(300)]
    with SidecarLink(spec) as link, open_session(make_config(connect=[endpoint])) as viewer:
        viewer.declare_subscriber(
            keys.data_pattern("sc"), lambda s: got.put((s.payload.to_bytes(), time.monotonic()))
        )
        viewer.liveliness().declare_subscriber(
            keys.alive_pattern(), lambda s: alive.put(s.kind == zenoh.SampleKind.PUT), history=True
        )
        assert alive.get(timeout=10) is True
        time.sleep(0.3)  # the subscriber's declaration reaches the sidecar
        sent_at = []
        for k, payload in enumerate(payloads):
            sent_at.append(time.monotonic())
            link.send("cmd", payload, 1000 + k)
            time.sleep(0.001)
        link.flush()  # the loop's next tick would; here nothing follows
        arrivals = [got.get(timeout=10) for _ in payloads]
        link.close()
        received = [payload for payload, _ in arrivals]
        delays = sorted(t - t0 for (_, t), t0 in zip(arrivals, sent_at, strict=True))
        assert alive.get(timeout=10) is False
    assert received == payloads
    # Batched every 10 ms: a message reaches the viewer within the interval plus transport.
    assert delays[len(delays) // 2] < 0.05 and delays[-1] < 0.5, f"delays {delays[::30]}"
    assert recorded(path) == payloads
    assert link.summary is not None
    assert link.summary["messages"] == {"cmd": 300}
    assert link.summary["telemetry"] == {"published": 300, "dropped": 0, "put_errors": 0}


def test_a_stalled_sidecar_never_blocks_the_loop_and_loses_nothing(tmp_path: Path) -> None:
    """The sidecar is stopped (SIGSTOP) while 16 MiB of messages are sent: every send returns at
    once, the backlog waits in the link, and after SIGCONT every message is in the file."""
    path = tmp_path / "t.mcap"
    link = SidecarLink(record_spec(path)).start()
    pid = link.ready["ready"]["pid"]
    payloads = [cmd(k, pad=1000) for k in range(16_000)]
    os.kill(pid, signal.SIGSTOP)
    try:
        slowest = 0.0
        for k, payload in enumerate(payloads):
            t0 = time.perf_counter()
            link.send("cmd", payload, 1000 + k)
            slowest = max(slowest, time.perf_counter() - t0)
        backlog = link.pending_bytes
    finally:
        os.kill(pid, signal.SIGCONT)
    summary = link.close()
    assert backlog > 16_000_000 - PIPE_SIZE_BYTES, f"backlog {backlog} B"
    assert slowest < 0.05, f"a send took {slowest * 1e3:.1f} ms"
    assert summary is not None and summary["record"]["written"] == 16_000
    assert recorded(path) == payloads


def test_a_sidecar_that_falls_too_far_behind_stops_the_trial(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    link = SidecarLink(record_spec(path), max_pending_bytes=2_000_000).start()
    pid = link.ready["ready"]["pid"]
    os.kill(pid, signal.SIGSTOP)
    try:
        with pytest.raises(SidecarGone, match="fell 1 MiB behind") as err:
            for k in range(10_000):
                link.send("cmd", cmd(k, pad=1000), k)
        assert err.value.exit_code is ExitCode.DATA
        accepted = link.sent
        link.send("cmd", cmd(0), 0)  # after the failure: dropped, no second raise
        assert link.lost == 1
    finally:
        os.kill(pid, signal.SIGCONT)
        link.close()
    # audit20_corereview 9: the megabytes it was behind were thrown away; they are handed over
    # at the close (the robot has stopped), so the file holds everything up to the failure.
    assert len(recorded(path)) == accepted and link.lost == 1


SLOW_RECORDER = """
from robot_ctl.record import writer
_init = writer.TrialRecorder.__init__
def _small_queue(self, *args, **kwargs):
    kwargs["queue_size"] = 2
    _init(self, *args, **kwargs)
writer.TrialRecorder.__init__ = _small_queue
"""


def test_a_recorder_that_falls_behind_ends_its_file_with_the_reason(tmp_path, monkeypatch) -> None:
    """A disk too slow for the trial (stood in for by a two-message recorder queue in the child,
    through its sitecustomize): the trial stops with exit 8, and the file it closes says that
    the trial did not end normally; it had read as a complete trial."""
    from robot_ctl.record.info import trial_info

    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(SLOW_RECORDER)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]))
    path = tmp_path / "t.mcap"
    link = SidecarLink(record_spec(path)).start()
    start = messages.encode("event", {"kind": "start", "reason": "trial start", "detail": {}}, 1)
    link.send("event", start, 1)
    with pytest.raises(SidecarGone, match="fell behind") as err:
        for k in range(200_000):
            link.send("cmd", cmd(k, pad=200), 1000 + k)
    assert err.value.exit_code is ExitCode.DATA
    link.close()
    info = trial_info(path)
    assert info["abort"] is not None and "fell behind" in info["abort"]["reason"], info


def test_ctrl_c_does_not_stop_the_sidecar_the_end_of_the_stream_does(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    with SidecarLink(record_spec(path)) as link:
        os.kill(link.ready["ready"]["pid"], signal.SIGINT)
        os.kill(link.ready["ready"]["pid"], signal.SIGTERM)
        time.sleep(0.2)
        for k in range(50):
            link.send("cmd", cmd(k), k)
    assert link.gone is None
    assert len(recorded(path)) == 50


def test_startup_errors_come_back_with_their_exit_code(tmp_path: Path) -> None:
    bad = tmp_path / "zenoh.json5"
    bad.write_text("{ this is not json5 ")
    spec = SidecarSpec(telemetry=TelemetrySpec("sc", "{}", config_file=str(bad)))
    with pytest.raises(SidecarError) as err:
        SidecarLink(spec).start()
    assert err.value.exit_code is ExitCode.CONFIG
    assert str(bad) in err.value.message


def test_a_dead_sidecar_stops_the_trial_safely_with_torque_off(tmp_path: Path) -> None:
    """The recorder's process is killed mid-trial: the trial ramps to rest, turns torque off and
    ends with exit code 8 (DATA); the file up to the kill is recoverable."""
    robot = load_robot(default_robot_path(4))
    plan = TrialPlan(
        robot=robot, gait=parse_gait("body30"), hz=100.0, freq_hz=1.0, duration_s=20.0,
        ramp_speed_rad_s=3.0, max_bus_failures=50, overrun_limit=1000,
    )  # fmt: skip
    link = SidecarLink(record_spec(tmp_path / "t.mcap")).start()
    sent = []

    def sink(kind: str, payload: bytes, t_ns: int) -> None:
        sent.append(json.loads(payload))
        link.send(kind, payload, t_ns)
        if len(sent) == 150:
            os.kill(link.ready["ready"]["pid"], signal.SIGKILL)
            time.sleep(0.2)

    bus = LoopbackBus(ids=robot.all_servo_ids())
    with bus:
        result = TrialRunner(bus, plan, sink).run()
        torque = [bus.read(i, "torque_enable") for i in robot.all_servo_ids()]
    link.close()
    assert result.exit_code is ExitCode.DATA, result.summary_lines()
    assert "telemetry/recording process ended" in result.reason
    assert torque == [0] * len(torque)
    cmds = [m for m in sent if m["schema"].startswith("robotctl.cmd")]
    assert cmds[-1]["mode"] == "ramp_out"
    assert cmds[-1]["goal_rad"] == pytest.approx([0.0] * len(cmds[-1]["goal_rad"]), abs=1e-9)
    assert result.elapsed_s < 10


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
@pytest.mark.parametrize("telemetry", [False, True])
def test_the_sidecar_keeps_off_the_loop_cpu(tmp_path: Path, telemetry: bool) -> None:
    """Every thread, the telemetry publisher's too: it resets itself to normal scheduling, which
    put it back on the loop's CPU (review23a 2)."""
    from robot_ctl.control.realtime import default_loop_cpus

    spec = record_spec(tmp_path / "t.mcap")
    if telemetry:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        spec = SidecarSpec(
            record=spec.record, telemetry=TelemetrySpec("sc", "{}", listen=[endpoint])
        )
    on_loop: dict[int, set[int]] = {}
    with SidecarLink(spec) as link:
        pid = link.ready["ready"]["pid"]
        deadline = time.monotonic() + (1.0 if telemetry else 0.0)
        while not on_loop:  # the publisher's thread resets itself a moment after it starts
            threads = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
            assert len(threads) > 1  # the recorder's thread too
            for tid in threads:
                with contextlib.suppress(OSError):  # a thread that ended meanwhile
                    if os.sched_getaffinity(tid) & default_loop_cpus():
                        on_loop[tid] = os.sched_getaffinity(tid)
            if time.monotonic() > deadline:
                break
            time.sleep(0.05)
    assert not on_loop, f"threads allowed on the loop CPU {sorted(default_loop_cpus())}: {on_loop}"


@pytest.fixture
def full_disk(tmp_path: Path):
    """A 64 KiB tmpfs (needs root; skipped otherwise), unmounted afterwards."""
    mount = tmp_path / "small"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mount)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_recorder_that_cannot_write_stops_the_trial_with_its_reason(full_disk: Path) -> None:
    """The disk fills mid-trial: the next send raises SidecarGone with the recorder's own error
    (not a silent drop), and the sidecar has closed the file."""
    link = SidecarLink(record_spec(full_disk / "t.mcap")).start()
    rng = np.random.default_rng(1)
    with pytest.raises(SidecarGone, match=r"recorder failed writing .*No space left") as err:
        for k in range(2000):  # incompressible payloads: 64 KiB fill within ~20 messages
            payload = messages.encode("cmd", {"tick": k, "pad": rng.bytes(3000).hex()}, k)
            link.send("event" if k % 10 == 0 else "cmd", payload, k)  # events flush at once
            time.sleep(0.002)
    assert err.value.exit_code is ExitCode.DATA
    assert "free disk space" in err.value.fix
    link.close()


def test_the_sidecar_runs_this_robot_ctl_whatever_the_working_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """review25A: `python -m robot_ctl.sidecar` put the working directory first on sys.path, so
    a run started beside another checkout (any directory holding a `robot_ctl/`) recorded with
    that checkout's code."""
    other = tmp_path / "robot_ctl"
    other.mkdir()
    (other / "__init__.py").write_text('raise ImportError("another checkout")\n', "utf-8")
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "trial.mcap"
    link = SidecarLink(SidecarSpec(record=RecordSpec(str(path), {"gait": "body30"}, {}))).start()
    link.send("event", messages.encode("event", {"kind": "start", "reason": "x"}), 1)
    assert link.close() is not None
    with open_trial(path) as trial:
        first = next(iter(trial.iter_messages()))
    assert first.topic == "/event" and json.loads(first.payload)["kind"] == "start"
