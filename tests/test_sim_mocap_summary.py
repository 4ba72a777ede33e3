"""The `run --sim` end summary (`run_summary`): gaits whose model does not move, and the warning
when the simulated OptiTrack served frames the world had not reached (a loaded machine)."""

from __future__ import annotations

import math
import re
import subprocess
import sys

import numpy as np
import pytest

from robot_ctl import messages
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.errors import ExitCode
from robot_ctl.gait import parse_gait
from sim_backend.sim_mocap import GaitWindow, SimResult, run_summary
from sim_backend.world import WorldConfig, WorldHistory, model_step_length, simulate_trial

ROBOT = load_robot(default_robot_path(6))
HZ, FREQ = 100.0, 0.5
T_GAIT = 0.1  # s: the first gait set point
STEP_LINE = re.compile(
    r"step length per cycle: (?P<steps>[-+0-9. ]+) cm; mean (?P<mean>[-+0-9.]+) cm/cycle .* "
    r"vs model (?P<model>[-+0-9.]+) (?P<versus>\(.*\))$"
)


def straight_run(speed_m_s: float) -> SimResult:
    """A world history moving head first at `speed_m_s` for 2.3 s (1 ms samples)."""
    t = np.arange(0.0, 2.3, 0.001)
    pose = np.column_stack((speed_m_s * t, np.zeros_like(t), np.zeros_like(t)))
    joints = np.zeros((t.size, 3 * ROBOT.n_modules))
    return SimResult(WorldHistory(t, pose, joints))


def one_cycle_window() -> GaitWindow:
    """Gait set points tick 0..200 at HZ from T_GAIT: one cycle at FREQ."""
    window = GaitWindow()
    for k in range(201):
        t_ns = round((T_GAIT + k / HZ) * 1e9)
        window("cmd", messages.encode("cmd", {"tick": k, "mode": "gait"}, t_ns), t_ns)
    return window


def summary_of(result: SimResult, gait: str) -> tuple[list[str], dict]:
    out = run_summary(result, one_cycle_window(), ROBOT, parse_gait(gait), FREQ, HZ, WorldConfig())
    return list(out.lines), out.figures


@pytest.mark.parametrize("gait", ["body0", "leg0", "hybrid0_0"])
def test_a_gait_whose_model_does_not_move_gets_a_step_line_without_percentage(gait: str) -> None:
    assert model_step_length(ROBOT, parse_gait(gait), 0.5) == 0.0
    lines, figures = summary_of(straight_run(0.0), gait)
    (step,) = [m for m in map(STEP_LINE.search, lines) if m]
    assert step["steps"].split() == ["+0.00"] and step["model"] == "+0.00"
    assert step["versus"] == "(the model does not move: no percentage)"
    assert "model step length +0.00 cm/cycle" in lines[0]
    assert math.isnan(figures["step_vs_model_pct"])
    assert figures["cycle_steps_m"] == [pytest.approx(0.0, abs=1e-12)]


def test_a_moving_model_still_gets_the_percentage() -> None:
    lines, figures = summary_of(straight_run(0.2), "body60")  # 0.4 m per 2 s cycle
    (step,) = [m for m in map(STEP_LINE.search, lines) if m]
    model = model_step_length(ROBOT, parse_gait("body60"), 0.5)
    expected = (0.4 / model - 1) * 100
    assert step["steps"].split() == ["+40.00"]
    assert step["versus"] == f"({expected:+.1f} %)"
    assert figures["step_vs_model_pct"] == pytest.approx(expected, abs=0.01)


def with_mocap(result: SimResult, served: int, stale: int, waited: int = 0) -> SimResult:
    result.server_stats = {"frames_sent": served, "late_frames": 0, "max_lateness_us": 0}
    result.frames_served, result.frames_stale, result.frames_waited = served, stale, waited
    result.max_stale_s = 0.25 if stale else 0.0
    return result


def test_many_stale_frames_give_a_warning_with_the_count_and_what_to_do() -> None:
    lines, figures = summary_of(with_mocap(straight_run(0.2), 3600, 1200, 1500), "body60")
    (warning,) = [line for line in lines if "stale" in line]
    assert warning.startswith("  warning: 1200 of 3600 simulated OptiTrack frames (33%) were stale")
    assert "up to 250 ms short" in warning
    assert "so they went out without markers" in warning
    assert "the simulated world fell behind on this machine" in warning.lower()
    assert "which analyze leaves out" in warning
    assert "rerun on a quieter machine or with a lower --hz" in warning
    assert "come from the world's own history" in warning
    assert figures["mocap_frames_stale"] == 1200 and figures["mocap_frames_served"] == 3600
    (optitrack,) = [line for line in lines if "simulated OptiTrack:" in line]
    assert "1500 waited for the world" in optitrack


