"""Crash safety: a SIGKILLed recording, truncated and corrupted files are recovered."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from cmd_messages import one_servo_cmd
from mcap.reader import make_reader

from robot_ctl.cli import main
from robot_ctl.errors import DataError, UsageError
from robot_ctl.record import TrialRecorder, open_trial
from robot_ctl.record.info import format_info, trial_info
from robot_ctl.record.recover import format_report, recover_trial

# A recorder process: 200 Hz cmd and 360 Hz mocap on absolute deadlines, t_ns = monotonic now.
RECORDER_SCRIPT = r"""
import sys, time
from pathlib import Path
from robot_ctl import messages
from robot_ctl.record import TrialRecorder

rec = TrialRecorder(Path(sys.argv[1]), {"gait": "body60", "robot": "n4"})
rec.start()
print("ready", flush=True)
start = time.monotonic_ns()
next_cmd = next_mocap = start
tick = frame = 0
while True:
    due = min(next_cmd, next_mocap)
    delay = due - time.monotonic_ns()
    if delay > 0:
        time.sleep(delay / 1e9)
    now = time.monotonic_ns()
    if now >= next_cmd:
        rec.log("cmd", messages.encode("cmd", {"tick": tick, "phase": 0.0, "cycle": 0.0,
                "ids": [1, 2, 3], "goal_rad": [0.0] * 3, "goal_ticks": [512] * 3}, now), now)
        tick += 1
        next_cmd += 5_000_000
    if now >= next_mocap:
        body = {"frame_number": frame, "labeled_markers": [
            {"id": i, "pos": [0.1 * i, 0.0, 0.0]} for i in range(24)]}
        payload = messages.encode("mocap", body, now)
        rec.log_mocap(payload, {**body, "t_ns": now}, now)
        rec.log_raw_mocap(bytes(800), now, ("127.0.0.1", 1511))
        frame += 1
        next_mocap += 2_777_778
