"""`robotctl info`: counts, rates, gait, mocap frame drops and time gaps, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cmd_messages import one_servo_cmd

from robot_ctl import messages
from robot_ctl.cli import main
from robot_ctl.errors import DataError
from robot_ctl.record import TrialRecorder
from robot_ctl.record.info import frame_number_accounting, trial_info
from robot_ctl.record.writer import encode_raw_mocap

T0 = 2_000_000_000_000
FRAME_NS = 2_777_778  # 360 FPS


def _trial(path: Path) -> None:
    """2 s of 200 Hz cmd; 360 FPS mocap with frames 100–104 missing and a 50 ms stall at 1 s."""
    meta = {
        "gait": "body60",
        "robot": "n6",
        "surface": "felt",
        "mu": 0.31,
        "gait_params": {"freq_hz": 0.5},
    }
    with TrialRecorder(path, meta, {"robot_n6.yaml": b"modules: 6\n"}) as rec:
        for tick in range(401):
            t = T0 + tick * 5_000_000
            rec.log("cmd", one_servo_cmd(tick, t), t)
        t = T0
        for frame in range(720):
            t += FRAME_NS
            if frame == 360:
                t += 50_000_000
            if 100 <= frame < 105:
                continue
            body = {"frame_number": 7000 + frame, "labeled_markers": []}
            rec.log("mocap", messages.encode("mocap", body, t), t)


def test_info_reports_counts_rates_drops_and_gaps(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    _trial(path)
    info = trial_info(path)
    assert info["finished"] and not info["recovered"]
    assert info["gait"] == "body60" and info["robot"] == "n6"
    assert info["metadata"]["gait_params"] == {"freq_hz": 0.5}
    assert info["metadata"]["surface"] == "felt" and info["metadata"]["mu"] == "0.31"
    assert info["topics"]["/cmd"]["count"] == 401
    assert info["topics"]["/cmd"]["rate_hz"] == pytest.approx(200.0)
    assert info["topics"]["/state"]["count"] == 0
    assert info["topics"]["/mocap"]["count"] == 715
    assert info["duration_s"] == pytest.approx(2.05, abs=0.01)
    mocap = info["mocap"]
    assert mocap["dropped_frames"] == 5 and mocap["drop_events"] == 1
    assert mocap["first_frame"] == 7000 and mocap["last_frame"] == 7719
    assert mocap["rate_hz"] == pytest.approx(360.0, rel=1e-3)
    assert mocap["gaps"] == 2  # the 5 missing frames and the 50 ms stall
    assert mocap["max_interval_s"] == pytest.approx(0.050 + FRAME_NS / 1e9, abs=1e-6)
    assert info["recorder_dropped"] == dict.fromkeys(info["recorder_dropped"], 0)
    assert info["attachments"] == [
        {"name": "robot_n6.yaml", "media_type": "application/yaml", "bytes": 11}
    ]


def test_info_reports_a_mocap_stream_that_began_late_or_stopped_early(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Silence at either end is no gap between frames: once `info` said nothing about it."""
    path = tmp_path / "t.mcap"
    with TrialRecorder(path, {"gait": "body60"}) as rec:
        for tick in range(1001):  # 5 s of commands
            t = T0 + tick * 5_000_000
            body = {"tick": tick, "phase": 0.0, "cycle": 0.0, "ids": [1], "goal_rad": [0.0]}
            rec.log("cmd", messages.encode("cmd", body, t), t)
        for frame in range(360):  # frames from 1.5 s to 2.5 s only
            t = T0 + 1_500_000_000 + frame * FRAME_NS
            body = {"frame_number": frame, "labeled_markers": []}
            rec.log("mocap", messages.encode("mocap", body, t), t)
    mocap = trial_info(path)["mocap"]
    assert mocap["silent_at_start_s"] == pytest.approx(1.5)
    assert mocap["silent_at_end_s"] == pytest.approx(5.0 - 1.5 - 359 * FRAME_NS / 1e9)
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "no frame in the first 1.5 s" in text and "no frame in the last 2.5 s" in text, text
    _trial(tmp_path / "whole.mcap")  # frames over the whole trial: neither is reported
    whole = trial_info(tmp_path / "whole.mcap")["mocap"]
    assert "silent_at_start_s" not in whole and "silent_at_end_s" not in whole


