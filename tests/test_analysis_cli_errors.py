"""`robotctl analyze` on files it cannot analyse, and on flags it must not take silently: clean
errors (exit 8 for data, 2 for flags) naming the file and the fix, never a traceback; a batch
analyses every good file and reports every bad one."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from robot_ctl.analysis import analyze_trial
from robot_ctl.cli import main
from robot_ctl.errors import DataError, ExitCode
from robot_ctl.record import TrialRecorder
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3-cycle body60 trial that analyses cleanly."""
    path = tmp_path_factory.mktemp("good") / "good.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60"))
    return path


def _foreign(path: Path, payloads: list[bytes], topic: str = "/cmd") -> Path:
    """A finished MCAP file another program wrote: `payloads` on one JSON channel."""
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="someone-else")
        schema = writer.register_schema("robotctl.cmd", "jsonschema", b"{}")
        channel = writer.register_channel(topic, "json", schema)
        for i, payload in enumerate(payloads):
            writer.add_message(channel, i * 5_000_000, payload, i * 5_000_000)
        writer.add_metadata("trial", {"gait": "body60", "n_modules": "6"})
        writer.finish()
    return path


def _copy(
    source: Path, target: Path, drop: set[str], change: Callable[[str, bytes], bytes] | None = None
) -> Path:
    """`source` rewritten without the topics in `drop`, payloads passed through `change`."""
    with open(source, "rb") as stream, open(target, "wb") as out:
        reader = make_reader(stream)
        writer = Writer(out)
        writer.start(profile="", library="test-copy")
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages():
            if channel.topic in drop:
                continue
            if channel.id not in channels:
                schema_id = writer.register_schema(schema.name, schema.encoding, schema.data)
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_id
                )
            data = change(channel.topic, message.data) if change else message.data
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time)
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
        for a in reader.iter_attachments():
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        writer.finish()
    return target


def _run(argv: list[str], capsys) -> tuple[int, str, str]:
    code = main(argv)
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return code, captured.out, captured.err


def test_a_trial_shorter_than_one_gait_cycle_is_a_data_error(tmp_path: Path, capsys) -> None:
    path = tmp_path / "half.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60", cycles=0.5))
    with pytest.raises(
        DataError, match=r"no whole gait cycle: the gait ran 0\.50 cycles"
    ) as caught:
        analyze_trial(path)
    assert "--cycles" in caught.value.fix
    code, _, err = _run(["analyze", str(path), "--no-plots", "--out", str(tmp_path)], capsys)
    assert code == ExitCode.DATA and f"{path}: no whole gait cycle" in err and "fix:" in err


FOREIGN_CMD = [
    (b"\xff\xfe not json", "message 1: not UTF-8 text"),
    (b"[1,2,3]", "message 1: a JSON value that is an array, not an object"),
    (
        json.dumps({"schema": "robotctl.cmd/1", "hello": 1}).encode(),
        "message 1: no 'goal_rad' field",
    ),
    (
        json.dumps(
            {"mode": "gait", "phase": "abc", "ids": 5, "goal_rad": [0.0], "tick": None}
        ).encode(),
        "message 1: field 'phase' is not a number",
    ),
    (
        json.dumps({"mode": "gait", "phase": 0.0, "ids": 5, "goal_rad": [0.0]}).encode(),
        "message 1: field 'ids' is not a list of numbers",
    ),
]


