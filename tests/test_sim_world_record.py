"""A `run --sim --record` trial carries the world it ran in (its `sim_world` metadata, the world
file and field CSV as attachments, the floor's μ), and `robotctl info` counts mocap frames
without any marker (a trial with 35 % such frames showed as clean)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from ports import free_udp_port

from robot_ctl import messages
from robot_ctl.cli import build_parser
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.trial import TrialPlan
from robot_ctl.errors import ExitCode
from robot_ctl.gait import parse_gait
from robot_ctl.record import TrialRecorder
from robot_ctl.record.info import format_info, trial_info
from robot_ctl.record.reader import open_trial
from sim_backend.obstacles import ObstacleField


def _metadata_of(argv: list[str]) -> dict:
    """`run`'s trial metadata for `argv` (a `run --sim` command line), as the recorder gets it."""
    from robot_ctl.cli.run import _trial_metadata
    from robot_ctl.cli.sim_world import SimRun

    args = build_parser().parse_args(argv)
    plan = TrialPlan(
        robot=load_robot(default_robot_path()),
        gait=parse_gait(args.gait),
        hz=args.hz,
        freq_hz=args.freq,
        cycles=args.cycles,
        duration_s=args.duration,
    )
    return _trial_metadata(args, plan, SimRun(args, plan))


def test_the_metadata_of_a_sim_trial_holds_the_worlds_mu_when_no_mu_was_given() -> None:
    meta = _metadata_of(["run", "--sim", "--gait", "body60", "--no-telemetry"])
    assert meta["mu"] == 0.5  # the world's default floor: analyze --table shows it
    world = meta["sim_world"]
    assert world["mu"] == 0.5 and world["model"] == "quasistatic" and world["field"] is None
    assert world["start_pose"] == {"x_m": 0.0, "y_m": 0.0, "heading_rad": 0.0}
    assert world["step_s"] == 0.001 and world["world_file"] is None
    assert world["servo_no_load_rad_s"] == pytest.approx(59 * 2 * math.pi / 60)
    assert world["markers"]["noise_m"] == 0.0 and world["markers"]["seed"] is None
    json.dumps(world)  # the recorder stores it as JSON


def test_a_recorded_sim_trial_carries_its_world_file_field_and_markers(tmp_path: Path) -> None:
    board = tmp_path / "board.csv"
    ObstacleField.generate(seed=1).save_csv(board)
    world = tmp_path / "world.yaml"
    world.write_text("mu: 0.3\nfield: {csv: board.csv}\nmarkers: {noise_mm: 0.2, seed: 7}\n")
    trials = tmp_path / "trials"
    ports = f"{free_udp_port()}:{free_udp_port()}"
    proc = subprocess.run(
        [
            sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--gait", "body15",
            "--hz", "50", "--cycles", "0.25", "--no-telemetry", "--record", str(trials),
            "--mocap-sim", ports, "--world", str(world), "--start", "0.2,0.1,90",
            "--servo-rpm", "45",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )  # fmt: skip
    assert proc.returncode == ExitCode.OK, proc.stderr
    (path,) = trials.glob("*.mcap")
    with open_trial(path) as trial:
        trial_meta = trial.metadata()["trial"]
        attachments = {a.name: a.data for a in trial.attachments()}
    assert json.loads(trial_meta["mu"]) == 0.3  # the world file's: --mu was not given
    recorded = json.loads(trial_meta["sim_world"])
    assert recorded["mu"] == 0.3 and recorded["world_file"] == str(world)
    assert recorded["start_pose"]["x_m"] == 0.2 and recorded["start_pose"]["y_m"] == 0.1
    assert recorded["start_pose"]["heading_rad"] == pytest.approx(math.pi / 2)
    assert recorded["servo_no_load_rad_s"] == pytest.approx(45 * 2 * math.pi / 60)
    assert recorded["markers"]["noise_m"] == pytest.approx(0.0002)
    assert recorded["markers"]["seed"] == 7
    field = recorded["field"]
    assert field["csv"] == str(board) and field["bricks"] == 120 and field["turn_deg"] == 90
    assert field["origin_m"] == pytest.approx([0.2 - 0.45, 0.1 - 0.55])  # along +y, S2
    assert recorded["attachments"] == {"world_file": "world.yaml", "field_csv": "board.csv"}
    assert attachments["world.yaml"] == world.read_bytes()
    assert attachments["board.csv"] == board.read_bytes()
    text = format_info(trial_info(path))
    assert "sim world: quasistatic, mu 0.3, start 0.2, 0.1 m heading 90 deg" in text, text
    assert "sim field: " in text and "120 bricks" in text and "turned 90 deg" in text
    assert "sim markers: noise 0.2 mm" in text and "seed 7" in text
    assert "board.csv (the field), world.yaml (the world file)" in text


T0 = 5_000_000_000_000
FRAME_NS = 2_777_778  # 360 FPS


def _marker(model: int, occluded: bool = False) -> dict:
    return {"id": model << 16 | 1, "pos": [0.1 * model, 0.0, 0.05], "occluded": occluded}


def test_info_counts_mocap_frames_without_any_measured_marker(tmp_path: Path) -> None:
    """Frames 100..199 carry no marker (a simulated world that fell behind), 300..349 only
    occluded ones (Motive lost them all); one occluded marker among seen ones is no loss."""
    path = tmp_path / "t.mcap"
    with TrialRecorder(path, {"gait": "body60"}) as rec:
        for k in range(600):
            t = T0 + k * FRAME_NS
            if 100 <= k < 200:
                markers: list[dict] = []
            elif 300 <= k < 350:
                markers = [_marker(1, True), _marker(2, True)]
            else:
                markers = [_marker(1), _marker(2, occluded=k % 2 == 0)]
            body = {"frame_number": k + 1, "labeled_markers": markers}
            rec.log("mocap", messages.encode("mocap", body, t), t)
    info = trial_info(path)
    mocap = info["mocap"]
    assert mocap["frames"] == 600 and mocap["frames_without_markers"] == 150
    # From the last frame with a marker (99) to the next (200): 101 frame periods.
    assert mocap["longest_without_markers_s"] == pytest.approx(101 * FRAME_NS / 1e9)
    assert mocap["gaps"] == 0  # the frames themselves came without a gap
    text = format_info(info)
    assert "mocap frames without any marker: 150 of 600 (25.0%)" in text, text
    assert "the longest time without one 0.281 s" in text


def test_info_of_a_stream_with_every_marker_seen_counts_none(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    with TrialRecorder(path, {"gait": "body60"}) as rec:
        for k in range(10):
            t = T0 + k * FRAME_NS
            body = {"frame_number": k + 1, "labeled_markers": [_marker(1)]}
            rec.log("mocap", messages.encode("mocap", body, t), t)
    info = trial_info(path)
    assert info["mocap"]["frames_without_markers"] == 0
    assert "without any marker" not in format_info(info)