def test_info_measures_silence_within_the_trial_so_frames_that_came_late_are_no_silence(
    tmp_path: Path,
) -> None:
    """`/mocap` carries exposure times, `/mocap/raw` arrival times. A loaded sender whose
    frames all arrived 1.5 s late (exposures cover the whole trial) was reported as a stream
    that stopped 1.5 s before the end: the raw datagrams lengthened the trial. One that did
    stop still is."""

    def trial(path: Path, last_arrival_s: float) -> dict:
        with TrialRecorder(path, {"gait": "body60"}) as rec:
            for tick in range(1001):  # 5 s of commands
                t = T0 + tick * 5_000_000
                body = {"tick": tick, "phase": 0.0, "cycle": 0.0, "ids": [1], "goal_rad": [0.0]}
                rec.log("cmd", messages.encode("cmd", body, t), t)
            for frame in range(5 * 360):  # exposures over the whole trial
                exposure = T0 + frame * FRAME_NS
                arrival = exposure + 1_500_000_000
                if arrival > T0 + last_arrival_s * 1e9:
                    break
                body = {"frame_number": frame, "labeled_markers": []}
                rec.log("mocap", messages.encode("mocap", body, exposure), exposure)
                raw = encode_raw_mocap(b"\x07\x00\x00\x00", arrival, ("127.0.0.1", 1511))
                rec.log("mocap/raw", raw, arrival)
        return trial_info(path)["mocap"]

    late = trial(tmp_path / "late.mcap", last_arrival_s=6.5)
    assert "silent_at_end_s" not in late and "silent_at_start_s" not in late, late
    stopped = trial(tmp_path / "stopped.mcap", last_arrival_s=3.0)  # exposures end at 1.5 s
    assert stopped["silent_at_end_s"] == pytest.approx(3.5, abs=0.01), stopped


def test_a_mocap_recording_whose_stream_died_early_shows_silence_to_when_it_was_stopped(
    tmp_path: Path,
) -> None:
    """`mocap record --duration 7` with Motive gone after 1.5 s: info said 'duration 1.5 s,
    finished normally' and no silence, measuring the recording by its last frame."""
    import time

    path = tmp_path / "m.mcap"
    start = time.monotonic_ns() - 5_000_000_000  # the recording began 5 s ago
    with TrialRecorder(path, {"kind": "mocap"}) as rec:
        for frame in range(540):  # 1.5 s of frames, then nothing until the stop (now)
            t = start + frame * FRAME_NS
            body = {"frame_number": frame, "labeled_markers": []}
            rec.log("mocap", messages.encode("mocap", body, t), t)
    info = trial_info(path)
    assert info["duration_s"] == pytest.approx(5.0, abs=0.5), info["duration_s"]
    assert info["mocap"]["silent_at_end_s"] == pytest.approx(3.5, abs=0.5), info["mocap"]


