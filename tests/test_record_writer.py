"""TrialRecorder: files that plain mcap reads, non-blocking bounded queue, flushes, metadata."""

from __future__ import annotations

import json
import math
import os
import signal
import time
from datetime import UTC, datetime
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from robot_ctl import messages
from robot_ctl.errors import DataError
from robot_ctl.record import TrialRecorder, default_trial_path, foxglove_markers_payload
from robot_ctl.record.foxglove import decode_markers_payload
from robot_ctl.record.writer import RECORDER_KINDS, TOPICS, decode_raw_mocap

T0 = 1_000_000_000_000


def cmd(tick: int) -> bytes:
    return messages.encode(
        "cmd",
        {
            "tick": tick,
            "phase": 0.01 * tick,
            "cycle": 0.01 * tick / (2 * math.pi),
            "ids": [1, 2, 3],
            "goal_rad": [0.1, -0.2, 0.3],
            "goal_ticks": [530, 473, 570],
        },
        T0 + tick * 5_000_000,
    )


def mocap_frame(frame: int) -> dict:
    return {
        "frame_number": frame,
        "timestamp": frame / 360,
        "labeled_markers": [
            {"id": i, "pos": [0.1 * i, 0.02, -0.5 + frame * 1e-4]} for i in range(4)
        ],
        "t_ns": T0 + frame * 2_777_778,
    }


def test_finished_file_reads_back_with_plain_mcap_reader(tmp_path: Path) -> None:
    path = tmp_path / "trial.mcap"
    sent: dict[str, list[bytes]] = {spec.topic: [] for spec in TOPICS}
    meta = {"gait": "body60", "robot": "n4", "gait_params": {"freq_hz": 0.5}, "mu": 0.3}
    with TrialRecorder(path, meta, {"robot_n4.yaml": b"modules: 4\n"}) as rec:
        for tick in range(50):
            payload = cmd(tick)
            assert rec.log("cmd", payload, T0 + tick * 5_000_000)
            sent["/cmd"].append(payload)
        for frame in range(90):
            message = mocap_frame(frame)
            t_ns = message.pop("t_ns")  # as the ingest passes it: the time apart
            payload = messages.encode("mocap", message, t_ns)
            assert rec.log_mocap(payload, message, t_ns)
            sent["/mocap"].append(payload)
            sent["/markers"].append(foxglove_markers_payload({**message, "t_ns": t_ns}))
            datagram = bytes([7, 0, frame % 256, 1]) * 20
            assert rec.log_raw_mocap(datagram, t_ns + 1000, ("127.0.0.1", 1511))
        event = messages.encode("event", {"kind": "stop", "reason": "end of trial"}, T0 + 10**9)
        rec.log("event", event, T0 + 10**9)
        sent["/event"].append(event)
    assert rec.error is None
    assert rec.written == 50 + 3 * 90 + 1

    with open(path, "rb") as stream:
        reader = make_reader(stream)
        got: dict[str, list[bytes]] = {spec.topic: [] for spec in TOPICS}
        raw: list[bytes] = []
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json"
            assert schema is not None and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["type"] == "object"
            if channel.topic == "/mocap/raw":
                raw.append(message.data)
            else:
                got[channel.topic].append(message.data)
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
    for topic in ("/cmd", "/mocap", "/markers", "/event"):
        assert got[topic] == sent[topic], topic
    # Each point cloud is stamped with its frame's time (audit18_mocap 3: every stamp was 0).
    stamp = json.loads(got["/markers"][7])["timestamp"]
    assert stamp["sec"] * 10**9 + stamp["nsec"] == mocap_frame(7)["t_ns"]
    assert len(raw) == 90
    datagram, receive_ns, source = decode_raw_mocap(raw[3])
    assert datagram == bytes([7, 0, 3, 1]) * 20
    assert receive_ns == mocap_frame(3)["t_ns"] + 1000
    assert source == ("127.0.0.1", 1511)

    schema_names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schema_names["/markers"] == "foxglove.PointCloud"
    assert schema_names["/cmd"] == "robotctl.cmd"
    assert summary.statistics.message_start_time == T0
    trial = metadata["trial"]
    assert trial["gait"] == "body60" and trial["robot"] == "n4"
    assert json.loads(trial["gait_params"]) == {"freq_hz": 0.5}
    assert trial["mu"] == "0.3"
    assert int(trial["start_wall_ns"]) > 0 and trial["host"] and trial["software_version"]
    assert metadata["trial_end"]["written"] == str(rec.written)
    assert [a.name for a in attachments] == ["robot_n4.yaml"]
    assert attachments[0].media_type == "application/yaml"
    assert attachments[0].data == b"modules: 4\n"


def test_log_never_blocks_and_counts_drops_when_the_queue_is_full(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path / "t.mcap", {"gait": "g"}, queue_size=10)
    # Before start() nothing drains the queue: the bound is hit deterministically.
    results = [rec.log("mocap", b'{"frame_number":1}', T0 + i) for i in range(15)]
    assert results == [True] * 10 + [False] * 5
    assert rec.dropped["mocap"] == 5 and rec.dropped["cmd"] == 0
    assert set(rec.dropped) == set(RECORDER_KINDS)
    rec.start()
    rec.close()
    assert rec.written == 10
    assert not rec.log("cmd", b"{}", T0)
    assert rec.dropped["cmd"] == 1


def test_log_rejects_programming_errors(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path / "t.mcap", {})
    with pytest.raises(ValueError, match="unknown recorder kind"):
        rec.log("cmds", b"{}", T0)
    with pytest.raises(ValueError, match="bytes"):
        rec.log("cmd", "{}", T0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="uint64"):
        rec.log("cmd", b"{}", -1)


