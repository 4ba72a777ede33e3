"""Replay: a recorded trial republished on zenoh (loopback) arrives byte-identical, in order."""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from cmd_messages import one_servo_cmd
from mcap.reader import make_reader
from ports import free_port

from robot_ctl import messages
from robot_ctl.cli import main
from robot_ctl.errors import DataError, ExitCode, UsageError
from robot_ctl.record import TrialRecorder
from robot_ctl.record.replay import parse_rate, replay_trial
from robot_ctl.telemetry.session import make_config

T0 = 5_000_000_000_000


def _record(
    path: Path,
    span_s: float = 0.25,
    robot: str | None = "n4",
    attachments: dict[str, bytes] | None = None,
    chunk_size: int | None = None,
) -> list[tuple[str, bytes]]:
    """A trial of interleaved cmd (200 Hz), mocap (360 Hz) and one event; returns (topic, payload)
    in time order."""
    items: list[tuple[int, str, bytes]] = []
    for tick in range(int(span_s * 200)):
        t = T0 + tick * 5_000_000
        items.append((t, "cmd", one_servo_cmd(tick, t)))
    for frame in range(int(span_s * 360)):
        t = T0 + frame * 2_777_778 + 1
        body = {"frame_number": frame, "labeled_markers": [{"id": 1, "pos": [0.0, 0.1, 0.2]}]}
        items.append((t, "mocap", messages.encode("mocap", body, t)))
    items.append(
        (T0 + 3, "event", messages.encode("event", {"kind": "start", "reason": "x"}, T0 + 3))
    )
    meta = {"gait": "body60"} if robot is None else {"gait": "body60", "robot": robot}
    sized = {} if chunk_size is None else {"chunk_size": chunk_size}
    with TrialRecorder(path, meta, attachments or {}, **sized) as rec:
        for t, kind, payload in items:  # logged out of time order on purpose
            rec.log(kind, payload, t)
        rec.log("mocap/raw", b'{"size":0}', T0 + 4)
    items.sort(key=lambda item: item[0])
    return [(f"robotctl/n4/{kind}", payload) for _, kind, payload in items]


