"""Missing and bad data: occluded markers, mocap gaps, a trial stopped mid-cycle, a file recovered
after a crash, unreadable files, unknown marker ids, payloads another producer wrote. The report
says what was excluded; files that cannot be analysed raise DataError with a fix."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robot_ctl import messages
from robot_ctl.analysis import MarkerMap, analyze_trial
from robot_ctl.analysis.decode import (
    _decode_cmd_json,
    _decode_mocap_json,
    _decode_state_json,
    decode_cmd,
    decode_mocap,
    decode_state,
)
from robot_ctl.analysis.mcapscan import read_topics
from robot_ctl.cli import main
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.jointmap import JointMap
from robot_ctl.errors import DataError, ExitCode, UsageError
from robot_ctl.gait import GaitGenerator, parse_gait
from robot_ctl.record import TrialRecorder, open_trial
from robot_ctl.record.recover import recover_trial
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


def _write(tmp: Path, name: str, **spec: object) -> Path:
    path = tmp / f"{name}.mcap"
    write_synthetic_trial(path, SyntheticSpec(**spec))  # type: ignore[arg-type]
    return path


def _excluded(report: dict, what: str) -> list[dict]:
    return [e for e in report["excluded"] if e["what"].startswith(what)]


def test_occluded_markers_are_filled_from_the_pose_fit(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "occluded",
        gait="body60",
        occlusions=((2, 0.5, 3.0), (5, 1.0, 1.2), (6, 1.0, 1.1)),
    )
    result = analyze_trial(path)
    report = result.to_dict()
    assert result.step_length_m == pytest.approx(result.prediction.step_length_m, rel=0.002)
    filled = _excluded(report, "occluded module markers")[0]
    per_module = filled["per_module"]
    assert per_module[1] == pytest.approx(2.5 * 360, abs=2)  # module 2 hidden for 2.5 s
    assert per_module[4] == pytest.approx(0.2 * 360, abs=2)
    assert per_module[0] == per_module[2] == per_module[3] == 0
    # Filled centres sit where the marker would have been (the world's shape is the commanded one).
    assert np.isfinite(result.track.centres).all(axis=(1, 2))[result.track.valid].all()
    assert report["cycles"]["limit"] == [2, 3]


def test_markers_flagged_occluded_count_as_missing(tmp_path: Path) -> None:
    path = _write(tmp_path, "flag", gait="leg45", occlusions=((3, 1.0, 2.0),), occluded_flag=True)
    result = analyze_trial(path)
    assert any("flagged occluded" in note for note in result.notes)
    assert result.trial.markers.occluded == pytest.approx(360, abs=2)
    assert int(result.track.filled[:, 2].sum()) == pytest.approx(360, abs=2)
    assert result.step_length_m == pytest.approx(result.prediction.step_length_m, rel=0.002)


def test_a_long_gap_at_a_cycle_end_invalidates_two_cycles_a_short_one_is_bridged(
    tmp_path: Path,
) -> None:
    # 0.5 Hz: cycle 2 ends and cycle 3 starts at t = 4 s, inside the 0.3 s gap.
    path = _write(tmp_path, "gaps", gait="body60", cycles=5.0, gaps=((1.5, 1.53), (3.9, 4.2)))
    report = analyze_trial(path).to_dict()
    valid = [row["valid"] for row in report["per_cycle"]]
    assert valid == [True, False, False, True, True]
    bad = [row for row in report["per_cycle"] if not row["valid"]]
    assert all("no CoG at a cycle end" in row["excluded_reason"] for row in bad)
    assert report["cycles"]["limit"] == [4, 5]
    gaps = _excluded(report, "mocap gaps")[0]
    assert gaps["count"] == 2
    # the 30 ms one is bridged (--max-gap-ms 50), and the report says so (audit18_analysis 10)
    assert gaps["bridged"] == 1 and "1 of them bridged by interpolation" in gaps["reason"]
    # From the last frame before to the first after: the gap plus up to two frame periods.
    lengths = sorted(g["length_s"] for g in gaps["gaps"])
    assert 0.03 < lengths[0] <= 0.03 + 2 / 360 + 1e-6
    assert 0.3 < lengths[1] <= 0.3 + 2 / 360 + 1e-6
    stance_unknown = [e for e in _excluded(report, "stance intervals") if "unknown" in e["reason"]]
    assert stance_unknown and stance_unknown[0]["count"] > 0
    assert report["step_length_m"] == pytest.approx(report["model"]["step_length_m"], rel=0.002)


def test_the_text_report_names_each_excluded_cycle(tmp_path: Path, capsys) -> None:
    """audit18_analysis 10: two invalid cycles printed as "excluded: 1 cycle: ..." twice."""
    path = _write(tmp_path, "gaps", gait="body60", cycles=5.0, gaps=((3.9, 4.2),))
    assert main(["analyze", str(path), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "excluded: cycle 2: " in out and "excluded: cycle 3: " in out, out
    assert "excluded: 1 cycle" not in out


def test_a_trial_stopped_mid_cycle_leaves_out_the_partial_cycle(tmp_path: Path) -> None:
    report = analyze_trial(_write(tmp_path, "stopped", gait="leg45", cycles=2.6)).to_dict()
    assert report["cycles"]["complete"] == 2
    assert report["cycles"]["commanded"] == pytest.approx(2.6)
    partial = _excluded(report, "partial cycle")[0]
    assert "0.60 cycle into cycle 3" in partial["reason"]
    assert report["cycles"]["limit"] == [2]
    assert report["cycles"]["converged"] is False


def test_a_recovered_file_is_analysed_and_the_report_says_so(tmp_path: Path) -> None:
    full = _write(tmp_path, "full", gait="body60", cycles=3.0, chunk_size=32_000)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.7)])
    with pytest.raises(DataError) as caught:
        analyze_trial(broken)
    assert "robotctl recover" in caught.value.fix
    fixed = tmp_path / "fixed.mcap"
    recover_trial(broken, fixed)
    result = analyze_trial(fixed)
    report = result.to_dict()
    assert report["trial"]["recovered"] is True
    assert _excluded(report, "end of the recording")
    assert _excluded(report, "partial cycle")
    assert 1 <= report["cycles"]["complete"] < 3
    assert result.step_length_m == pytest.approx(result.prediction.step_length_m, rel=0.002)


def test_unreadable_files_raise_data_error_and_the_cli_exits_8(tmp_path: Path, capsys) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a trial")
    for path, words in (
        (tmp_path / "missing.mcap", "does not exist"),
        (text, "not an MCAP file"),
        (tmp_path, "is a directory"),
    ):
        with pytest.raises(DataError, match=words):
            analyze_trial(path)
    assert main(["analyze", str(text), "--no-plots"]) == ExitCode.DATA
    assert "not an MCAP file" in capsys.readouterr().err


def test_a_trial_without_gait_commands_is_refused(tmp_path: Path) -> None:
    robot = load_robot(default_robot_path(6))
    jm = JointMap(robot)
    path = tmp_path / "ramp_only.mcap"
    with TrialRecorder(path, {"gait": "body60", "n_modules": 6}, fsync=False) as rec:
        for k in range(20):
            t = 10**12 + k * 5_000_000
            body = {
                "tick": k,
                "mode": "ramp_in",
                "phase": 0.0,
                "cycle": 0.0,
                "ids": [int(i) for i in jm.servo_ids],
                "goal_rad": [0.0] * jm.size,
                "goal_ticks": [512] * jm.size,
            }
            rec.log("cmd", messages.encode("cmd", body, t), t)
    with pytest.raises(DataError, match="no /cmd message in gait mode"):
        analyze_trial(path)


def test_unknown_marker_ids_need_a_map_and_work_with_one(tmp_path: Path) -> None:
    path = _write(tmp_path, "ids", gait="leg45", marker_style="plain", marker_id_offset=500)
    with pytest.raises(DataError) as caught:
        analyze_trial(path)
    assert "501" in caught.value.message and "--markers" in caught.value.fix
    result = analyze_trial(path, markers=MarkerMap(tuple(range(501, 507)), None, "test"))
    assert result.step_length_m == pytest.approx(result.prediction.step_length_m, rel=0.002)
    with pytest.raises(UsageError, match="names 3 modules"):
        analyze_trial(path, markers=MarkerMap((501, 502, 503), None, "test"))


def test_payloads_with_spaces_decode_by_json_with_the_same_result(tmp_path: Path) -> None:
    compact = analyze_trial(_write(tmp_path, "compact", gait="hybrid60_15"))
    spaced = analyze_trial(_write(tmp_path, "spaced", gait="hybrid60_15", compact=False))
    assert spaced.trial.cmd.decoder == "json" and spaced.trial.mocap.decoder == "json"
    assert compact.trial.cmd.decoder == "fast" and compact.trial.mocap.decoder == "fast"
    assert np.array_equal(compact.trial.cmd.goal_rad, spaced.trial.cmd.goal_rad)
    assert np.array_equal(compact.trial.cmd.contact_r, spaced.trial.cmd.contact_r)
    assert np.array_equal(
        compact.trial.markers.modules, spaced.trial.markers.modules, equal_nan=True
    )
    assert compact.step_length_m == spaced.step_length_m


def test_fast_decoders_agree_with_json_on_every_message(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "decode",
        gait="body60",
        cycles=1.0,
        occlusions=((1, 0.2, 0.4),),
        occluded_flag=True,
        foot_markers="grip",
        state=True,
        servo_lag_s=0.01,
    )
    with open_trial(path) as reader:
        topics = read_topics(reader, ["/cmd", "/mocap", "/markers", "/state"])
    fast_cmd, slow_cmd = decode_cmd(topics["/cmd"]), _decode_cmd_json(topics["/cmd"])
    assert fast_cmd.decoder == "fast"
    for field in ("t_ns", "mode", "phase", "tick", "goal_rad", "contact_l", "contact_r"):
        assert np.array_equal(getattr(fast_cmd, field), getattr(slow_cmd, field)), field
    slow_mocap = _decode_mocap_json(topics["/mocap"])
    # With the /markers clouds (positions from float32 data) and without (from the JSON text).
    for points in (topics["/markers"], None):
        fast_mocap = decode_mocap(topics["/mocap"], points)
        assert fast_mocap.decoder == "fast"
        for field in ("t_ns", "frame_number", "counts", "ids", "pos", "occluded"):
            assert np.array_equal(getattr(fast_mocap, field), getattr(slow_mocap, field)), field
    fast_state, slow_state = decode_state(topics["/state"]), _decode_state_json(topics["/state"])
    assert fast_state.decoder == "fast" and len(fast_state) == 17 * len(topics["/state"])
    for field in ("t_ns", "ids", "ticks"):
        assert np.array_equal(getattr(fast_state, field), getattr(slow_state, field)), field
    assert fast_mocap.occluded.sum() == pytest.approx(0.2 * 360, abs=2)


def test_the_metadata_gait_is_checked_against_the_recorded_contacts(tmp_path: Path) -> None:
    path = _write(tmp_path, "mislabelled", gait="leg45", metadata={"contact_lag_rad": 0.3})
    result = analyze_trial(path)
    assert any("recorded contacts differ" in note for note in result.notes)
    gait = parse_gait("leg45")
    assert GaitGenerator(gait, 6).lag != pytest.approx(0.3)
    assert math.isfinite(result.step_length_m)


def test_a_marker_label_swap_is_rejected_as_outliers(tmp_path: Path) -> None:
    path = _write(tmp_path, "swap", gait="body60", swaps=((2, 3, 2.5, 3.0),))
    result = analyze_trial(path)
    report = result.to_dict()
    outliers = _excluded(report, "module marker samples (outliers)")
    assert outliers and outliers[0]["count"] >= 2 * int(0.5 * 360) - 4
    assert result.step_length_m == pytest.approx(result.prediction.step_length_m, rel=0.002)
    slip = result.robot_slip
    model = result.prediction.summary["slip"]
    assert abs(slip["fore_aft_index"] - model["fore_aft_index"]) < 0.03


def _n3_robot_data() -> dict:  # type: ignore[type-arg]
    """A 3-module robot config (none ships): the shipped n = 4 without its last module."""
    import yaml

    data = yaml.safe_load(default_robot_path(4).read_text(encoding="utf-8"))
    data.update(name="my-n3", n_modules=3, modules=data["modules"][:3])
    data["geometry"]["mass_kg"] = 0.75
    return data


def _write_robot(path: Path, data: dict) -> Path:  # type: ignore[type-arg]
    import yaml

    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _robot_of(tmp_path: Path, n: int):  # type: ignore[no-untyped-def]
    """A shipped robot, or for n = 3 `_n3_robot_data`."""
    if n != 3:
        return load_robot(default_robot_path(n))
    return load_robot(_write_robot(tmp_path / "my_n3.yaml", _n3_robot_data()))


@pytest.mark.parametrize("n", [3, 4])
def test_a_label_swap_on_a_robot_of_few_modules_is_left_out(tmp_path: Path, n: int) -> None:
    """review26R: with 3 or 4 markers two swapped ones are the median of the distances from the
    fit, so the outlier rule above never fired: a 0.5 s swap raised the slip path by 60 % (n 3)
    and 40 % (n 4), unsaid. The swap is found by trading the two labels back."""
    robot = _robot_of(tmp_path, n)
    paths = {}
    for label, swaps in (("clean", ()), ("swapped", ((1, 2, 2.3, 2.8),))):
        paths[label] = tmp_path / f"{label}.mcap"
        spec = SyntheticSpec(gait="body45", robot=robot, cycles=4.0, swaps=swaps, noise_m=0.0002)
        write_synthetic_trial(paths[label], spec)
    clean, swapped = (analyze_trial(paths[k]).to_dict() for k in ("clean", "swapped"))
    outliers = _excluded(swapped, "module marker samples (outliers)")
    assert outliers and outliers[0]["count"] >= 2 * int(0.5 * 360) - 4, swapped["excluded"]
    before, after = (r["slip"]["path_bl_per_cycle"] for r in (clean, swapped))
    assert after == pytest.approx(before, rel=0.01), f"slip path {before:.3f} -> {after:.3f}"


def test_foot_marker_gaps_that_cost_stance_intervals_point_to_kinematic_feet(
    tmp_path: Path,
) -> None:
    """With foot markers, a gap over 50 ms loses that foot's whole stance: the audit's trial kept
    7 of 16 feet, and nothing said that `--feet kinematic` keeps them all."""
    hidden = tuple((m, 0.6 + 0.5 * k, 0.75 + 0.5 * k) for m in (1, 3, 5) for k in range(10))
    path = _write(tmp_path, "gappy", gait="leg45", foot_markers="grip", foot_occlusions=hidden)
    auto = analyze_trial(path).to_dict()
    lost = [n for n in auto["notes"] if "lost to foot-marker gaps" in n]
    assert lost and "`--feet kinematic`" in lost[0], auto["notes"]
    from robot_ctl.analysis import AnalysisOptions

    kinematic = analyze_trial(path, AnalysisOptions(feet="kinematic")).to_dict()
    assert not any("foot-marker" in n for n in kinematic["notes"])
    unknown = [e for e in _excluded(kinematic, "stance intervals") if "unknown" in e["reason"]]
    assert not unknown, kinematic["excluded"]
    plain = analyze_trial(_write(tmp_path, "whole", gait="leg45", foot_markers="grip"))
    assert not any("foot-marker" in n for n in plain.to_dict()["notes"])


def test_frames_that_make_the_body_jump_are_noted_and_marker_noise_is_not(tmp_path: Path) -> None:
    """A recovered trial whose simulated OptiTrack went stale had the module markers jump 48 mm
    between frames (a 15.7 m/s body): analyze published its slip without a word."""
    from robot_ctl.analysis.track import MAX_BODY_SPEED_M_S, _body_jumps

    t = np.arange(10) / 360
    cog = np.zeros((10, 2))
    cog[:, 0] = 0.3 * t  # walking at 0.3 m/s
    cog[6:, 0] += 0.048  # then a 48 mm jump between frames 5 and 6
    jumps, fastest = _body_jumps(t, cog, np.ones(10, dtype=bool))
    assert jumps == 1 and fastest == pytest.approx(0.048 * 360 + 0.3, rel=1e-6)
    assert fastest > MAX_BODY_SPEED_M_S
    valid = np.ones(10, dtype=bool)
    valid[6:] = False
    assert _body_jumps(t, cog, valid) == (0, 0.0)
    noisy = analyze_trial(_write(tmp_path, "noisy", gait="body60", noise_m=0.0005)).to_dict()
    assert not any("m/s from the frame before" in n for n in noisy["notes"]), noisy["notes"]


def test_foot_markers_numbered_like_the_simulated_optitrack_are_found(tmp_path: Path) -> None:
    path = _write(tmp_path, "sim_feet", gait="leg45", foot_markers="grip", foot_bodies=True)
    result = analyze_trial(path)
    assert result.trial.marker_map.feet == tuple(
        ((6 + 2 * i - 1) << 16 | 1, (6 + 2 * i) << 16 | 1) for i in range(1, 7)
    )
    assert result.track.feet_from_markers
    assert result.robot_slip["path_bl_per_cycle"] < 1e-4  # gripping feet


def test_a_robot_that_stands_still_is_not_taken_for_a_stale_stream(tmp_path: Path) -> None:
    """body0 moves no joint: noise-free markers (the simulated OptiTrack's default) repeat bit
    for bit and are still real frames (once 2 of 3 were dropped, the trial refused as stale)."""
    path = _write(tmp_path, "still", gait="body0", cycles=3.0)
    report = analyze_trial(path).to_dict()
    assert not _excluded(report, "mocap frames (stale repeats)")
    assert report["step_length_m"] == pytest.approx(0.0, abs=1e-6)


def test_frames_that_repeat_stale_positions_are_left_out(tmp_path: Path) -> None:
    # 30 ms of repeats inside cycle 1 is bridged; 150 ms across t = 4 s (cycles 2|3) is not.
    path = _write(tmp_path, "stale", gait="body60", cycles=4.0, stale=((1.0, 1.03), (3.9, 4.05)))
    result = analyze_trial(path)
    report = result.to_dict()
    stale = _excluded(report, "mocap frames (stale repeats)")[0]
    assert stale["count"] == pytest.approx((0.03 + 0.15) * 360, abs=3)
    assert [row["valid"] for row in report["per_cycle"]] == [True, False, False, True]
    assert result.step_length_m == pytest.approx(result.prediction.step_length_m, rel=0.002)


def test_a_frame_with_a_joint_far_off_is_no_label_swap() -> None:
    """review26H: three markers end for end are the chain bent the other way at one joint: a
    frame whose joint is far off (a servo's direction wrong in the config) fitted 3x better with
    the end labels traded, and two of its three markers were dropped as a label swap."""
    from robot_ctl.analysis.track import _swapped_labels, fit_poses
    from robot_ctl.model.kinematics import module_chain

    true = np.radians([[1.0, 30.0]])  # the robot bends +30 deg at its second joint ...
    model = np.radians([[1.0, -30.0]])  # ... the joints say -30 deg (no marker swapped)
    markers, _ = module_chain(true, 0.17)
    shape, _ = module_chain(model, 0.17)
    residual = fit_poses(shape, markers)[3]
    assert residual[0] > 0.02  # a bad fit, as the large-residual note says
    swapped = _swapped_labels(shape, markers.copy(), residual)
    assert not swapped.any(), f"markers {np.flatnonzero(swapped[0])} taken for a label swap"


def test_a_trial_without_swaps_keeps_its_markers_with_a_wrong_joint_direction(
    tmp_path: Path,
) -> None:
    data = _n3_robot_data()
    robot = load_robot(_write_robot(tmp_path / "n3.yaml", data))
    data["modules"][2]["body"]["direction"] = -data["modules"][2]["body"].get("direction", 1)
    _write_robot(tmp_path / "flipped.yaml", data)
    path = tmp_path / "t.mcap"
    spec = SyntheticSpec(gait="body60", robot=robot, cycles=4.0, noise_m=0.0002, state=True)
    write_synthetic_trial(path, spec)
    report = analyze_trial(path, robot=tmp_path / "flipped.yaml").to_dict()
    outliers = [e for e in report["excluded"] if "outliers" in e["what"]]
    assert not outliers, outliers  # 712 samples "outliers" (356 frames lost) with no swap
    assert report["slip"]["path_bl_per_cycle"] is not None


def test_frames_without_marker_poses_are_blamed_on_their_source(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """A trial whose mocap frames mostly lack markers was told to check Motive's tracking, also
    when the frames came from the simulated OptiTrack, whose world had fallen behind on a busy
    machine (940 of 1395 frames without markers) or whose marker dropout hid them."""
    hidden_after_1s = tuple((m, 1.0, 10.0) for m in range(1, 6))
    motive = _write(tmp_path, "motive", occlusions=hidden_after_1s)
    assert main(["analyze", str(motive), "--no-plots"]) == ExitCode.DATA
    err = capfd.readouterr().err
    assert "fewer than two module markers" in err and "check that Motive tracked" in err, err
    everywhere = tuple((m, -2.0, 10.0) for m in range(1, 6))
    motive = _write(tmp_path, "motive_none", occlusions=everywhere)
    assert main(["analyze", str(motive), "--no-plots", "--markers", "rigid"]) == ExitCode.DATA
    err = capfd.readouterr().err
    assert "no mocap frame shows two or more module markers" in err, err
    assert "that Motive tracked the robot" in err
    trials = tmp_path / "sim"
    run = ["run", "--sim", "--gait", "body15", "--cycles", "1", "--freq", "2", "--no-telemetry"]
    world = tmp_path / "hidden.yaml"
    world.write_text("markers: {dropout_rate: 0.99, dropout_frames: 2000, seed: 1}\n")
    assert main([*run, "--world", str(world), "--record", str(trials)]) == 0
    err = capfd.readouterr().err  # the sidecar's warning had blamed a slow world alone
    assert "hold no measured marker" in err and "markers: dropout_rate 0.99" in err, err
    (sim,) = trials.glob("*.mcap")
    assert main(["analyze", str(sim), "--no-plots"]) == ExitCode.DATA
    err = capfd.readouterr().err
    assert "no mocap frame shows two or more module markers" in err, err
    assert "the simulated OptiTrack sent these frames without markers" in err
    assert "markers: dropout_rate in the --world file" in err and "Motive" not in err