@pytest.mark.parametrize(("payload", "why"), FOREIGN_CMD)
def test_foreign_cmd_payloads_say_they_are_not_robotctl_commands(
    tmp_path: Path, good: Path, payload: bytes, why: str, capsys
) -> None:
    path = _foreign(tmp_path / "foreign.mcap", [payload] * 100)
    with pytest.raises(DataError) as caught:
        analyze_trial(path)
    message = caught.value.message
    assert f"{path}: none of its 100 /cmd messages is a robotctl command message" in message
    assert why in message
    code, _, err = _run(["analyze", str(path), "--no-plots"], capsys)
    assert code == ExitCode.DATA and why in err
    # In a batch the foreign file is one bad row, not the end of the batch.
    table = tmp_path / "t.csv"
    code, out, err = _run(["analyze", str(good), str(path), "--table", "--csv", str(table)], capsys)
    assert code == ExitCode.DATA
    assert any(line.startswith("good ") for line in out.splitlines())
    assert "foreign: not analysed: " in out and "1 of 2 trials not analysed" in err
    with open(table, newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert [r["trial"] for r in rows] == ["good", "foreign"] and rows[1]["error"]


def _no_labeled_markers(topic: str, data: bytes) -> bytes:
    if topic != "/mocap":
        return data
    return json.dumps({"frame_number": 1, "labeled_markers": []}).encode()


def test_files_without_commands_or_mocap_say_which_case(tmp_path: Path, good: Path, capsys) -> None:
    with open(good, "rb") as stream:
        frames = sum(1 for _ in make_reader(stream).iter_messages(topics=["/mocap"]))
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    hollow = tmp_path / "hollow.mcap"
    with TrialRecorder(hollow, {"gait": "body60", "n_modules": 6}):
        pass  # finished, with metadata, but the run stopped before its first message
    cases = [
        (
            _foreign(tmp_path / "pose.mcap", [b"\x00\x01"] * 10, topic="/pose"),
            "has no /cmd messages",
            "robotctl run --record",
        ),
        (
            _copy(good, tmp_path / "nomocap.mcap", {"/mocap", "/markers"}),
            "has no /mocap topic: the trial was recorded without motion capture",
            "--mocap",
        ),
        (
            _copy(good, tmp_path / "unlabeled.mcap", {"/markers"}, _no_labeled_markers),
            f"none of its {frames} mocap frames carries a labeled marker",
            "Motive streamed labeled markers",
        ),
        (empty, "is an empty file (0 bytes): the recording never started", "record"),
        (hollow, "holds no messages at all: the recording stopped before", "record the trial"),
    ]
    for path, words, fix in cases:
        with pytest.raises(DataError) as caught:
            analyze_trial(path)
        assert str(path) in caught.value.message and words in caught.value.message, path
        assert fix in caught.value.fix, path
        code, _, err = _run(["analyze", str(path), "--no-plots"], capsys)
        assert code == ExitCode.DATA and words in err


def test_without_a_step_length_the_report_is_written_and_the_exit_is_8(
    tmp_path: Path, capsys
) -> None:
    stale = tmp_path / "stale.mcap"
    write_synthetic_trial(stale, SyntheticSpec(gait="body60", stale=((0.5, 7.0),)))
    gaps = tmp_path / "gaps.mcap"
    ends = ((1.8, 2.2), (3.8, 4.2), (5.8, 6.2))  # every cycle end is inside a gap
    write_synthetic_trial(gaps, SyntheticSpec(gait="body60", gaps=ends))
    cut = tmp_path / "cut.mcap"  # the mocap stops inside the first cycle: nothing to bridge
    write_synthetic_trial(cut, SyntheticSpec(gait="body60", gaps=((0.5, 99.0),)))
    edge = tmp_path / "edge.mcap"  # it stops 20 ms (< --max-gap-ms 50) before cycle 0 ends
    write_synthetic_trial(edge, SyntheticSpec(gait="body60", gaps=((1.98, 99.0),)))
    out = tmp_path / "out"
    for path, cause, fix in (
        (stale, "mocap frames are stale repeats", "the mocap stream re-sent old frames"),
        (gaps, "mocap gaps at the cycle ends", "--max-gap-ms"),
        (cut, "mocap frames end 0.50 s into the gait: no whole cycle", "nothing to bridge"),
        (edge, "mocap frames end 1.98 s into the gait: no whole cycle", "nothing to bridge"),
    ):
        code, text, err = _run(
            ["analyze", str(path), "--no-plots", "--out", str(out), "--json"], capsys
        )
        assert code == ExitCode.DATA
        assert f"{path}: no step length: none of the 3 complete cycles" in err
        assert cause in err and fix in err
        report = json.loads(text)  # the report is still printed and written
        assert report["step_length_m"] is None and "no step length" in report["error"]
        written = json.loads((out / f"{path.stem}.analysis.json").read_text())
        assert written["error"] == report["error"] and fix in written["fix"], written.keys()
    # Stale frames are reported once, as stale, not again as frames without markers.
    report = json.loads((out / "stale.analysis.json").read_text())
    whats = [e["what"] for e in report["excluded"]]
    assert "mocap frames (stale repeats)" in whats and "mocap frames" not in whats


def test_each_file_of_a_batch_is_analysed_and_each_bad_one_reported(
    tmp_path: Path, good: Path, capsys
) -> None:
    second = tmp_path / "second.mcap"
    write_synthetic_trial(second, SyntheticSpec(gait="leg45"))
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    argv = ["analyze", str(broken), str(good), str(empty), str(second), "--no-plots"]
    code, out, err = _run([*argv, "--out", str(tmp_path / "out")], capsys)
    assert code == ExitCode.DATA
    assert "good: body60 on 6 modules" in out and "second: leg45 on 6 modules" in out
    assert f"{broken}" in err and f"{empty} is an empty file" in err
    assert "2 of 4 trials not analysed" in err
    code, out, _ = _run([*argv, "--out", str(tmp_path / "out"), "--json"], capsys)
    reports = json.loads(out)
    assert [r.get("error") is not None for r in reports] == [True, False, True, False]
    assert reports[1]["trial"]["name"] == "good" and reports[3]["trial"]["gait"]["name"] == "leg45"
    assert reports[0]["path"] == str(broken) and reports[0]["fix"]


def test_trials_with_the_same_name_get_separate_outputs_and_rows(
    tmp_path: Path, good: Path, capsys
) -> None:
    for day, gait in (("day1", "body60"), ("day2", "leg45")):
        (tmp_path / day).mkdir()
        write_synthetic_trial(tmp_path / day / "fixed.mcap", SyntheticSpec(gait=gait))
    a, b = tmp_path / "day1" / "fixed.mcap", tmp_path / "day2" / "fixed.mcap"
    out = tmp_path / "same"
    code, text, _ = _run(
        ["analyze", str(a), str(b), str(a), "--no-plots", "--out", str(out)], capsys
    )
    assert code == 0
    assert text.count("wrote ") == 2  # the file named twice is analysed once
    first = json.loads((out / "day1" / "fixed.analysis.json").read_text())
    second = json.loads((out / "day2" / "fixed.analysis.json").read_text())
    assert first["trial"]["gait"]["name"] == "body60" and second["trial"]["gait"]["name"] == "leg45"
    assert not (out / "fixed.analysis.json").exists()
    assert "day1/fixed: body60" in text and "day2/fixed: leg45" in text
    code, text, _ = _run(["analyze", str(a), str(b), "--table"], capsys)
    rows = [line.split()[0] for line in text.splitlines()[1:]]
    assert code == 0 and rows == ["day1/fixed", "day2/fixed"]


def test_x_mcap_and_x_in_one_directory_are_refused_before_either_report_is_written(
    tmp_path: Path, capsys
) -> None:
    """audit18_analysis 3: both wrote x.analysis/x.analysis.json (the first report lost) and
    shared the table name x."""
    write_synthetic_trial(tmp_path / "x.mcap", SyntheticSpec(gait="body60"))
    (tmp_path / "x").write_bytes((tmp_path / "x.mcap").read_bytes())
    for extra in ([], ["--table"]):
        code, _, err = _run(
            ["analyze", str(tmp_path / "x.mcap"), str(tmp_path / "x"), *extra], capsys
        )
        assert code == ExitCode.USAGE, err
        assert "would write the same report" in err and "rename one" in err
    assert not (tmp_path / "x.analysis").exists()


def test_gait_flag_overriding_the_recorded_gait_is_warned_about(
    tmp_path: Path, good: Path, capsys
) -> None:
    argv = ["analyze", str(good), "--no-plots", "--out", str(tmp_path), "--json"]
    code, out, err = _run([*argv, "--gait", "leg30"], capsys)
    assert code == 0
    warning = "--gait leg30 overrides the gait body60 recorded in the trial"
    assert f"warning: {good}: {warning}" in err
    report = json.loads(out)
    assert report["trial"]["gait"]["name"] == "leg30"
    assert any(warning in note for note in report["notes"])
    code, out, err = _run([*argv, "--gait", "body60"], capsys)  # the same gait: nothing to say
    assert code == 0 and "overrides" not in err
    assert not any("overrides" in note for note in json.loads(out)["notes"])


def test_foot_is_checked_against_the_robot_even_without_plots(
    tmp_path: Path, good: Path, capsys
) -> None:
    code, _, err = _run(
        ["analyze", str(good), "--foot", "9L", "--no-plots", "--out", str(tmp_path)], capsys
    )
    assert code == ExitCode.USAGE and f"--foot 9L: {good} has modules 1..6" in err


def test_csv_numbers_are_rounded_and_unwritable_outputs_are_usage_errors(
    tmp_path: Path, good: Path, capsys
) -> None:
    table = tmp_path / "t.csv"
    code, _, _ = _run(["analyze", str(good), "--table", "--csv", str(table)], capsys)
    assert code == 0
    row = next(csv.DictReader(table.open(newline="")))
    assert row["body_deg"] == "60" and row["leg_deg"] == "0"
    assert len(row["step_cm_mean"].replace("-", "").replace(".", "")) <= 11
    assert row["slip_feet_measured"] == "12"
    a_file = tmp_path / "plain.txt"
    a_file.write_text("x")
    for argv, words in (
        (["--table", "--csv", str(tmp_path)], f"--csv {tmp_path} is a directory"),
        (["--table", "--csv", str(a_file / "x.csv")], "cannot write the table"),
        (["--heatmap", "--out", str(a_file / "hm")], "cannot write the heatmap"),
    ):
        code, _, err = _run(["analyze", str(good), *argv], capsys)
        assert code == ExitCode.USAGE and words in err and "fix:" in err


def test_a_few_foreign_cmd_payloads_are_left_out_and_named_in_a_note(
    tmp_path: Path, good: Path
) -> None:
    seen = {"n": 0}

    def spoil(topic: str, data: bytes) -> bytes:
        if topic != "/cmd":
            return data
        seen["n"] += 1
        return b"[1,2,3]" if seen["n"] in (10, 11, 12) else data

    path = _copy(good, tmp_path / "spoilt.mcap", set(), spoil)
    result = analyze_trial(path)
    assert result.trial.cmd.decoder == "json" and result.trial.cmd.bad == 3
    note = "3 undecodable /cmd messages left out (message 10: a JSON value that is an array"
    assert any(note in n for n in result.notes)
    reference = analyze_trial(good)
    assert result.step_length_m == pytest.approx(reference.step_length_m, rel=1e-6)


def test_mocap_that_cannot_be_decoded_is_not_called_missing(tmp_path: Path, good: Path) -> None:
    broken = _copy(
        good,
        tmp_path / "broken_mocap.mcap",
        set(),
        lambda topic, data: b"[1, 2" if topic == "/mocap" else data,
    )
    with pytest.raises(DataError) as caught:
        analyze_trial(broken)
    assert "could be decoded" in caught.value.message
    assert "no mocap frame arrived" not in caught.value.message


@pytest.mark.parametrize(
    ("markers", "named"),
    [("1,2,3", "names 3 modules but the trial's robot has 6"), (",", "one distinct id per module")],
)
def test_a_marker_map_of_the_wrong_length_is_a_flag_error(
    tmp_path: Path, good: Path, capsys, markers: str, named: str
) -> None:
    """audit18_analysis 5: `--markers 1,2,3` on a 6-module trial exited 8 (a bad data file)."""
    argv = ["analyze", str(good), "--no-plots", "--out", str(tmp_path), "--markers", markers]
    code, _, err = _run(argv, capsys)
    assert code == ExitCode.USAGE, err
    assert "--markers" in err and named in err and "fix:" in err, err


@pytest.mark.parametrize("gap_ms", ["1", "2.5"])
def test_a_max_gap_below_the_frame_interval_is_a_flag_error(
    tmp_path: Path, good: Path, capsys, gap_ms: str
) -> None:
    """audit18_analysis 6: --max-gap-ms 1 (frames 2.78 ms apart) was blamed on the data: "no
    mocap pose at the gait start", exit 8."""
    argv = ["analyze", str(good), "--no-plots", "--out", str(tmp_path), "--max-gap-ms", gap_ms]
    code, _, err = _run(argv, capsys)
    assert code == ExitCode.USAGE, err
    assert (
        f"--max-gap-ms {gap_ms} (50 unless given) is shorter than one mocap frame interval (2.78"
        in err
    ), err
    assert "fix: pass --max-gap-ms 6 or more" in err


def test_a_stream_that_lost_99_percent_of_its_frames_is_a_data_error_not_a_flag_error(
    tmp_path: Path, capsys
) -> None:
    """A 360 FPS stream of which only every 100th frame reached the file had been told to
    "pass --max-gap-ms 556" as if the flag (never given) were wrong, exit 2: its frame numbers
    say the frames were lost, so it is the file's fault (exit 8), the fix naming `info`."""
    path = tmp_path / "lost99.mcap"
    fps = 360.0
    gaps = tuple(((k * 100 + 0.5) / fps, (k * 100 + 99.5) / fps) for k in range(-30, 60))
    write_synthetic_trial(path, SyntheticSpec(gait="body60", gaps=gaps))
    code, _, err = _run(["analyze", str(path), "--no-plots", "--out", str(tmp_path / "o")], capsys)
    assert code == ExitCode.DATA, err
    assert "only 26 of its 2501 mocap frames (frame numbers 51..2551, 2.78 ms apart)" in err, err
    assert f"`robotctl info {path}` lists the dropped frames" in err, err
    assert "or pass --max-gap-ms 556 to interpolate" in err, err
    assert not (tmp_path / "o").exists()
    argv = ["analyze", str(path), "--no-plots", "--out", str(tmp_path / "o"), "--max-gap-ms", "556"]
    code, _, err = _run(argv, capsys)
    assert code == 0, err


def test_low_rate_mocap_is_analysed_at_the_default_max_gap(tmp_path: Path, capsys) -> None:
    """review18 2: 25 FPS mocap (40 ms frames) was refused at the default --max-gap-ms 50."""
    path = tmp_path / "fps25.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60", fps=25))
    code, _, err = _run(["analyze", str(path), "--no-plots", "--out", str(tmp_path / "o")], capsys)
    assert code == 0, err
    code, _, err = _run(["analyze", str(path), "--no-plots", "--max-gap-ms", "0"], capsys)
    assert code == ExitCode.USAGE and "must be a finite number > 0" in err, err


