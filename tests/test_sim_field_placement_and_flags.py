"""`run --sim` and `sim mocap` flags: a default Lego field along the
start heading, clients the simulated OptiTrack cannot reach, a busy command port
named, flags that did nothing, `sim mocap --gait`'s joint-speed warning and a starved
sampler in words, and `sim mocap`'s own name on its errors."""

from __future__ import annotations

import json
import math
import socket
from pathlib import Path

import numpy as np
import pytest
from ports import free_udp_port

from robot_ctl.cli import build_parser, main
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.safety import check_gait, servo_speed_warning
from robot_ctl.errors import ExitCode
from robot_ctl.gait import GaitGenerator, parse_gait
from sim_backend.obstacles import ObstacleField

RUN = ["run", "--sim", "--gait", "body60", "--hz", "50", "--cycles", "0.2", "--no-telemetry"]


@pytest.fixture
def board(tmp_path: Path) -> Path:
    """The paper's board (seed 1) as tools/lego_field.py writes it."""
    path = tmp_path / "board.csv"
    ObstacleField.generate(seed=1).save_csv(path)
    return path


def _mocap(*flags: str) -> list[str]:
    """`sim mocap` on ports of this test's own, for 0.3 s."""
    return [
        "sim", "mocap", "--duration", "0.3", "--command-port", str(free_udp_port()),
        "--data-port", str(free_udp_port()), *flags,
    ]  # fmt: skip


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run `argv`; it must be refused with exit 2 before anything ran; returns stderr."""
    code = main(argv)
    captured = capsys.readouterr()
    assert code == ExitCode.USAGE, captured.err
    assert "Traceback" not in captured.err and "fix:" in captured.err, captured.err
    assert "NatNet" not in captured.out and "ramp" not in captured.out
    return captured.err


def _centres(field: ObstacleField) -> np.ndarray:
    """Brick centres (K, 2) in the world, m."""
    return field.brick_centres() + np.asarray(field.origin)


@pytest.mark.parametrize("heading_deg", [0, 90, 180, 270, -90, 30])
def test_the_default_field_lies_ahead_of_the_start_heading(board: Path, heading_deg: int) -> None:
    """The robot walks head first along its heading: the board's 1.5 m length lies that way,
    the start 0.55 m in from the near edge (it lay along world x, so at 90 deg
    the robot left it after 0.45 m)."""
    from robot_ctl.cli.sim_world import FIELD_FROM_EDGE_M, sim_setup

    start = (0.3, -0.2)
    args = build_parser().parse_args(
        ["sim", "mocap", "--field", str(board), "--start", f"{start[0]},{start[1]},{heading_deg}"]
    )
    setup = sim_setup(args, 6)
    field = setup.world.field
    low = np.asarray(field.origin)
    high = low + np.asarray(field.size_m)
    heading = math.radians(heading_deg)
    way = np.array([math.cos(heading), math.sin(heading)])
    for s in (-0.5, 0.0, 0.5, 0.9):  # from behind the start to 0.9 m ahead: over the board
        point = np.asarray(start) + s * way
        assert np.all(point > low) and np.all(point < high), (s, point, low, high)
    if heading_deg % 90 == 0:  # the near edge is 0.55 m behind the start, the far one 0.95 ahead
        near = np.asarray(start) - FIELD_FROM_EDGE_M * way
        far = np.asarray(start) + (1.5 - FIELD_FROM_EDGE_M) * way
        for edge in (near, far):
            on = np.isclose(edge, low, atol=1e-9) | np.isclose(edge, high, atol=1e-9)
            assert on.any(), (edge, low, high)
    # The same board, turned by a quarter turn: brick centres about its centre match.
    original = ObstacleField.load_csv(board)
    turn = math.radians(setup.field_turn_deg)
    rotation = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    want = (original.brick_centres() - 0.5 * np.asarray(original.size_m)) @ rotation.T
    got = _centres(field) - 0.5 * (low + high)
    assert sorted(map(tuple, np.round(want, 6))) == sorted(map(tuple, np.round(got, 6)))


def test_a_given_field_corner_keeps_the_board_as_the_csv_has_it(board: Path) -> None:
    from robot_ctl.cli.sim_world import sim_setup

    args = build_parser().parse_args(
        ["sim", "mocap", "--field", str(board), "--start", "0,0,90", "--field-origin", "1,2"]
    )
    setup = sim_setup(args, 6)
    assert setup.world.field.origin == (1.0, 2.0) and setup.field_turn_deg == 0
    np.testing.assert_array_equal(setup.world.field.bricks, ObstacleField.load_csv(board).bricks)


@pytest.mark.parametrize("command", ["run", "sim"])
def test_a_field_origin_without_a_field_is_refused(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = RUN if command == "run" else _mocap()
    err = _refused([*argv, "--field-origin", "1,2"], capsys)
    assert "--field-origin without a field" in err and "add --field CSV" in err, err


@pytest.mark.parametrize("command", ["run", "sim"])
def test_a_field_origin_is_bounded_as_the_world_files_origin_m(
    command: str, board: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = RUN if command == "run" else _mocap()
    err = _refused([*argv, "--field", str(board), "--field-origin", "2000,0"], capsys)
    assert "--field-origin 2000,0 is outside ±1000 m" in err, err


def test_sim_mocap_refuses_freq_without_a_gait_under_its_own_name(
    capsys: pytest.CaptureFixture[str],
) -> None:
    err = _refused([*_mocap(), "--freq", "1"], capsys)
    assert err.startswith("robotctl sim mocap: error: --freq without --gait"), err
    assert "add --gait NAME" in err


def test_sim_mocap_refuses_a_client_off_this_computer(capsys: pytest.CaptureFixture[str]) -> None:
    """The command port is on 127.0.0.1 and frames start at a CONNECT there: a client on
    another host never gets one (198.51.100.0/24 is TEST-NET-2: nobody's address)."""
    err = _refused([*_mocap(), "--client", "198.51.100.7"], capsys)
    assert "--client 198.51.100.7 is not a loopback address" in err, err
    assert "robotctl mocap record --server 127.0.0.1" in err


def test_sim_mocap_refuses_the_loopback_networks_broadcast_address(
    capsys: pytest.CaptureFixture[str],
) -> None:
    err = _refused([*_mocap(), "--client", "127.255.255.255"], capsys)
    assert "sends unicast only (a broadcast address" in err, err


def test_a_busy_command_port_under_run_sim_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        port = free_udp_port()
        taken.bind(("127.0.0.1", port))
        err = _refused([*RUN, "--mocap-sim", f"{port}:{free_udp_port()}"], capsys)
    assert f"cannot take command port {port} on 127.0.0.1: it is in use" in err, err
    assert "--world" not in err and "--mocap-sim" in err


def test_sim_mocap_gives_runs_joint_speed_warning(capsys: pytest.CaptureFixture[str]) -> None:
    robot = load_robot(default_robot_path())
    report = check_gait(robot, GaitGenerator(parse_gait("body60"), robot.n_modules), freq_hz=1)
    expected = servo_speed_warning(report, 1.0)
    assert expected is not None
    code = main([*_mocap(), "--gait", "body60", "--freq", "1"])
    captured = capsys.readouterr()
    assert code == ExitCode.OK, captured.err
    assert f"robotctl sim mocap: warning: {expected}" in captured.err, captured.err
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert "long_gap_s" in summary and "sampler_late" in summary


def _result(samples: int, late: int, long_gap_s: float) -> object:
    from sim_backend.sim_mocap import SimResult
    from sim_backend.world import WorldHistory

    t = np.arange(samples) * 0.001
    history = WorldHistory(t, np.zeros((samples, 3)), np.zeros((samples, 17)))
    return SimResult(history, samples_late=late, long_gap_s=long_gap_s)


def test_a_starved_sampler_is_said_in_words() -> None:
    from robot_ctl.cli.sim_world import sampler_warning

    text = sampler_warning(_result(6156, 1109, 0.0), 0.001)
    assert text is not None
    assert "late 1109 times in 6156 samples (18%)" in text and "quieter machine" in text
    gaps = sampler_warning(_result(10_000, 0, 0.2), 0.001)
    assert gaps is not None and "0.20 s of 10.0 s fell in gaps over 25 ms" in gaps
    assert sampler_warning(_result(10_000, 100, 0.01), 0.001) is None  # 1 %: a start-up's


def test_the_sampler_share_counts_the_samples_taken_not_those_the_history_kept() -> None:
    """A history past 20 s keeps every 10th old sample: 2000 late samples over 60 s at 1 ms are
    3.3 % (no warning), not 8.3 % of the 24000 kept."""
    from robot_ctl.cli.sim_world import sampler_warning
    from sim_backend.sim_mocap import SimResult
    from sim_backend.world import WorldHistory

    t = np.concatenate((np.arange(0.0, 40.0, 0.01), np.arange(40.0, 60.0, 0.001)))
    history = WorldHistory(t, np.zeros((t.size, 3)), np.zeros((t.size, 17)))
    assert sampler_warning(SimResult(history, samples_late=2000), 0.001) is None