@pytest.mark.parametrize("stale", [0, 36])  # 36 of 3600 is 1 %: not noticeable
def test_few_or_no_stale_frames_give_no_warning(stale: int) -> None:
    lines, _ = summary_of(with_mocap(straight_run(0.2), 3600, stale), "body60")
    assert not [line for line in lines if "stale" in line], lines
    (optitrack,) = [line for line in lines if "simulated OptiTrack:" in line]
    assert "waited" not in optitrack


def test_run_sim_with_a_gait_that_does_not_move_prints_its_summary() -> None:
    proc = subprocess.run(
        [
            sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--gait", "body0",
            "--modules", "4", "--hz", "50", "--cycles", "1", "--freq", "2", "--no-telemetry",
        ],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == ExitCode.OK, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    assert "vs model +0.00 (the model does not move: no percentage)" in proc.stdout, proc.stdout


def test_a_long_run_lists_its_first_and_last_cycles_not_every_one() -> None:
    """After 300 cycles the per-cycle line was 2.1 KB (no bound on an untimed run)."""
    t = np.arange(0.0, 40.3, 0.001)
    pose = np.column_stack((0.05 * t, np.zeros_like(t), np.zeros_like(t)))
    result = SimResult(WorldHistory(t, pose, np.zeros((t.size, 3 * ROBOT.n_modules))))
    window = GaitWindow()
    for k in range(20 * 200 + 1):  # 20 cycles at FREQ
        t_ns = round((T_GAIT + k / HZ) * 1e9)
        window("cmd", messages.encode("cmd", {"tick": k, "mode": "gait"}, t_ns), t_ns)
    out = run_summary(result, window, ROBOT, parse_gait("body60"), FREQ, HZ, WorldConfig())
    (line,) = [x for x in out.lines if "step length per cycle" in x]
    assert " … " in line and "(20 cycles)" in line and len(line) < 250, line
    assert len(out.figures["cycle_steps_m"]) == 20  # the figures keep every cycle


def test_a_field_run_says_which_cycles_left_the_board_and_their_mean_without_them() -> None:
    """body60 at 1 Hz leaves the 1.5 m board in its third cycle; the summary averaged the flat
    floor beyond it into its 'Lego field' step length without saying so."""
    from sim_backend.obstacles import ObstacleField

    board = ObstacleField.generate(seed=1)
    config = WorldConfig(field=board.placed((-0.55, -0.5 * board.size_m[1])))
    gait = parse_gait("body60")
    trial = simulate_trial(ROBOT, gait, 1.0, 4, hz=HZ, config=config)
    window = GaitWindow()
    for k in range(round(4 * HZ) + 1):
        t_ns = round((trial.t_gait_start + k / HZ) * 1e9)
        window("cmd", messages.encode("cmd", {"tick": k, "mode": "gait"}, t_ns), t_ns)
    result = SimResult(trial.world.history(), contact_steps=trial.world.contact_steps)
    out = run_summary(result, window, ROBOT, gait, 1.0, HZ, config)
    on_board = out.figures["field_on_board"]
    assert on_board[0] == 1.0 and on_board[-1] == 0.0, on_board
    assert out.figures["field_contact_s"][0] > 0
    assert out.figures["field_contact_s"][-1] == 0
    (warning,) = [line for line in out.lines if "off the board" in line]
    off = [c + 1 for c, share in enumerate(on_board) if share < 1.0]
    assert f"cycle(s) {off[0]}-4 ran partly or wholly off the board" in warning, warning
    steps = out.figures["cycle_steps_m"]
    whole = [s for s, share in zip(steps, on_board, strict=True) if share == 1.0]
    assert f"mean {sum(whole) / len(whole) * 100:+.2f} cm/cycle" in warning, warning
    assert "Lego field, per cycle: feet over the board 100%" in "\n".join(out.lines)


def test_a_flat_floor_run_has_no_field_lines() -> None:
    lines, figures = summary_of(straight_run(0.1), "body60")
    assert not any("board" in line for line in lines) and "field_on_board" not in figures