def test_analysis_options_refuse_values_that_would_give_nan() -> None:
    from robot_ctl.analysis import AnalysisOptions

    for bad in ({"max_gap_s": float("nan")}, {"max_gap_s": -1.0}, {"transient_cycles": -1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            AnalysisOptions(**bad)


def test_a_heatmap_of_off_map_gaits_only_says_which_gaits_it_takes(tmp_path: Path, capsys) -> None:
    """audit18_analysis 7: the fix said "analyse trials that have mocap data" to trials that
    had it, but whose gait (xi 1.3) is not on the model's map."""
    from robot_ctl.gait import GaitParams

    path = tmp_path / "wide.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait=GaitParams("wide", 0.8, 0.2, xi=1.3)))
    code, _, err = _run(["analyze", str(path), "--heatmap", "--out", str(tmp_path / "hm")], capsys)
    assert code == ExitCode.DATA, err
    assert "--heatmap: no analysed trial has a gait of the model's map" in err
    assert "fix: include trials of named gaits" in err and "have mocap data" not in err


def test_a_foot_one_trial_of_a_batch_lacks_fails_that_trial_only(
    tmp_path: Path, good: Path, capsys
) -> None:
    """audit18_analysis 8: `--foot 5L` over an n6 and an n4 trial stopped at the n4 one (the
    trials after it never analysed, --json printed nothing), and aborted --table too, which
    draws no foot."""
    small = tmp_path / "n4.mcap"
    write_synthetic_trial(small, SyntheticSpec(gait="body60", n_modules=4))
    argv = ["analyze", str(small), str(good), "--foot", "5L", "--no-plots", "--json"]
    code, out, err = _run([*argv, "--out", str(tmp_path / "o")], capsys)
    assert code == ExitCode.USAGE, err
    reports = json.loads(out)
    assert "--foot 5L" in reports[0]["error"] and reports[1]["step_length_m"] > 0
    assert "1 of 2 trials not analysed" in err
    code, out, err = _run(["analyze", str(small), str(good), "--foot", "5L", "--table"], capsys)
    assert code == ExitCode.USAGE and "--table and --heatmap draw none" in err, err
