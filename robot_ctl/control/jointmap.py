"""Joint mapping: the paper's gait targets (rad) → servo joint angles (rad) → servo ticks.

The paper's module has a pair of rigidly connected legs; the robot drives the pair with one
retraction servo (fore/aft, about the module's vertical axis) and one lift servo (tilting the pair
about the module's long axis), plus the body servo at the front of the module. Mapping, with the
conventions of DESIGN.md (module frame: x toward the head, y to the left, z up; left foot on +y):

- body joint i (modules 2..n): angle = α_i. α_i > 0 turns module i counter-clockwise (seen from
  above) relative to module i-1.
- retraction: angle = θ_l, the paper's left-leg excursion; θ > 0 puts the left foot forward
  (toward the head). The right foot, on the same rigid pair, then has excursion −θ_l. That equals
  the paper's θ_r = θ_l(τ_c + π) exactly when the duty factor D = 0.5; for D ≠ 0.5 the robot's
  right foot follows −θ_l, not the paper's θ_r (`JointTargets.leg_r` is not used).
- lift: angle > 0 tilts the pair to press the left (+y) foot down and raise the right foot.
  angle = +lift_angle when only the left foot is in stance (c_l = 1, c_r = 0), −lift_angle when
  only the right one is, and 0 (both feet down) when both or neither are: one tilting servo cannot
  raise both feet, so with D < 0.5 the "both in swing" interval is spent with both feet down.

Each servo joint then maps to ticks as ticks = zero_offset + direction × angle / RAD_PER_TICK
(`robot_ctl.hal.units`), rounded. Ticks are never clipped here: a target outside a joint's limits
is a safety error, detected by `robot_ctl.control.safety` before anything is written.

The servo order (`servo_ids`) is fixed: module 1 lift, retract; then for each module 2..n body,
lift, retract. Every per-tick array in the control loop uses it.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from robot_ctl.config.robot import RobotConfig
from robot_ctl.hal.units import RAD_PER_TICK


class TargetsLike(Protocol):
    """What the joint map reads from the gait: `robot_ctl.gait.JointTargets` or `GaitSamples`."""

    @property
    def body(self) -> np.ndarray: ...
    @property
    def leg_l(self) -> np.ndarray: ...
    @property
    def contact_l(self) -> np.ndarray: ...
    @property
    def contact_r(self) -> np.ndarray: ...


class JointMap:
    """Fixed servo order for one robot, with vectorised rad ↔ tick conversion."""

    def __init__(self, robot: RobotConfig) -> None:
        self.robot = robot
        entries = robot.joints()
        self.joint_modules = np.array([index for index, _, _ in entries], dtype=np.int64)
        self.joint_kinds: tuple[str, ...] = tuple(kind for _, kind, _ in entries)
        self.joint_names: tuple[str, ...] = tuple(f"m{index}.{kind}" for index, kind, _ in entries)
        joints = [joint for _, _, joint in entries]
        self.servo_ids = np.array([j.servo_id for j in joints], dtype=np.int64)
        self.zero_ticks = np.array([j.zero_offset_ticks for j in joints], dtype=np.float64)
        self.direction = np.array([j.direction for j in joints], dtype=np.float64)
        self.min_ticks = np.array([j.min_ticks for j in joints], dtype=np.int64)
        self.max_ticks = np.array([j.max_ticks for j in joints], dtype=np.int64)
        kinds = np.array(self.joint_kinds)
        # Positions in the servo order of each kind; module k+1's entry at index k (body: k+2).
        self.body_index = np.flatnonzero(kinds == "body")
        self.lift_index = np.flatnonzero(kinds == "lift")
        self.retract_index = np.flatnonzero(kinds == "retract")
        self.lift_angle_rad = robot.lift_angle_rad
        self._ticks_per_rad = self.direction / RAD_PER_TICK

    @property
    def size(self) -> int:
        """Number of servos (3n − 1)."""
        return int(self.servo_ids.size)

    def index_of(self, servo_id: int) -> int:
        """Position of `servo_id` in the servo order; KeyError if not on this robot."""
        hits = np.flatnonzero(self.servo_ids == servo_id)
        if hits.size == 0:
            raise KeyError(f"servo {servo_id} is not part of robot {self.robot.name!r}")
        return int(hits[0])

    def lift_angles(self, contact_l: np.ndarray, contact_r: np.ndarray) -> np.ndarray:
        """Lift angles (rad): +lift if only the left foot is down, −lift if only the right, or 0."""
        return self.lift_angle_rad * (
            np.asarray(contact_l, dtype=np.float64) - np.asarray(contact_r, dtype=np.float64)
        )

    def to_radians(self, targets: TargetsLike) -> npt.NDArray[np.float64]:
        """Servo joint angles (rad) in servo order for gait targets of one tick or K samples.

        Shape (3n − 1,) for a `JointTargets`, (K, 3n − 1) for `GaitSamples`.
        """
        leg_l = np.asarray(targets.leg_l, dtype=np.float64)
        out = np.empty((*leg_l.shape[:-1], self.size), dtype=np.float64)
        out[..., self.body_index] = targets.body
        out[..., self.retract_index] = leg_l
        out[..., self.lift_index] = self.lift_angles(targets.contact_l, targets.contact_r)
        return out

    def to_ticks_float(self, angles_rad: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Unrounded ticks for servo joint angles (rad), in servo order; nothing clipped."""
        return self.zero_ticks + np.asarray(angles_rad, dtype=np.float64) * self._ticks_per_rad

    def to_ticks(self, angles_rad: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Goal ticks (rounded, NOT clipped) for servo joint angles (rad), in servo order.

        Out-of-limit values pass through unchanged; `robot_ctl.control.safety.check_ticks`
        refuses them.
        """
        return np.rint(self.to_ticks_float(angles_rad)).astype(np.int64)

    def from_ticks(self, ticks: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Servo joint angles (rad) for ticks in servo order (e.g. the present positions)."""
        return (np.asarray(ticks, dtype=np.float64) - self.zero_ticks) * (
            self.direction * RAD_PER_TICK
        )

    def servo_from_ticks(self, k: int, ticks: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Angles (rad) of the servo at index `k` in servo order for its ticks (any shape)."""
        return (np.asarray(ticks, dtype=np.float64) - self.zero_ticks[k]) * (
            self.direction[k] * RAD_PER_TICK
        )

    def rest_pose(self) -> npt.NDArray[np.float64]:
        """The rest pose in rad: body straight, legs lateral, both feet down (all joints 0)."""
        return np.zeros(self.size, dtype=np.float64)