def test_info_says_when_frames_were_not_timed_by_the_echo_clock(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Echo replies 30 ms late: every frame was timed from Motive's latency stamps, which
    `info` did not mention."""
    path = tmp_path / "t.mcap"
    with TrialRecorder(path, {"kind": "mocap"}) as rec:
        for frame in range(100):
            t = T0 + frame * FRAME_NS
            method = "echo" if frame < 10 else "latency"
            body = {"frame_number": frame, "labeled_markers": [], "time_method": method}
            rec.log("mocap", messages.encode("mocap", body, t), t)
    assert trial_info(path)["mocap"]["time_methods"] == {"echo": 10, "latency": 90}
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "mocap frame times: 90 from Motive's latency stamps" in text and "10 by the echo" in text
    _trial(tmp_path / "echo.mcap")
    assert main(["info", str(tmp_path / "echo.mcap")]) == 0
    assert "mocap frame times" not in capsys.readouterr().out


def test_info_says_frames_of_a_natnet_2_server_carry_no_stamps(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """audit18_mocap 7: frames of a NatNet 2.x server, timed by arrival because they have no
    server clock stamp, were blamed on slow echo round trips."""
    path = tmp_path / "old.mcap"
    with TrialRecorder(path, {"kind": "mocap"}) as rec:
        rec.add_metadata("natnet_server", {"app_name": "Motive", "natnet_version": "2.9.0.0"})
        for frame in range(100):
            t = T0 + frame * FRAME_NS
            body = {"frame_number": frame, "labeled_markers": [], "time_method": "receive"}
            rec.log("mocap", messages.encode("mocap", body, t), t)
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "100 by arrival (NatNet 2.9.0.0 frames carry no server clock stamp" in text, text
    assert "echo round trips" not in text


def test_info_command_text_and_json(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = tmp_path / "t.mcap"
    _trial(path)
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "finished normally" in text and "gait: body60" in text
    assert "/cmd" in text and "200.00 Hz" in text and "5 dropped" in text
    assert main(["info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["mocap"]["dropped_frames"] == 5


def test_bad_files_are_data_errors_with_a_fix(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    with pytest.raises(DataError, match="does not exist"):
        trial_info(tmp_path / "missing.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("hello, not a trial\n")
    with pytest.raises(DataError, match="not an MCAP file"):
        trial_info(text)
    path = tmp_path / "t.mcap"
    _trial(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-100])
    assert main(["info", str(cut)]) == 8
    err = capsys.readouterr().err
    assert "no valid footer" in err and f"robotctl recover {cut}" in err
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert main(["info", str(empty)]) == 8


def test_a_trial_cut_before_its_first_chunk_is_told_to_record_again_as_recover_would(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """review29 7: info on a file cut before its first complete chunk sent the user to
    `robotctl recover`, which then exited 8 "record the trial again"."""
    path = tmp_path / "t.mcap"
    _trial(path)
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(path.read_bytes()[:100])
    assert main(["info", str(tiny)]) == 8
    err = capsys.readouterr().err
    assert "no valid footer" in err and "no complete message could be recovered" in err, err
    assert "robotctl recover tiny" not in err and "run `robotctl recover" not in err, err
    fix = err.split("  fix: ", 1)[1]
    assert main(["recover", str(tiny), str(tmp_path / "fixed.mcap")]) == 8
    assert capsys.readouterr().err.split("  fix: ", 1)[1] == fix  # recover's own verdict
    assert "record the trial again" in fix and not (tmp_path / "fixed.mcap").exists()


def test_info_takes_several_files_and_reports_each_bad_one(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    first, second = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _trial(first)
    _trial(second)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert main(["info", str(first), str(second)]) == 0
    text = capsys.readouterr().out
    assert f"{first}: finished normally" in text and f"{second}: finished normally" in text
    assert main(["info", str(first), str(empty), str(second), "--json"]) == 8
    captured = capsys.readouterr()
    infos = json.loads(captured.out)
    assert [i["path"] for i in infos] == [str(first), str(empty), str(second)]
    assert infos[0]["topics"]["/cmd"]["count"] == 401 == infos[2]["topics"]["/cmd"]["count"]
    assert "empty file (0 bytes)" in infos[1]["error"] and infos[1]["fix"]
    assert "empty file (0 bytes): the recording never started" in captured.err
    assert "1 of 3 files not read" in captured.err
    # One file alone: one JSON object, as before.
    assert main(["info", str(first), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["path"] == str(first)
    # One bad file alone: its error object, as a list gives it (it printed no JSON at all).
    assert main(["info", str(empty), "--json"]) == 8
    captured = capsys.readouterr()
    failure = json.loads(captured.out)
    assert failure["path"] == str(empty) and "empty file (0 bytes)" in failure["error"]
    assert failure["fix"] and "empty file (0 bytes)" in captured.err


def test_frame_numbers_a_restart_reordering_and_a_repeat_are_not_drops() -> None:
    # 1..100, then 103 before 102 (reordered), 101 never comes (a drop), 103 again (a repeat),
    # then Motive restarts at 5 and runs to 50 without a hole.
    frames = [*range(1, 101), 103, 102, 103, 104, *range(5, 51)]
    assert frame_number_accounting(frames) == {
        "first_frame": 1,
        "last_frame": 50,
        "dropped_frames": 1,
        "drop_events": 1,
        "repeated": 1,
        "out_of_order": 1,
        "restarts": 1,
    }
    assert frame_number_accounting(list(range(7000, 7100)))["dropped_frames"] == 0


def test_info_text_names_a_restarted_numbering(tmp_path: Path, capsys) -> None:
    path = tmp_path / "restart.mcap"
    with TrialRecorder(path, {"gait": "body60", "robot": "n6"}) as rec:
        t = T0
        for number in [*range(9000, 9300), *range(1, 300)]:
            t += FRAME_NS
            body = {"frame_number": number, "labeled_markers": []}
            rec.log("mocap", messages.encode("mocap", body, t), t)
    mocap = trial_info(path)["mocap"]
    assert mocap["dropped_frames"] == 0 and mocap["restarts"] == 1, mocap
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "0 dropped" in text and "1 numbering restarts" in text, text


def test_info_text_cuts_long_metadata_values_and_json_keeps_them(tmp_path: Path, capsys) -> None:
    path = tmp_path / "clock.mcap"
    echoes = json.dumps([{"rtt_ns": 200_000 + i, "server_ticks": i} for i in range(400)])
    with TrialRecorder(path, {"gait": "body60", "robot": "n6"}) as rec:
        rec.add_metadata("natnet_clock", {"echoes": echoes})
    assert main(["info", str(path)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "natnet_clock" in x)
    assert len(line) < 250 and f"({len(echoes)} characters; --json shows all)" in line
    assert main(["info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["other_metadata"]["natnet_clock"]["echoes"] == echoes


def test_frames_timed_out_of_their_order_are_counted_in_the_order_they_arrived(
    tmp_path: Path,
) -> None:
    """Audit 16 (and 13): frames that a stall left timed by arrival sat among later frames in
    log time, and `info` counted each as a new numbering with its holes: thousands of false
    drops. Counted in arrival order (each frame's receive_ns), nothing is lost."""
    path = tmp_path / "misplaced.mcap"
    with TrialRecorder(path, {"kind": "mocap"}) as rec:
        for frame in range(1000):
            received = T0 + frame * FRAME_NS + 5_000_000
            late = frame < 5 or 300 <= frame < 600  # timed 2 s late, among later frames
            t = received + (2_000_000_000 if late else 0)
            body = {"frame_number": frame, "labeled_markers": [], "receive_ns": received}
            rec.log("mocap", messages.encode("mocap", body, t), t)
    mocap = trial_info(path)["mocap"]
    assert mocap["dropped_frames"] == 0 and mocap["restarts"] == 0, mocap
    assert mocap["out_of_order"] == 0 and mocap["frames"] == 1000
    assert (mocap["first_frame"], mocap["last_frame"]) == (0, 999), mocap
    # Audit 16: two neighbours swapped at either end once cut the range to 1..998.
    ends = [1, 0, *range(2, 998), 999, 998]
    accounting = frame_number_accounting(ends)
    assert (accounting["first_frame"], accounting["last_frame"]) == (0, 999), accounting