def test_close_is_idempotent_and_metadata_added_late_is_written(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    rec = TrialRecorder(path, {"gait": "g"})
    rec.start()
    rec.add_metadata("natnet", {"version": "3.0.0.0", "clock_hz": 3312787})
    rec.log("cmd", cmd(0), T0)
    rec.close()
    rec.close()
    with open(path, "rb") as stream:
        metadata = {m.name: m.metadata for m in make_reader(stream).iter_metadata()}
    assert metadata["natnet"] == {"version": "3.0.0.0", "clock_hz": "3312787"}


def test_close_from_a_signal_handler_finishes_the_file(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    rec = TrialRecorder(path, {"gait": "g"}, queue_size=64)
    rec.start()
    previous = signal.signal(signal.SIGUSR1, lambda *_: rec.close())
    accepted = []
    try:
        for tick in range(5000):
            if tick == 2000:
                os.kill(os.getpid(), signal.SIGUSR1)
            accepted.append(rec.log("cmd", cmd(tick), T0 + tick))
    finally:
        signal.signal(signal.SIGUSR1, previous)
    assert not any(accepted[2100:])
    assert rec.written == sum(accepted)
    assert rec.written + rec.dropped["cmd"] == 5000
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert sum(1 for _ in reader.iter_messages()) == rec.written
        end = {m.name: m.metadata for m in reader.iter_metadata()}["trial_end"]
    assert int(end["written"]) == rec.written


def test_refuses_to_overwrite_and_names_the_fix(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(DataError, match="already exists") as err:
        TrialRecorder(path, {}).start()
    assert err.value.fix
    assert path.read_bytes() == b"precious"
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(DataError, match="cannot create"):
        TrialRecorder(blocker / "t.mcap", {}).start()


def test_flushes_complete_chunks_while_running(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    rec = TrialRecorder(path, {"gait": "g"}, flush_interval_s=0.05)
    rec.start()
    try:
        for tick in range(20):
            rec.log("cmd", cmd(tick), T0 + tick * 5_000_000)
        deadline = time.monotonic() + 2.0
        count = 0
        while time.monotonic() < deadline:
            with open(path, "rb") as stream:
                count = 0
                try:
                    for record in StreamReader(stream).records:
                        count += isinstance(record, Message)
                except Exception:  # the open file has no footer yet: its tail is cut
                    pass
            if count == 20:
                break
            time.sleep(0.02)
        assert count == 20
    finally:
        rec.close()


def test_default_trial_path_names_and_never_reuses(tmp_path: Path) -> None:
    when = datetime(2024, 5, 6, 7, 8, 9, tzinfo=UTC)
    first = default_trial_path(tmp_path, "body60/legs 0.5", 6, when)
    assert first == tmp_path / "20240506T070809Z_body60-legs-0.5_n6.mcap"
    first.write_bytes(b"")
    second = default_trial_path(tmp_path, "body60/legs 0.5", 6, when)
    assert second.name == "20240506T070809Z_body60-legs-0.5_n6_2.mcap"
    # A dangling symlink under the name: the exclusive create would refuse it as existing.
    os.symlink(tmp_path / "nowhere", second)
    third = default_trial_path(tmp_path, "body60/legs 0.5", 6, when)
    assert third.name == "20240506T070809Z_body60-legs-0.5_n6_3.mcap"


def test_markers_payload_is_a_foxglove_point_cloud() -> None:
    message = mocap_frame(7)
    message["labeled_markers"].append({"id": 99, "pos": [float("nan"), 0.0, 0.0]})
    message["labeled_markers"].append({"id": 98})
    payload = json.loads(foxglove_markers_payload(message))
    assert payload["timestamp"] == {
        "sec": message["t_ns"] // 10**9,
        "nsec": message["t_ns"] % 10**9,
    }
    assert payload["point_stride"] == 12
    assert [f["name"] for f in payload["fields"]] == ["x", "y", "z"]
    points = decode_markers_payload(foxglove_markers_payload(message))
    assert len(points) == 4
    for point, marker in zip(points, message["labeled_markers"][:4], strict=True):
        assert point == pytest.approx(marker["pos"], abs=1e-6)


def test_a_long_gait_name_still_makes_a_valid_file_name(tmp_path: Path) -> None:
    path = default_trial_path(tmp_path, "g" * 300, 6)
    path.write_bytes(b"")  # the OS accepts it (255-byte name limit)
    assert path.exists() and len(path.name) < 120


def test_a_file_still_being_recorded_is_told_apart_from_a_cut_one(tmp_path: Path) -> None:
    """audit18_analysis 10: `analyze`/`info` on a trial that a run was still writing said "the
    recording was killed before it finished" and suggested `recover`."""
    from robot_ctl.errors import UsageError
    from robot_ctl.record.info import trial_info
    from robot_ctl.record.recover import recover_trial

    path = tmp_path / "live.mcap"
    with TrialRecorder(path, {"gait": "body60"}) as rec:
        rec.log("cmd", cmd(0), T0)
        time.sleep(0.2)  # the writer thread has written the header
        with pytest.raises(DataError, match="still being recorded") as caught:
            trial_info(path)
        assert "do not recover" in caught.value.fix
        with pytest.raises(UsageError, match="still being recorded"):
            recover_trial(path, tmp_path / "fixed.mcap")
    assert "/cmd" in trial_info(path)["topics"]  # finished: readable
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-100])  # no writer holds it: cut, as before
    with pytest.raises(DataError, match="killed before it finished"):
        trial_info(cut)
