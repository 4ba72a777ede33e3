"""Smooth moves between poses: into the gait's start pose and out of the gait to rest.

Pure part: `minimum_jerk`, `ramp_duration_s`, `ramp_between` (poses in rad). Bus part:
`ramp_into_gait` checks the gait (limits, self-collision, speed) BEFORE it touches the bus, then
holds the present pose, enables torque and ramps to the gait's start pose; `ramp_to_rest` ramps
from the present (or last commanded) pose to the rest pose and turns torque off.

A ramp follows the minimum-jerk profile s(u) = 10u³ − 15u⁴ + 6u⁵ (u = t/T ∈ [0, 1]): zero velocity
and acceleration at both ends. Its peak speed is 1.875·|Δq|/T, so the duration is chosen as
T = 1.875·max_j(|Δq_j| / v_max,j), the shortest time in which no joint exceeds its max speed.
Poses are radians in the joint map's servo order.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator

import numpy as np
import numpy.typing as npt

from robot_ctl.config.robot import RobotConfig
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.safety import GeneratorLike, SafetyReport, check_gait, check_ticks
from robot_ctl.errors import UnsafeGaitError
from robot_ctl.hal.bus import ServoBus

MIN_JERK_PEAK_SPEED = 1.875
"""Peak of ds/du for the minimum-jerk profile (at u = 1/2)."""


def minimum_jerk(u: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Minimum-jerk progress s(u) ∈ [0, 1] for normalised time u (clipped to [0, 1])."""
    x = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
    return x**3 * (10.0 + x * (-15.0 + 6.0 * x))


def ramp_duration_s(
    start_rad: npt.ArrayLike,
    end_rad: npt.ArrayLike,
    max_speed_rad_s: float | npt.ArrayLike,
    min_duration_s: float = 0.0,
) -> float:
    """Shortest minimum-jerk duration (s) from `start_rad` to `end_rad` within the max speeds."""
    speeds = np.asarray(max_speed_rad_s, dtype=np.float64)
    if not np.all(np.isfinite(speeds)) or np.any(speeds <= 0):
        raise ValueError(f"max joint speeds must be finite and > 0 rad/s, got {max_speed_rad_s!r}")
    delta = np.abs(np.asarray(end_rad, dtype=np.float64) - np.asarray(start_rad, dtype=np.float64))
    if not np.all(np.isfinite(delta)):
        raise ValueError("ramp poses must be finite")
    needed = MIN_JERK_PEAK_SPEED * float(np.max(delta / speeds, initial=0.0))
    return max(needed, float(min_duration_s))