"""


def _numbers(path: Path, topic: str, field: str) -> tuple[list[int], list[int]]:
    values, times = [], []
    with open(path, "rb") as stream:
        for _schema, _channel, message in make_reader(stream).iter_messages(topics=[topic]):
            values.append(json.loads(message.data)[field])
            times.append(message.log_time)
    return values, times


def test_sigkilled_recording_is_recovered_losing_at_most_about_a_second(tmp_path: Path) -> None:
    broken, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    child = subprocess.Popen(
        [sys.executable, "-c", RECORDER_SCRIPT, str(broken)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        started_ns = time.monotonic_ns()
        time.sleep(2.6)
        killed_ns = time.monotonic_ns()
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == -signal.SIGKILL
    with pytest.raises(DataError, match="robotctl recover"):
        open_trial(broken)

    report = recover_trial(broken, fixed)
    assert not report.source_was_complete and report.corrupt_chunks == 0
    ticks, cmd_times = _numbers(fixed, "/cmd", "tick")
    frames, mocap_times = _numbers(fixed, "/mocap", "frame_number")
    # Every complete record is kept: no holes, only a lost tail.
    assert ticks == list(range(len(ticks))) and frames == list(range(len(frames)))
    assert cmd_times[0] >= started_ns - 50_000_000
    lost_cmd_s = (killed_ns - cmd_times[-1]) / 1e9
    lost_mocap_s = (killed_ns - mocap_times[-1]) / 1e9
    assert 0 <= lost_cmd_s <= 1.1, lost_cmd_s
    assert 0 <= lost_mocap_s <= 1.1, lost_mocap_s
    assert report.messages_by_topic["/mocap/raw"] == report.messages_by_topic["/markers"]
    assert report.last_log_time_ns == max(cmd_times[-1], mocap_times[-1])

    info = trial_info(fixed)
    assert info["recovered"] and not info["finished"]
    assert info["gait"] == "body60"
    assert info["mocap"]["dropped_frames"] == 0
    assert info["topics"]["/cmd"]["rate_hz"] == pytest.approx(200, rel=0.05)
    assert info["topics"]["/mocap"]["rate_hz"] == pytest.approx(360, rel=0.05)


def _many_chunk_trial(path: Path, n: int = 600) -> None:
    with TrialRecorder(path, {"gait": "g", "robot": "r"}, chunk_size=4096) as rec:
        for tick in range(n):
            t = 10**12 + tick * 5_000_000
            rec.log("cmd", one_servo_cmd(tick, t), t)


def _many_chunk_trial_and_its_chunks(tmp_path: Path) -> tuple[Path, list[Any]]:
    """`_many_chunk_trial` at tmp_path/whole.mcap, and the chunk indexes of its summary."""
    whole = tmp_path / "whole.mcap"
    _many_chunk_trial(whole)
    with open(whole, "rb") as stream:
        return whole, list(make_reader(stream).get_summary().chunk_indexes)


def test_truncated_files_give_a_prefix_of_their_messages(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    _many_chunk_trial(whole)
    data = whole.read_bytes()
    # 5 % of the file ends inside the first chunk: no complete message, so nothing is written.
    cut = tmp_path / "cut0.05.mcap"
    cut.write_bytes(data[: int(len(data) * 0.05)])
    with pytest.raises(DataError, match="no complete message could be recovered") as caught:
        recover_trial(cut, tmp_path / "fixed0.05.mcap")
    assert "record the trial again" in caught.value.fix
    assert not (tmp_path / "fixed0.05.mcap").exists()
    assert [p.name for p in tmp_path.iterdir() if "partial" in p.name] == []
    previous = 1
    for fraction in (0.3, 0.6, 0.9, 0.999):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        out = tmp_path / f"fixed{fraction}.mcap"
        report = recover_trial(cut, out)
        ticks, _ = _numbers(out, "/cmd", "tick")
        assert ticks == list(range(len(ticks)))
        assert len(ticks) == report.messages >= previous
        previous = len(ticks)
    assert previous > 500
    with open_trial(tmp_path / "fixed0.999.mcap") as trial:
        assert trial.metadata()["trial"]["gait"] == "g"


def test_a_corrupt_chunk_is_skipped_and_later_ones_kept(tmp_path: Path) -> None:
    whole, chunks = _many_chunk_trial_and_its_chunks(tmp_path)
    victim = chunks[len(chunks) // 2]
    data = bytearray(whole.read_bytes())
    middle = victim.chunk_start_offset + victim.chunk_length - 40
    data[middle] ^= 0xFF
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    report = recover_trial(broken, tmp_path / "fixed.mcap")
    assert report.corrupt_chunks == 1
    assert report.source_was_complete
    ticks, _ = _numbers(tmp_path / "fixed.mcap", "/cmd", "tick")
    assert 0 < len(ticks) < 600
    assert ticks[-1] == 599 and ticks[0] == 0
    # A skipped chunk is a loss: neither the report nor the rebuilt file may say otherwise.
    assert not report.recording_complete
    info = trial_info(tmp_path / "fixed.mcap")
    assert info["recovery"]["recording_complete"] == "false"
    assert "nothing was lost" not in format_info(info)
    # Audit 16: the end is intact (the file was complete), so it is no "crash" and no cut end.
    first = format_info(info).splitlines()[0]
    assert "1 corrupt chunk skipped: holes inside the recording; its end is intact" in first
    assert "did not finish" not in first
    from robot_ctl.record.recover import source_end_intact  # analyze's "cut by a crash"

    assert source_end_intact(info["recovery"])


def test_a_corrupt_first_chunk_loses_only_its_own_messages(tmp_path: Path) -> None:
    """Audit 16: the first chunk defines the channels; corrupt, it once orphaned every later
    message ("a complete trial file that holds no messages"). The summary's channels now
    stand in for it, so only that chunk's messages are lost."""
    whole, chunks = _many_chunk_trial_and_its_chunks(tmp_path)
    first = chunks[0]
    data = bytearray(whole.read_bytes())
    data[first.chunk_start_offset + first.chunk_length - 40] ^= 0xFF
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    report = recover_trial(broken, tmp_path / "fixed.mcap")
    assert report.corrupt_chunks == 1 and report.orphan_messages == 0, report
    ticks, _ = _numbers(tmp_path / "fixed.mcap", "/cmd", "tick")
    assert ticks[-1] == 599 and ticks[0] > 0 and ticks == list(range(ticks[0], 600))
    assert not report.recording_complete


