"""The world driven through the simulated servos: `run --sim` moves the body by the model's step
length, and a gait faster than the servos can follow loses step length. A robot's simulated
servos (`run --sim`, `sim bus`, `sim mocap`) start at its rest pose."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from children import run_robotctl

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.safety import check_gait
from robot_ctl.errors import ExitCode, UnsafeGaitError
from robot_ctl.gait import GaitGenerator, parse_gait
from sim_backend.world import (
    WorldConfig,
    make_servos,
    model_step_length,
    robot_servos,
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
    assert "--servo-rpm 114 is outside [1, 59]" in proc.stderr and "59 rpm" in proc.stderr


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


# -------------------------------------------- a calibrated robot's servos start at its rest pose

# servo id: (zero, direction, min, max ticks) of the joints `offset_robot` recalibrates
RECALIBRATED = {8: (300, 1, 181, 419), 4: (650, -1, 326, 974), 3: (400, -1, 161, 639)}


def offset_robot(tmp_path: Path) -> Path:
    """The shipped 4-module robot as a user may have calibrated theirs (review26R): module 3's
    lift (servo 8) with its horn turned, zero 300 and limits 181..419 (±35° as shipped), module
    2's body (servo 4) and module 1's retraction (servo 3) mounted reversed, zeros 650 and 400.
    `config check` accepts it; at 512 ticks servo 8 would stand outside its limits."""
    text = default_robot_path(4).read_text(encoding="utf-8")
    for servo, (zero, direction, lo, hi) in RECALIBRATED.items():
        text, found = re.subn(
            rf"\{{servo_id: +{servo},[^}}]*\}}",
            f"{{servo_id: {servo}, zero_offset_ticks: {zero}, direction: {direction}, "
            f"min_ticks: {lo}, max_ticks: {hi}}}",
            text,
        )
        assert found == 1
    path = tmp_path / "my_n4.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_robots_simulated_servos_start_at_its_rest_pose(tmp_path: Path) -> None:
    robot = load_robot(offset_robot(tmp_path))
    jm = JointMap(robot)
    servos = robot_servos(robot)
    assert list(servos) == robot.all_servo_ids()
    where = {i: s.present_position for i, s in servos.items()}
    assert where == {int(i): int(z) for i, z in zip(jm.servo_ids, jm.zero_ticks, strict=True)}
    assert where[8] == 300 and where[4] == 650
    pose = jm.to_radians(GaitGenerator(BODY60, robot.n_modules).at(1.0))
    posed = robot_servos(robot, pose_rad=pose)
    ticks = jm.to_ticks(pose)
    assert [posed[int(i)].present_position for i in jm.servo_ids] == list(ticks)
    # `sim bus --robot --baud 57600`: the servos listen at the bus's baud (2 Mbps / 35).
    assert {s.baud_register for s in robot_servos(robot, baud_register=34).values()} == {34}
    # Without a robot there is no rest pose to take: the centre tick.
    assert {s.present_position for s in make_servos([1, 2]).values()} == {512}


def test_the_offline_world_walks_a_calibrated_robot_as_the_shipped_one(tmp_path: Path) -> None:
    """Zero offsets and reversed servos change the ticks, not the motion."""
    mine = simulate_trial(load_robot(offset_robot(tmp_path)), BODY60, 1.0, 1, hz=100)
    shipped = simulate_trial(load_robot(default_robot_path(4)), BODY60, 1.0, 1, hz=100)
    assert mine.motion.cycle_steps_m == pytest.approx(shipped.motion.cycle_steps_m, abs=1e-9)


def test_run_sim_runs_a_robot_whose_zero_offsets_are_far_from_512(tmp_path: Path) -> None:
    """review26R: the simulated servos all started at 512 ticks, so `run --sim` refused such a
    robot (exit 3, servo 8 "outside its limits"; fix: move the joint by hand)."""
    robot = offset_robot(tmp_path)
    proc = run_robotctl(
        [
            "run", "--sim", "--robot", str(robot), "--gait", "body30", "--hz", "50",
            "--cycles", "0.1", "--no-telemetry",
        ],
        timeout_s=60,
    )  # fmt: skip
    assert "outside its limits" not in proc.stderr, proc.stderr
    assert proc.returncode == ExitCode.OK, proc.stderr


@contextmanager
def serving_pty(*args: str) -> Iterator[str]:
    """`robotctl ARGS` (a simulator serving a pty) for the block; yields the pty path."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "robot_ctl.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stdout is not None
        for _ in range(2):  # `sim bus` prints the pty first, `sim mocap` second
            line = proc.stdout.readline().strip()
            if line.startswith("/dev/"):
                break
        assert line.startswith("/dev/"), line
        yield line
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize(
    "command",
    [["sim", "bus"], ["sim", "mocap", "--serve-bus", "--command-port", "0"]],
    ids=["sim bus", "sim mocap"],
)
def test_the_simulators_serve_a_robots_servos_at_its_rest_pose(
    tmp_path: Path, command: list[str]
) -> None:
    from robot_ctl.hal.dynamixel_bus import DynamixelBus

    path = offset_robot(tmp_path)
    robot = load_robot(path)
    with (
        serving_pty(*command, "--robot", str(path)) as port,
        DynamixelBus(port, latency_timer_ms=10.0) as bus,
    ):
        where = {j.servo_id: bus.read(j.servo_id, "present_position") for *_, j in robot.joints()}
    assert where == {j.servo_id: j.zero_offset_ticks for *_, j in robot.joints()}