def ramp_between(
    start_rad: npt.ArrayLike,
    end_rad: npt.ArrayLike,
    max_speed_rad_s: float | npt.ArrayLike,
    rate_hz: float,
    min_duration_s: float = 0.0,
) -> Iterator[npt.NDArray[np.float64]]:
    """Yield poses (rad) at `rate_hz` moving smoothly from `start_rad` to `end_rad`.

    The first pose is one tick after the start, the last is exactly `end_rad` (yielded once even
    when the poses are equal). No joint exceeds its `max_speed_rad_s`: the duration comes from
    `ramp_duration_s`, rounded up to whole ticks.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"ramp rate must be > 0 Hz, got {rate_hz!r}")
    start = np.asarray(start_rad, dtype=np.float64)
    end = np.asarray(end_rad, dtype=np.float64)
    if start.shape != end.shape:
        raise ValueError(f"ramp poses differ in shape: {start.shape} vs {end.shape}")
    duration = ramp_duration_s(start, end, max_speed_rad_s, min_duration_s)
    ticks = max(1, math.ceil(duration * rate_hz - 1e-9))
    delta = end - start
    for k in range(1, ticks):
        yield start + float(minimum_jerk(k / ticks)) * delta
    yield end.copy()


def ramp_poses(
    start_rad: npt.ArrayLike,
    end_rad: npt.ArrayLike,
    max_speed_rad_s: float | npt.ArrayLike,
    rate_hz: float,
    min_duration_s: float = 0.0,
) -> npt.NDArray[np.float64]:
    """All poses of `ramp_between` as one (N, joints) array."""
    return np.array(
        list(ramp_between(start_rad, end_rad, max_speed_rad_s, rate_hz, min_duration_s))
    )


def present_pose(bus: ServoBus, jointmap: JointMap) -> npt.NDArray[np.float64]:
    """Present joint angles (rad, servo order), read servo by servo.

    Raises UnsafeGaitError if a joint sits outside its limits (moved by hand past them): ramping
    from there would start with goals the servo refuses; move it back with torque off first.
    """
    ticks = np.array(
        [bus.read(int(servo_id), "present_position") for servo_id in jointmap.servo_ids],
        dtype=np.int64,
    )
    outside = (ticks < jointmap.min_ticks) | (ticks > jointmap.max_ticks)
    if outside.any():
        j = int(np.flatnonzero(outside)[0])
        raise UnsafeGaitError(
            f"module {int(jointmap.joint_modules[j])} {jointmap.joint_kinds[j]} (servo "
            f"{int(jointmap.servo_ids[j])}) is at {int(ticks[j])} ticks, outside its limits "
            f"{jointmap.min_ticks[j]}..{jointmap.max_ticks[j]}; nothing was moved",
            "with torque off, move the joint back inside its range by hand, then start again",
        )
    return jointmap.from_ticks(ticks)


def drive_ramp(
    bus: ServoBus,
    jointmap: JointMap,
    start_rad: npt.ArrayLike,
    end_rad: npt.ArrayLike,
    max_speed_rad_s: float | npt.ArrayLike,
    rate_hz: float,
    *,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> npt.NDArray[np.float64]:
    """Send a minimum-jerk ramp as one SYNC_WRITE per tick on absolute deadlines; returns the end.

    Every pose is checked against the joint limits (`check_ticks`) before it is written.
    """
    t0 = clock()
    pose = np.asarray(start_rad, dtype=np.float64)
    for k, pose in enumerate(ramp_between(start_rad, end_rad, max_speed_rad_s, rate_hz), 1):
        ticks = jointmap.to_ticks(pose)
        check_ticks(jointmap, ticks)
        bus.write_goals(jointmap.servo_ids.tolist(), ticks.tolist())
        delay = t0 + k / rate_hz - clock()
        if delay > 0:
            sleep(delay)
    return pose


def ramp_into_gait(
    bus: ServoBus,
    robot: RobotConfig,
    generator: GeneratorLike,
    rate_hz: float,
    *,
    phase_rad: float = 0.0,
    freq_hz: float | None = None,
    enable_torque: bool = True,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> SafetyReport:
    """Check the gait, then move the robot smoothly from its present pose to the gait's pose.

    Order: `check_gait` (raises UnsafeGaitError/ConfigError before any bus traffic) → read the
    present pose → write it as the goal (so enabling torque does not jump) → torque on → ramp at
    the robot's max joint speed to the pose at `phase_rad`. Returns the safety report.
    """
    report = check_gait(robot, generator, freq_hz=freq_hz)
    jointmap = JointMap(robot)
    start = present_pose(bus, jointmap)
    bus.write_goals(jointmap.servo_ids.tolist(), jointmap.to_ticks(start).tolist())
    if enable_torque:
        bus.set_torque(jointmap.servo_ids.tolist(), True)
    target = jointmap.to_radians(generator.sample(np.array([phase_rad])))[0]
    drive_ramp(
        bus,
        jointmap,
        start,
        target,
        robot.safety.max_joint_speed_rad_s,
        rate_hz,
        clock=clock,
        sleep=sleep,
    )
    return report


def ramp_to_rest(
    bus: ServoBus,
    robot: RobotConfig,
    rate_hz: float,
    *,
    from_rad: npt.ArrayLike | None = None,
    torque_off: bool = True,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> None:
    """Ramp from `from_rad` (default: the present pose) to the rest pose, then torque off.

    The rest pose is all joints at 0: body straight, legs lateral, both feet down.
    """
    jointmap = JointMap(robot)
    start = present_pose(bus, jointmap) if from_rad is None else np.asarray(from_rad, float)
    drive_ramp(
        bus,
        jointmap,
        start,
        jointmap.rest_pose(),
        robot.safety.max_joint_speed_rad_s,
        rate_hz,
        clock=clock,
        sleep=sleep,
    )
    if torque_off:
        bus.set_torque(jointmap.servo_ids.tolist(), False)