def test_a_damaged_chunk_header_loses_nothing_and_a_damaged_file_header_nothing(
    tmp_path: Path,
) -> None:
    """Audit 17: a bit flipped in a chunk's length field stopped the copy there (53 % of a
    trial gone), and a flipped byte in the MCAP header gave up on an intact file. Audit 19:
    reading then went on from the next record, still losing the intact chunk (262 messages,
    called "a bad CRC"). The chunk is now read by the length its chunk index gives."""
    whole, chunks = _many_chunk_trial_and_its_chunks(tmp_path)
    victim = chunks[len(chunks) // 3]
    for name, offset, flip in (("length", 8, 0x10), ("huge", 1, None), ("opcode", 0, 0xFF)):
        data = bytearray(whole.read_bytes())
        at = victim.chunk_start_offset + offset
        if flip is None:
            data[at : at + 8] = (10**9).to_bytes(8, "little")  # the whole length field
        else:
            data[at] ^= flip
        broken = tmp_path / f"{name}.mcap"
        broken.write_bytes(bytes(data))
        out = tmp_path / f"fixed_{name}.mcap"
        report = recover_trial(broken, out)
        assert report.reheaded_chunks == 1 and report.corrupt_chunks == 0, (name, report)
        assert report.recording_complete, (name, report)
        ticks, _ = _numbers(out, "/cmd", "tick")
        assert ticks == list(range(600)), name
        assert "whose record header was damaged" in format_report(report)
        assert "nothing was lost" in format_info(trial_info(out)).splitlines()[0]

    # A damaged length over a chunk whose bytes are damaged too: that chunk alone is lost.
    data = bytearray(whole.read_bytes())
    data[victim.chunk_start_offset + 8] ^= 0x10
    data[victim.chunk_start_offset + victim.chunk_length - 40] ^= 0xFF
    broken = tmp_path / "both.mcap"
    broken.write_bytes(bytes(data))
    report = recover_trial(broken, tmp_path / "fixed_both.mcap")
    assert report.corrupt_chunks == 1 and report.reheaded_chunks == 0, report
    ticks, _ = _numbers(tmp_path / "fixed_both.mcap", "/cmd", "tick")
    assert ticks[0] == 0 and ticks[-1] == 599 and 500 < len(ticks) < 600, len(ticks)
    assert "skipped 1 damaged chunk (a bad CRC" in format_report(report)
    first = format_info(trial_info(tmp_path / "fixed_both.mcap")).splitlines()[0]
    assert "1 corrupt chunk skipped: holes inside the recording; its end is intact" in first

    data = bytearray(whole.read_bytes())
    data[20] ^= 0xFF  # inside the header record's profile string
    broken = tmp_path / "header.mcap"
    broken.write_bytes(bytes(data))
    report = recover_trial(broken, tmp_path / "fixed_header.mcap")
    assert report.corrupt_chunks == 0 and report.recording_complete, report
    ticks, _ = _numbers(tmp_path / "fixed_header.mcap", "/cmd", "tick")
    assert ticks == list(range(600))


def _index_field(data: bytes, chunk: Any) -> int:
    """Where the summary's chunk index record of `chunk` has its chunk_start_offset field."""
    times = struct.pack("<QQ", chunk.message_start_time, chunk.message_end_time)
    return data.rfind(times + struct.pack("<Q", chunk.chunk_start_offset)) + 16


@pytest.mark.parametrize(
    ("case", "lost"),
    [
        ("length +5", 0),  # still reads: the reader landed 5 bytes into the next record
        ("length over the next chunk", 0),  # still reads, and jumped over a listed chunk
        ("length +32 KiB", 0),  # still reads, past every later chunk (lost 401 messages)
        ("opcode read as a footer", 0),  # 0x06 → 0x02: "the end" in the middle (lost 423)
        ("index offset at a message index", 0),  # the index is damaged, not the file
        ("length and index length", 1),  # nothing says where it ends: that chunk alone
    ],
)
def test_damage_to_a_chunk_header_or_its_index_loses_at_most_that_chunk(
    tmp_path: Path, case: str, lost: int
) -> None:
    """review19: recover trusted whichever length it read first, and lost everything after a
    length that still parsed, or after a damaged chunk index."""
    whole, chunks = _many_chunk_trial_and_its_chunks(tmp_path)
    victim, after = chunks[len(chunks) // 3], chunks[len(chunks) // 3 + 1]
    at = victim.chunk_start_offset
    data = bytearray(whole.read_bytes())
    index = _index_field(bytes(data), victim)

    def length(value: int) -> None:
        data[at + 1 : at + 9] = value.to_bytes(8, "little")

    body = victim.chunk_length - 9
    if case == "length +5":
        length(body + 5)
    elif case == "length over the next chunk":
        length(body + after.chunk_length)
    elif case == "length +32 KiB":
        data[at + 2] ^= 0x80
    elif case == "opcode read as a footer":
        data[at] ^= 0x04
    elif case == "index offset at a message index":
        data[index : index + 8] = struct.pack("<Q", at + victim.chunk_length)
    else:
        data[at + 8] ^= 0x10
        data[index + 8 : index + 16] = struct.pack("<Q", 10**15)  # not even read
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    report = recover_trial(broken, tmp_path / "fixed.mcap")
    ticks, _ = _numbers(tmp_path / "fixed.mcap", "/cmd", "tick")
    assert report.source_was_complete and report.corrupt_chunks == lost, (case, report)
    if lost:
        assert ticks[0] == 0 and ticks[-1] == 599 and 500 < len(ticks) < 600, len(ticks)
    else:
        assert ticks == list(range(600)), (case, len(ticks))
        assert report.recording_complete


def test_recover_never_writes_over_a_device_or_fifo(tmp_path: Path) -> None:
    """`recover --force X /dev/full` turned the device into a regular file (as root)."""
    whole = tmp_path / "whole.mcap"
    _many_chunk_trial(whole, 10)
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    with pytest.raises(UsageError, match="is not a regular file"):
        recover_trial(whole, fifo, overwrite=True)
    assert fifo.is_fifo()
    with pytest.raises(UsageError, match="is not a regular file") as err:
        recover_trial(whole, Path("/dev/full"))
    # The example is beside the input, not in /dev (audit19_trials 6).
    assert err.value.fix == f"give a file name, e.g. {tmp_path / 'whole.recovered.mcap'}"


def test_a_file_whose_every_chunk_is_corrupt_is_not_called_empty(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    _many_chunk_trial(whole, n=20)
    with open(whole, "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    data = bytearray(whole.read_bytes())
    for chunk in chunks:
        data[chunk.chunk_start_offset + chunk.chunk_length - 40] ^= 0xFF
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    with pytest.raises(DataError) as caught:
        recover_trial(broken, tmp_path / "fixed.mcap")
    assert f"{len(chunks)} of its {len(chunks)} chunks are corrupt" in caught.value.message
    assert "holds no messages" not in caught.value.message
    assert not (tmp_path / "fixed.mcap").exists()


def test_recover_refuses_bad_arguments(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    _many_chunk_trial(whole, 10)
    with pytest.raises(UsageError, match="write over its input"):
        recover_trial(whole, whole)
    existing = tmp_path / "existing.mcap"
    existing.write_bytes(b"keep")
    with pytest.raises(UsageError, match="already exists"):
        recover_trial(whole, existing)
    assert existing.read_bytes() == b"keep"
    with pytest.raises(DataError, match="does not exist"):
        recover_trial(tmp_path / "missing.mcap", tmp_path / "out.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(64))
    with pytest.raises(DataError, match="not an MCAP file"):
        recover_trial(junk, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_recover_command_prints_the_report(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    whole = tmp_path / "whole.mcap"
    _many_chunk_trial(whole, 40)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[:-200])
    assert main(["recover", str(cut), str(tmp_path / "fixed.mcap"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["messages"] == 40 and report["duration_s"] == pytest.approx(39 * 0.005)
    assert main(["recover", str(cut), str(tmp_path / "fixed.mcap")]) == 2
    assert "already exists" in capsys.readouterr().err


def test_recover_output_paths_that_cannot_be_written_are_usage_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    whole = tmp_path / "whole.mcap"
    _many_chunk_trial(whole, 10)
    folder = tmp_path / "folder"
    folder.mkdir()
    a_file = tmp_path / "plain.txt"
    a_file.write_text("x")
    for target, words in (
        (tmp_path / "no_such_dir" / "x.mcap", "does not exist"),
        (a_file / "x.mcap", "is not a directory"),
        (folder, "is a directory, not a file"),
    ):
        for force in (False, True):
            with pytest.raises(UsageError, match=words) as caught:
                recover_trial(whole, target, overwrite=force)
            assert str(target) in caught.value.message and caught.value.fix
    assert list(folder.iterdir()) == []
    argv = ["recover", str(whole), str(folder), "--force"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "is a directory" in err and "Traceback" not in err
    assert f"{folder / 'whole.recovered.mcap'}" in err  # the fix names a file to use instead
    if Path("/proc").is_dir():
        assert main(["recover", str(whole), "/proc/x.mcap"]) == 2
        err = capsys.readouterr().err
        assert "cannot write the output file /proc/x.mcap" in err and "Traceback" not in err


def test_recover_of_nothing_is_a_data_error_and_writes_no_file(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(DataError, match=r"empty file \(0 bytes\): the recording never started"):
        recover_trial(empty, tmp_path / "out.mcap")
    # A complete file that holds no message: recovering it yields nothing either.
    hollow = tmp_path / "hollow.mcap"
    with TrialRecorder(hollow, {"gait": "body60", "robot": "n4"}):
        pass
    assert main(["recover", str(hollow), str(tmp_path / "out.mcap")]) == 8
    err = capsys.readouterr().err
    assert "holds no messages: nothing to recover" in err and "fix:" in err
    assert not (tmp_path / "out.mcap").exists()
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


def test_an_older_recovery_record_that_skipped_chunks_is_not_called_complete() -> None:
    """Recoveries written before skipped chunks counted as a loss stored "true" for them too."""
    from robot_ctl.record.recover import recording_was_complete

    old = {"recording_complete": "true", "corrupt_chunks": "1", "orphan_messages": "0"}
    assert not recording_was_complete(old)
    assert recording_was_complete({**old, "corrupt_chunks": "0"})
    assert not recording_was_complete(None)