class _Subscriber:
    def __init__(self, session: zenoh.Session, pattern: str) -> None:
        self.received: list[tuple[str, bytes, int]] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(pattern, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.received.append(
                (str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns())
            )

    def wait_for(self, count: int, timeout_s: float = 5.0) -> list[tuple[str, bytes, int]]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and len(self.received) < count:
            time.sleep(0.01)
        with self._lock:
            return list(self.received)


@pytest.fixture
def listener() -> Iterator[tuple[zenoh.Session, str]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(make_config(listen=[endpoint], connect=[]))
    try:
        yield session, endpoint
    finally:
        session.close()


@pytest.fixture
def replayer(listener: tuple[zenoh.Session, str]) -> Iterator[zenoh.Session]:
    session = zenoh.open(make_config(listen=[], connect=[listener[1]]))
    try:
        yield session
    finally:
        session.close()


def test_replay_delivers_the_same_payloads_in_the_same_order(
    tmp_path: Path, listener: tuple[zenoh.Session, str], replayer: zenoh.Session
) -> None:
    trial = tmp_path / "t.mcap"
    expected = _record(trial)
    subscriber = _Subscriber(listener[0], "robotctl/n4/**")
    report = replay_trial(trial, replayer, rate=None, wait_for_subscriber_s=5.0)
    assert report.subscriber_found and report.messages == len(expected)
    got = subscriber.wait_for(len(expected))
    assert [(key, payload) for key, payload, _ in got] == expected  # /mocap/raw not by default


def test_a_damaged_chunk_part_way_says_how_much_was_replayed_before_it(
    tmp_path: Path, replayer: zenoh.Session
) -> None:
    """audit19_trials 4: the replay stopped at a corrupt chunk without saying that the part
    before it had already gone out live."""
    trial = tmp_path / "t.mcap"
    _record(trial, span_s=2.0, chunk_size=4096)
    with open(trial, "rb") as stream:
        chunks = list(make_reader(stream).get_summary().chunk_indexes)
    victim = chunks[len(chunks) // 2]
    data = bytearray(trial.read_bytes())
    # The LZ4 frame's magic, after the chunk's opcode, length, times, size, CRC, "lz4" and the
    # records' length (1+8+8+8+8+4+4+3+8 bytes): a flipped byte inside the compressed data may
    # decompress to other bytes without an error.
    frame = victim.chunk_start_offset + 52
    assert data[frame : frame + 4] == b"\x04\x22\x4d\x18", data[frame : frame + 4]
    data[frame : frame + 4] = b"\0\0\0\0"
    trial.write_bytes(bytes(data))
    with pytest.raises(DataError, match="has a corrupt chunk") as err:
        replay_trial(trial, replayer, rate=None)
    sent = re.search(
        r"after (\d+) messages \(([\d.]+) s of the trial\) had been published", err.value.message
    )
    assert sent is not None, err.value.message
    assert int(sent.group(1)) > 0 and 0.0 < float(sent.group(2)) < 2.0
    assert "robotctl recover" in err.value.fix


def _replay_asking_info(
    trial: Path, listener: zenoh.Session, replayer: zenoh.Session
) -> tuple[dict, _Subscriber, dict[str, object]]:
    """Replay `trial`'s cmd at rate 1 in a thread and ask its `info` once the first message came:
    (the info answer, the cmd subscriber, {"report": ReplayReport} once the replay is done)."""
    subscriber = _Subscriber(listener, "robotctl/n4/cmd")
    result: dict[str, object] = {}
    worker = threading.Thread(
        target=lambda: result.update(
            report=replay_trial(trial, replayer, rate=1.0, topics=["cmd"], wait_for_subscriber_s=5)
        )
    )
    worker.start()
    try:
        subscriber.wait_for(1)
        replies = list(listener.get("robotctl/n4/info", timeout=2.0))
    finally:
        worker.join(10)
    return json.loads(replies[0].ok.payload.to_bytes()), subscriber, result


def test_replay_keeps_the_original_timing_and_answers_info(
    tmp_path: Path, listener: tuple[zenoh.Session, str], replayer: zenoh.Session
) -> None:
    trial = tmp_path / "t.mcap"
    expected = _record(trial, span_s=0.4)
    info, subscriber, result = _replay_asking_info(trial, listener[0], replayer)
    assert info["gait"] == "body60" and info["replay_of"] == "t.mcap"
    got = subscriber.wait_for(80)
    assert [p for _, p, _ in got] == [p for k, p in expected if k.endswith("/cmd")]
    span_s = (got[-1][2] - got[0][2]) / 1e9
    assert span_s == pytest.approx(79 * 0.005, abs=0.05)
    report = result["report"]
    assert report.lateness_max_us < 50_000  # type: ignore[attr-defined]


def test_replay_answers_info_as_the_live_run_did(
    tmp_path: Path, listener: tuple[zenoh.Session, str], replayer: zenoh.Session
) -> None:
    """Once the trial metadata, all strings ("hz":"100.0") and no gait_params: scripts reading
    `info` broke on a replay."""
    live = messages.encode("info", {"robot": "n4", "hz": 100.0, "gait_params": {"xi": 1.0}})
    trial = tmp_path / "t.mcap"
    _record(trial, span_s=0.4, attachments={"telemetry_info.json": live})
    info, _, _ = _replay_asking_info(trial, listener[0], replayer)
    assert info == {**json.loads(live), "replay_of": "t.mcap"}
    assert info["hz"] == 100.0 and info["gait_params"] == {"xi": 1.0}


def test_replay_command_over_zenoh_connect(
    tmp_path: Path, listener: tuple[zenoh.Session, str], capsys: pytest.CaptureFixture
) -> None:
    trial = tmp_path / "t.mcap"
    expected = _record(trial, span_s=0.05)
    subscriber = _Subscriber(listener[0], "robotctl/**")
    argv = ["replay", str(trial), "--rate", "max", "--topics", "/mocap", "mocap/raw"]
    argv += ["--zenoh-connect", listener[1], "--json"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    mocap = [p for k, p in expected if k.endswith("/mocap")]
    assert report["by_topic"] == {"/mocap": len(mocap), "/mocap/raw": 1}
    got = subscriber.wait_for(len(mocap) + 1)
    assert [p for k, p, _ in got if k == "robotctl/n4/mocap"] == mocap
    assert [k for k, _, _ in got if k.endswith("raw")] == ["robotctl/n4/mocap/raw"]


def test_replay_rejects_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert parse_rate("max") is None and parse_rate("2") == 2.0
    for bad in ("0", "-1", "fast", "inf"):
        with pytest.raises(UsageError):
            parse_rate(bad)
    trial = tmp_path / "t.mcap"
    _record(trial, span_s=0.02, robot=None)
    session = zenoh.open(make_config(listen=[], connect=[]))
    try:
        with pytest.raises(DataError, match="names no robot"):
            replay_trial(trial, session, rate=None)
        with pytest.raises(UsageError, match="not in this trial"):
            replay_trial(trial, session, rate=None, robot="n4", topics=["/nope"])
    finally:
        session.close()
    assert main(["replay", str(tmp_path / "missing.mcap")]) == 8
    assert "does not exist" in capsys.readouterr().err


def test_replay_waits_for_a_subscriber_that_arrives_late(
    tmp_path: Path, listener: tuple[zenoh.Session, str], replayer: zenoh.Session
) -> None:
    trial = tmp_path / "t.mcap"
    expected = _record(trial, span_s=0.05)
    result: dict[str, object] = {}
    worker = threading.Thread(
        target=lambda: result.update(
            report=replay_trial(trial, replayer, rate=None, wait_for_subscriber_s=10.0)
        )
    )
    worker.start()
    time.sleep(0.6)
    assert worker.is_alive() and "report" not in result  # still waiting: nothing sent yet
    subscriber = _Subscriber(listener[0], "robotctl/n4/**")
    worker.join(10)
    report = result["report"]
    assert report.subscriber_found  # type: ignore[attr-defined]
    assert 0.5 < report.waited_for_subscriber_s < 9.0  # type: ignore[attr-defined]
    got = subscriber.wait_for(len(expected))
    assert [(key, payload) for key, payload, _ in got] == expected  # none lost to the wait


def test_replay_without_a_subscriber_waits_the_given_time_and_says_so(
    tmp_path: Path, listener: tuple[zenoh.Session, str], capsys: pytest.CaptureFixture
) -> None:
    trial = tmp_path / "t.mcap"
    _record(trial, span_s=0.05)
    argv = ["replay", str(trial), "--rate", "max", "--wait-subscriber", "0.5"]
    began = time.monotonic()
    assert main([*argv, "--zenoh-connect", listener[1]]) == 0
    assert time.monotonic() - began >= 0.5
    assert "; no subscriber was seen" in capsys.readouterr().out
    assert main([*argv, "--zenoh-connect", listener[1], "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["subscriber_found"] is False
    assert report["waited_for_subscriber_s"] == pytest.approx(0.5, abs=0.3)


def test_replay_beside_the_live_robot_of_its_name_is_refused(
    tmp_path: Path,
    listener: tuple[zenoh.Session, str],
    replayer: zenoh.Session,
    capsys: pytest.CaptureFixture,
) -> None:
    """A replay of n4 while n4 runs would merge both into one monitor view. The command says
    nothing of replaying before it is refused (audit17_tools: it printed "replaying ...")."""
    from robot_ctl.telemetry.publisher import TelemetryPublisher

    trial = tmp_path / "t.mcap"
    _record(trial)
    with TelemetryPublisher(listener[0], "n4", b"{}"):
        with pytest.raises(UsageError, match="robot 'n4' is already live"):
            replay_trial(trial, replayer, rate=None)
        capsys.readouterr()
        argv = ["replay", str(trial), "--rate", "max", "--zenoh-connect", listener[1]]
        assert main(argv) == ExitCode.USAGE
        err = capsys.readouterr().err
        assert "already live" in err and "replaying" not in err
        report = replay_trial(trial, replayer, rate=None, robot="n4-replay")
    assert report.messages > 0


def test_a_foreign_file_with_robotctl_topic_names_is_not_replayed(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Audit 16: an MCAP from another tool whose topics are named /cmd /state ... and whose
    metadata names a robot was replayed (exit 0): its payloads went out as a live run's."""
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        schema = writer.register_schema("acme.Foo", "jsonschema", b"{}")
        channel = writer.register_channel("/cmd", "json", schema)
        for k in range(10):
            writer.add_message(channel, 10**9 + k * 10**7, b'{"x": 1}', 10**9 + k * 10**7)
        writer.add_metadata("trial", {"robot": "x"})
        writer.finish()
    assert main(["replay", str(path), "--rate", "max", "--wait-subscriber", "0"]) == 8
    err = capsys.readouterr().err
    assert "is not a robotctl trial" in err and "/cmd: acme.Foo" in err, err
