"""The world driven through the simulated servos: `run --sim` moves the body by the model's step
length, and a gait faster than the servos can follow loses step length."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from children import run_robotctl

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.safety import check_gait
from robot_ctl.errors import ExitCode, UnsafeGaitError
from robot_ctl.gait import GaitGenerator, parse_gait
from sim_backend.world import (
    WorldConfig,
    model_step_length,
    simulate_trial,
)

ROBOT = load_robot(default_robot_path(6))
BODY60 = parse_gait("body60")
STEP_LINE = re.compile(
    r"step length per cycle: (?P<steps>[-+0-9. ]+) cm; mean (?P<mean>[-+0-9.]+) cm/cycle .* "
    r"vs model (?P<model>[-+0-9.]+) \((?P<err>[-+0-9.]+) %\)"
)


def run_sim(*flags: str) -> tuple[subprocess.CompletedProcess[str], re.Match[str]]:
    proc = run_robotctl(["run", "--sim", "--no-telemetry", *flags])
    assert proc.returncode == ExitCode.OK, proc.stdout + proc.stderr
    match = STEP_LINE.search(proc.stdout)
    assert match, proc.stdout
    return proc, match


def test_run_sim_body60_3_cycles_at_1hz_moves_head_first_by_the_model_step_length() -> None:
    proc, m = run_sim("--gait", "body60", "--freq", "1", "--cycles", "3")
    steps = [float(s) / 100 for s in m["steps"].split()]
    model = model_step_length(ROBOT, BODY60, 0.5)
    assert float(m["model"]) / 100 == pytest.approx(model, abs=1e-4)
    assert len(steps) == 3 and all(s > 0 for s in steps), f"head first: {steps}"
    mean = sum(steps) / 3
    assert mean == pytest.approx(model, rel=0.03), (
        f"sim {steps} m/cycle, mean {mean:.4f} vs model {model:.4f} ({m['err']} %)\n{proc.stdout}"
    )
    assert "travelled" in proc.stdout and "over 3.00 gait cycles" in proc.stdout
    # On μ 0.5 the model asks the middle body joint for 31 % of stall: said, for the real robot.
    assert "for 0.47 N·m at peak" in proc.stderr and "do not feel this load" in proc.stderr


def test_offline_world_agrees_with_the_model_within_3_percent_at_1hz() -> None:
    trial = simulate_trial(ROBOT, BODY60, 1.0, 2)
    model = model_step_length(ROBOT, BODY60, 0.5)
    step = trial.motion.cycle_steps_m[-1]
    assert step == pytest.approx(model, rel=0.03), f"{step:.4f} vs model {model:.4f}"


def test_a_gait_the_servos_cannot_follow_loses_step_length() -> None:
    """body60 at 1.5 Hz asks the body joints for up to 60° × 2π × 1.5 = 565 °/s: the robot's
    safety limit (600 °/s) lets it pass, but an AX-12A's no-load speed in the ROBOTIS e-manual is
    59 rpm = 354 °/s, the simulated servos' speed (Moving Speed's scale reaches 114 rpm, which the
    motor does not). So the joints fall behind, their swing shrinks and the body moves less; at
    0.5 Hz (188 °/s) the same servos keep up."""
    generator = GaitGenerator(BODY60, ROBOT.n_modules)
    check_gait(ROBOT, generator, freq_hz=1.5)  # passes the safety check
    with pytest.raises(UnsafeGaitError):
        check_gait(ROBOT, generator, freq_hz=1.7)
    model = model_step_length(ROBOT, BODY60, 0.5)
    slow = simulate_trial(ROBOT, BODY60, 0.5, 2)
    fast = simulate_trial(ROBOT, BODY60, 1.5, 2)
    loss_slow = 1 - slow.motion.cycle_steps_m[-1] / model
    loss_fast = 1 - fast.motion.cycle_steps_m[-1] / model
    assert loss_slow < 0.04, f"0.5 Hz: {loss_slow:.1%} below the model"
    assert loss_fast > 0.10, f"1.5 Hz: only {loss_fast:.1%} below the model"
    assert loss_fast > loss_slow + 0.08


def test_run_sim_at_a_frequency_the_servos_cannot_follow_prints_the_loss() -> None:
    proc, m = run_sim("--gait", "body60", "--freq", "1.5", "--cycles", "2", "--mu", "0.3")
    assert "warning: gait body60 at 1.5 Hz asks module" in proc.stderr, proc.stderr
    assert "at most 0.939 Hz keeps up" in proc.stderr, proc.stderr
    # About −16 % on a quiet machine; the real-time run varies with load (it once printed less
    # than −10 % in a loaded full suite), so the magnitude is checked offline above, on a fake
    # clock, and here only that the run shows and prints a clear loss.
    assert float(m["err"]) < -5.0, m.group(0)
    assert "N·m at peak" not in proc.stderr  # μ 0.3: 19 % of stall


def test_run_sim_measures_one_whole_cycle_at_1_5_hz() -> None:
    # One cycle at 1.5 Hz is 134 ticks at 200 Hz (133.3 rounded up): one whole cycle measured.
    proc, m = run_sim("--gait", "body60", "--freq", "1.5", "--cycles", "1")
    assert len(m["steps"].split()) == 1 and "over 1.00 gait cycles" in proc.stdout, proc.stdout
    assert "warning: gait body60 at 1.5 Hz" in proc.stderr, proc.stderr


def test_servos_faster_than_an_ax12a_are_refused() -> None:
    """The simulated servos turn at the e-manual's 59 rpm: `--servo-rpm` only slows them."""
    proc = subprocess.run(
        [sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--no-telemetry", "--gait",
         "body60", "--cycles", "1", "--servo-rpm", "114"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == ExitCode.USAGE, proc.stderr
    assert "--servo-rpm 114 is outside (0, 59]" in proc.stderr and "59 rpm" in proc.stderr


def test_dynamic_world_through_the_servos_moves_like_the_quasistatic_one() -> None:
    """The servo model moves in full-speed bursts; the dynamic world's shape lag smooths them
    (without it the body hardly moves: 3 mm/cycle)."""
    gait = parse_gait("body45")
    dynamic = simulate_trial(
        ROBOT, gait, 1.0, 1, config=WorldConfig(mu=0.6, model="dynamic", step_s=0.002)
    )
    quasi = simulate_trial(ROBOT, gait, 1.0, 1, config=WorldConfig(mu=0.6, step_s=0.002))
    d, q = dynamic.motion.cycle_steps_m[0], quasi.motion.cycle_steps_m[0]
    assert d == pytest.approx(q, rel=0.1), f"dynamic {d:.4f} m vs quasi-static {q:.4f} m"


def test_offline_trial_from_rest_ramps_in_and_measures_the_gait_cycles_only() -> None:
    trial = simulate_trial(ROBOT, BODY60, 1.0, 1, from_rest=True, config=WorldConfig(step_s=0.002))
    assert trial.t_gait_start > 0.5, "the ramp from rest takes time at 1 rad/s"
    model = model_step_length(ROBOT, BODY60, 0.5)
    assert trial.motion.cycle_steps_m[0] == pytest.approx(model, rel=0.05)


@pytest.mark.parametrize("name", ["leg29.997", "leg30"])
def test_a_slow_leg_dominated_gait_moves_by_the_model_step_length(name: str) -> None:
    """leg30 at 0.5 Hz turns the retraction servos at most 1.6 ticks per 5 ms write. Servos that
    stood in their compliance margin and then jumped at full speed moved the legs one at a time,
    each slipping instead of pushing (−27 % of the model, and 3 % less for 0.003° more
    amplitude); servos that follow the e-manual's compliance slope move them together."""
    gait = parse_gait(name)
    step = simulate_trial(ROBOT, gait, 0.5, 2).motion.cycle_steps_m[-1]
    model = model_step_length(ROBOT, gait, 0.5)
    assert step == pytest.approx(model, rel=0.03), f"{name}: {step:.4f} vs model {model:.4f}"
