"""Safety before motion: joint limits, the self-collision envelope, joint speed, slew limiting.

`check_gait(robot, generator)` evaluates a gait over one full cycle on a fine phase grid and
refuses it (`UnsafeGaitError`, naming the module, phase and the limit or clearance that failed)
if any servo target leaves its joint limits, if neighbouring modules' legs and bodies come closer
than the robot's clearance margin, or (given a gait frequency) if a joint would have to turn
faster than the robot's max joint speed. It runs before any servo is written.

Self-collision envelope (2-D, seen from above; conservative: the lift tilt, which shortens a
leg's horizontal reach, is ignored). For each pair of neighbouring modules i, i+1, in a frame with
body joint i+1 at the origin and module i's axis along +x:

- module i spans [0, L]·x̂, module i+1 spans [−L, 0]·û with û = (cos α, sin α), α = α_{i+1} the
  body joint angle; L = `geometry.module_length_m` (the pitch);
- each body is a capsule of radius `body_width_m`/2 along its centreline;
- each module's leg pair turns about the retraction axis on the centreline at the module centre
  (+ `leg_mount_x_m` toward the head); the left leg runs from the axis to the foot,
  ℓ·(sin θ û + cos θ v̂) with v̂ the module's left normal, θ the retraction angle, ℓ =
  `leg_length_m`; the right leg is the same bar on the other side (excursion −θ). Legs are
  capsules of radius `leg_width_m`/2;
- checked on both sides: leg i vs leg i+1, leg i+1 vs body i, leg i vs body i+1. The surface
  distance must stay ≥ `safety.collision_clearance_m`.

Body–body contact at a joint is bounded by the body joints' limits. Modules two or more apart
(`distant_clearances`) are checked for every contact, bodies included, on the whole chain in
module 1's frame: a long, slow spatial wave (small ξ) at a high body amplitude curls the body back
onto itself (n = 8, ξ = 0.6, 60°: the head meets the tail) while every neighbour pair stays clear.
"""

from __future__ import annotations

import math
import shlex
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from robot_ctl.config.robot import MAX_SERVO_SPEED_DEG_S, RobotConfig
from robot_ctl.control.jointmap import JointMap, TargetsLike
from robot_ctl.errors import ConfigError, UnsafeGaitError
from robot_ctl.gait.params import GaitParams, gait_at, require_resolved_wave
from robot_ctl.hal.errors import AlarmBits
from robot_ctl.hal.units import RATED_NO_LOAD_RPM, rpm_to_rad_s
from robot_ctl.model.kinematics import body_segments, modules_two_apart, segment_distances

DEFAULT_SAMPLES = 360
RATE_SAMPLES = 8192
"""Phases the joint-speed check differentiates over: a duty factor near 0 or 1 makes a leg
sweep its stance (or swing) in a sliver of the cycle, whose peak rate 360 phases missed by 7 %
(D = 0.01)."""
TWO_PI = 2.0 * math.pi


class GeneratorLike(Protocol):
    """What the safety check needs from `robot_ctl.gait.GaitGenerator`."""

    @property
    def n_modules(self) -> int: ...

    def sample(self, tau_b: np.ndarray) -> TargetsLike: ...


@dataclass(frozen=True)
class SafetyReport:
    """Result of a passed `check_gait`: the tightest margins found over one cycle."""

    gait: str
    robot: str
    samples: int
    min_clearance_m: float
    min_clearance_where: str
    min_clearance_phase_rad: float  # body phase τ_b of the closest approach
    min_limit_margin_ticks: int
    min_limit_margin_joint: str
    peak_rate_rad_per_rad: float  # max |dq/dτ| over the non-lift joints
    peak_rate_joint: str
    max_frequency_hz: float  # highest gait frequency within the robot's max joint speed

    def summary(self) -> str:
        """Human-readable lines of the margins."""
        freq = hz_at_most(self.max_frequency_hz)
        return "\n".join(
            [
                f"gait {self.gait} is safe on {self.robot} ({self.samples} phases checked)",
                f"  closest approach {self.min_clearance_m * 1000:.1f} mm: "
                f"{self.min_clearance_where} at phase "
                f"{math.degrees(self.min_clearance_phase_rad):.1f} deg",
                f"  tightest joint limit margin {self.min_limit_margin_ticks} ticks "
                f"({self.min_limit_margin_joint})",
                f"  fastest joint {self.peak_rate_joint}; max gait frequency {freq} within the "
                f"safety speed limit; an AX-12A ({RATED_NO_LOAD_RPM:g} rpm at 12 V) keeps up to "
                f"{hz_at_most(rated_keep_up_hz(self))}",
            ]
        )


# -- geometry ----------------------------------------------------------------------------------


CHECK_NAMES = (
    "left legs of modules {i} and {j}",
    "left leg of module {j} and body of module {i}",
    "left leg of module {i} and body of module {j}",
    "right legs of modules {i} and {j}",
    "right leg of module {j} and body of module {i}",
    "right leg of module {i} and body of module {j}",
)


def clearances(
    robot: RobotConfig, body_rad: npt.ArrayLike, retract_rad: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Surface clearances (m) of the collision envelope, shape (K, n − 1, 6).

    body_rad: (K, n − 1) body joint angles α_2..α_n; retract_rad: (K, n) retraction angles of
    modules 1..n. Axis 1 is the neighbour pair (modules i, i+1 at index i − 1); axis 2 follows
    `CHECK_NAMES`. Negative values are overlaps.
    """
    g = robot.geometry
    alpha = np.atleast_2d(np.asarray(body_rad, dtype=np.float64))
    theta = np.atleast_2d(np.asarray(retract_rad, dtype=np.float64))
    pitch, leg = g.module_length_m, g.leg_length_m
    r_leg, r_body = g.leg_width_m / 2, g.body_width_m / 2

    ones, zeros = np.ones_like(alpha), np.zeros_like(alpha)
    u_front = np.stack([ones, zeros], axis=-1)
    u_back = np.stack([np.cos(alpha), np.sin(alpha)], axis=-1)
    hip_front = (0.5 * pitch + g.leg_mount_x_m) * u_front
    hip_back = (g.leg_mount_x_m - 0.5 * pitch) * u_back
    leg_front = leg * _leg_direction(u_front, theta[:, :-1])
    leg_back = leg * _leg_direction(u_back, theta[:, 1:])
    origin = np.zeros_like(u_front)
    body_front, body_back = pitch * u_front, -pitch * u_back

    out = np.empty((*alpha.shape, 6), dtype=np.float64)
    for side, sign in enumerate((1.0, -1.0)):
        lf, lb = sign * leg_front, sign * leg_back
        out[..., 3 * side] = segment_distances(hip_front, lf, hip_back, lb) - 2 * r_leg
        out[..., 3 * side + 1] = (
            segment_distances(hip_back, lb, origin, body_front) - r_leg - r_body
        )
        out[..., 3 * side + 2] = (
            segment_distances(hip_front, lf, origin, body_back) - r_leg - r_body
        )
    return out


BODY, LEFT_LEG, RIGHT_LEG = 0, 1, 2
_PART_NAMES = ("body", "left leg", "right leg")
DISTANT_CHECKS = (
    (BODY, BODY),
    (LEFT_LEG, LEFT_LEG),
    (RIGHT_LEG, RIGHT_LEG),
    (LEFT_LEG, RIGHT_LEG),
    (RIGHT_LEG, LEFT_LEG),
    (LEFT_LEG, BODY),
    (RIGHT_LEG, BODY),
    (BODY, LEFT_LEG),
    (BODY, RIGHT_LEG),
)
"""The contacts `distant_clearances` checks (axis 2): (part of module i, part of module j)."""


def _part_widths(robot: RobotConfig) -> npt.NDArray[np.float64]:
    """The widths (m) of a module's body, left leg and right leg (index BODY, LEFT_LEG, ...)."""
    g = robot.geometry
    return np.array([g.body_width_m, g.leg_width_m, g.leg_width_m])


def distant_pairs(n_modules: int) -> list[tuple[int, int]]:
    """The module pairs (i, j), 1-based, i < j, two or more modules apart."""
    return [(i + 1, j + 1) for i, j in modules_two_apart(n_modules)]


def distant_check_name(pair: tuple[int, int], check: int) -> str:
    """'left leg of module 1 and body of module 8' for a `distant_clearances` entry."""
    (i, j), (part_i, part_j) = pair, DISTANT_CHECKS[check]
    if part_i == part_j:
        plural = "bodies" if part_i == BODY else f"{_PART_NAMES[part_i]}s"
        return f"{plural} of modules {i} and {j}"
    return f"{_PART_NAMES[part_i]} of module {i} and {_PART_NAMES[part_j]} of module {j}"


def distant_clearances(
    robot: RobotConfig, body_rad: npt.ArrayLike, retract_rad: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Surface clearances (m) between modules two or more apart, shape (K, P, 9).

    body_rad: (K, n − 1) body joint angles α_2..α_n; retract_rad: (K, n) retraction angles.
    Axis 1 follows `distant_pairs(n)`, axis 2 `DISTANT_CHECKS`. Negative values are overlaps.
    """
    g = robot.geometry
    alpha = np.atleast_2d(np.asarray(body_rad, dtype=np.float64))
    theta = np.atleast_2d(np.asarray(retract_rad, dtype=np.float64))
    centers, axes, body_start, body_span = body_segments(alpha, g.module_length_m)
    hips = centers + g.leg_mount_x_m * axes
    left = g.leg_length_m * _leg_direction(axes, theta)
    starts = np.stack([body_start, hips, hips], axis=-2)
    spans = np.stack([body_span, left, -left], axis=-2)
    radius = _part_widths(robot) / 2

    pairs = np.array(modules_two_apart(theta.shape[-1]), dtype=np.intp).reshape(-1, 2)
    parts = np.array(DISTANT_CHECKS, dtype=np.intp)
    mi, mj = pairs[:, None, 0], pairs[:, None, 1]  # (P, 1) against parts (9,)
    pi, pj = parts[None, :, 0], parts[None, :, 1]
    gap = segment_distances(
        starts[:, mi, pi], spans[:, mi, pi], starts[:, mj, pj], spans[:, mj, pj]
    )
    return gap - radius[pi] - radius[pj]


def _surface_allowance(robot: RobotConfig, check: int) -> float:
    """The half widths (m) `clearances` subtracts for check `check` (axis 2): two legs' for a
    leg–leg check, a leg's and the body's for a leg–body one."""
    g = robot.geometry
    return g.leg_width_m if check % 3 == 0 else (g.leg_width_m + g.body_width_m) / 2


def _leg_direction(axis: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Unit vector of the left leg: sin θ along the module axis plus cos θ along its left normal."""
    normal = np.stack([-axis[..., 1], axis[..., 0]], axis=-1)
    return np.sin(theta)[..., None] * axis + np.cos(theta)[..., None] * normal


# -- checks ------------------------------------------------------------------------------------


def check_ticks(jointmap: JointMap, ticks: npt.ArrayLike) -> None:
    """Raise UnsafeGaitError if any goal tick (servo order) lies outside its joint's limits.

    The per-tick guard of the control loop, after slew limiting and before the bus write.
    """
    values = np.asarray(ticks)
    if (values < jointmap.min_ticks).any() or (values > jointmap.max_ticks).any():
        excess = np.maximum(jointmap.min_ticks - values, values - jointmap.max_ticks)
        k = int(np.argmax(excess))
        raise UnsafeGaitError(
            f"goal {int(values[k])} ticks for {_joint_label(jointmap, k)} is outside its limits "
            f"{jointmap.min_ticks[k]}..{jointmap.max_ticks[k]}; that goal was not sent",
            "a bug: the gait passed its safety check; report it with the trial file, and check "
            f"the joint limits in {jointmap.robot.source}",
        )


def check_start_positions(jointmap: JointMap, ticks: npt.ArrayLike) -> None:
    """Raise ConfigError if any servo's present position (ticks, servo order) lies outside its
    joint's limits: the trial would start out of range. Checked before torque is switched on."""
    values = np.asarray(ticks)
    excess = np.maximum(jointmap.min_ticks - values, values - jointmap.max_ticks)
    outside = np.flatnonzero(excess > 0)
    if outside.size == 0:
        return
    where = "; ".join(
        f"{_joint_label(jointmap, int(k))} is at {int(values[k])} ticks, outside its limits "
        f"{jointmap.min_ticks[k]}..{jointmap.max_ticks[k]}"
        for k in outside
    )
    raise ConfigError(
        f"{where}; nothing was switched on",
        "with torque off, move the joint into its range by hand; if it is where it should be, "
        f"correct its zero_offset_ticks or limits in {jointmap.robot.source}",
    )


def check_servo_settings(
    jointmap: JointMap,
    cw_limits: npt.ArrayLike,
    ccw_limits: npt.ArrayLike,
    status_return_levels: npt.ArrayLike,
    shutdown_masks: npt.ArrayLike,
) -> None:
    """Raise ConfigError, before torque on, for servo EEPROM settings that would make the servos
    disobey the gait or harm themselves: wheel mode (CW and CCW Angle Limit 0: the servo turns
    without end instead of holding goals), angle limits narrower than the joint's (the servo
    stops short of the gait's goals, and no status reply to a SYNC_WRITE says so), a Status
    Return Level below 2 (no replies to writes: torque on would look like a bus fault) and a
    Shutdown mask without overheating (a stalled servo would go on driving while it burns, the
    setting `firmware` refuses to write). Arrays in servo order."""
    cw, ccw = np.asarray(cw_limits), np.asarray(ccw_limits)
    srl = np.asarray(status_return_levels)
    shutdown = np.asarray(shutdown_masks)
    problems = []
    for k in range(len(jointmap.servo_ids)):
        label = _joint_label(jointmap, k)
        low, high = int(jointmap.min_ticks[k]), int(jointmap.max_ticks[k])
        if cw[k] == 0 and ccw[k] == 0:
            problems.append(
                f"{label} is in wheel mode (CW and CCW Angle Limit 0): it would turn without "
                "end, not hold its goals"
            )
        elif cw[k] > low or ccw[k] < high:
            problems.append(
                f"{label} has angle limits {int(cw[k])}..{int(ccw[k])} ticks, narrower than its "
                f"joint's {low}..{high}: it would stop short of the gait's goals"
            )
        if srl[k] < 2:
            problems.append(
                f"{label} is at Status Return Level {int(srl[k])} (it does not answer writes)"
            )
        if not int(shutdown[k]) & AlarmBits.OVERHEATING:
            problems.append(
                f"{label} has Shutdown mask {int(shutdown[k])} without overheating (4): it would "
                "keep its torque on while it overheats"
            )
    if problems:
        raise ConfigError(
            "; ".join(problems) + "; nothing was switched on",
            "`robotctl firmware apply --port PORT --robot "
            f"{shlex.quote(str(jointmap.robot.source))}` writes the "
            "joints' angle limits, Status Return Level 2 and the Shutdown mask (with torque off)",
        )


def check_gait(
    robot: RobotConfig,
    generator: GeneratorLike,
    samples: int = DEFAULT_SAMPLES,
    *,
    freq_hz: float | None = None,
) -> SafetyReport:
    """Check a gait over one cycle (`samples` phases τ_b = 2πk/K, and finer phases around each
    joint's peaks, which the run may command and round past a limit) on `robot`.

    Raises UnsafeGaitError naming module, joint, phase (deg) and the value and limit for a joint
    limit; the modules, side, phase and clearance (m) for the collision envelope; the joint and
    the highest safe frequency when `freq_hz` (gait cycles/s) would need a joint faster than
    `robot.safety.max_joint_speed_rad_s`. Raises ConfigError if the gait is built for another
    number of modules. Returns the margins found.
    """
    if generator.n_modules != robot.n_modules:
        raise ConfigError(
            f"the gait is built for {generator.n_modules} modules but robot {robot.name} "
            f"({robot.source}) has {robot.n_modules}",
            f"build the gait for {robot.n_modules} modules or pass the matching --robot",
        )
    params = getattr(generator, "params", None)
    if params is not None:
        require_resolved_wave(params, robot.n_modules)
        require_one_foot_down(params)
    if samples < 8:
        raise ValueError(f"check_gait needs at least 8 samples, got {samples}")
    name = _gait_name(generator)
    jointmap = JointMap(robot)
    check_rest_pose(robot, jointmap)
    tau = TWO_PI * np.arange(samples) / samples
    targets = generator.sample(tau)
    angles = jointmap.to_radians(targets)

    extreme_tau = _near_extremes(tau, angles)
    extreme_angles = jointmap.to_radians(generator.sample(extreme_tau))
    margin_ticks, margin_joint = _check_limits(
        robot,
        jointmap,
        np.concatenate((angles, extreme_angles)),
        np.concatenate((tau, extreme_tau)),
        name,
    )
    min_clear, where, k, allowance, near_clear = _closest_approach(robot, angles, jointmap)
    phase_deg = 360.0 * float(k) / samples
    required = robot.safety.collision_clearance_m
    if min_clear < required:
        fix = _collision_fix(curled=min_clear < near_clear, neighbours=near_clear < required)
        if params is not None:
            fix += _largest_clear(robot, jointmap, params, tau)
        raise UnsafeGaitError(
            f"gait {name} on robot {robot.name}: the {where} {_contact(min_clear, allowance)} "
            f"at phase {phase_deg:.1f} deg (clearance {min_clear:.4f} m, at least "
            f"{required:.4f} m required); nothing was written",
            fix,
        )

    peak, peak_joint, max_freq = _peak_rate(robot, jointmap, generator)
    if freq_hz is not None and freq_hz > max_freq:
        speed = TWO_PI * freq_hz * peak
        raise UnsafeGaitError(
            f"gait {name} at {freq_hz:g} Hz on robot {robot.name}: {peak_joint} would turn at "
            f"{math.degrees(speed):.0f} deg/s, above the max joint speed "
            f"{math.degrees(robot.safety.max_joint_speed_rad_s):.0f} deg/s; nothing was written",
            f"lower --freq to at most {hz_at_most(max_freq)}"
            + (
                ", or raise safety.max_joint_speed_deg_s in the robot config if the servos can "
                "follow"
                if speed <= math.radians(MAX_SERVO_SPEED_DEG_S)
                else f" (no AX-12A turns at that speed: the config allows at most "
                f"{MAX_SERVO_SPEED_DEG_S:.0f} deg/s)"
            ),
        )
    return SafetyReport(
        gait=name,
        robot=robot.name,
        samples=samples,
        min_clearance_m=min_clear,
        min_clearance_where=where,
        min_clearance_phase_rad=TWO_PI * k / samples,
        min_limit_margin_ticks=margin_ticks,
        min_limit_margin_joint=margin_joint,
        peak_rate_rad_per_rad=peak,
        peak_rate_joint=peak_joint,
        max_frequency_hz=max_freq,
    )


def _closest_approach(
    robot: RobotConfig, angles: np.ndarray, jointmap: JointMap
) -> tuple[float, str, int, float, float]:
    """The worst contact of the collision envelope over the samples `angles` (K, servos, rad):
    its clearance (m), its name, its sample, the widths its clearance subtracts (m), and the
    closest approach of neighbouring modules alone (m)."""
    body, retract = angles[:, jointmap.body_index], angles[:, jointmap.retract_index]
    near = clearances(robot, body, retract)
    k, pair, check = np.unravel_index(int(np.argmin(near)), near.shape)
    worst = (
        float(near[k, pair, check]),
        CHECK_NAMES[check].format(i=pair + 1, j=pair + 2),
        int(k),
        _surface_allowance(robot, int(check)),
        float(near.min()),
    )
    far = distant_clearances(robot, body, retract)
    if far.size and far.min() < worst[0]:
        k, pair, check = np.unravel_index(int(np.argmin(far)), far.shape)
        pairs = distant_pairs(robot.n_modules)
        return (
            float(far[k, pair, check]),
            distant_check_name(pairs[pair], int(check)),
            int(k),
            float(_part_widths(robot)[list(DISTANT_CHECKS[check])].sum()) / 2,
            worst[0],
        )
    return worst


def check_rest_pose(robot: RobotConfig, jointmap: JointMap | None = None) -> None:
    """Refuse a robot whose geometry breaks the collision envelope standing straight (every
    joint at 0 rad): no gait could be run on it, and lowering amplitudes cannot help. Raises
    ConfigError naming the contact, its clearance (m) and the geometry keys to check."""
    jointmap = jointmap or JointMap(robot)
    rest = jointmap.rest_pose()[None, :]
    clear, where, _, allowance, _ = _closest_approach(robot, rest, jointmap)
    required = robot.safety.collision_clearance_m
    if clear < required:
        g = robot.geometry
        raise ConfigError(
            f"robot {robot.name} ({robot.source}): standing straight, with every joint at 0, "
            f"the {where} {_contact(clear, allowance)} (clearance {clear:.4f} m, at least "
            f"{required:.4f} m required): "
            "its geometry collides before any gait moves it",
            "check the geometry against the robot: module_length_m "
            f"{g.module_length_m:g}, body_width_m {g.body_width_m:g}, leg_width_m "
            f"{g.leg_width_m:g}, leg_mount_x_m {g.leg_mount_x_m:g} (the leg axis' offset "
            "toward the head)" + (", or lower safety.collision_clearance_m" if clear >= 0 else ""),
        )


def _contact(clearance_m: float, allowance_m: float) -> str:
    """How two parts of the envelope meet, in words, from their surface clearance (m) and the
    widths it subtracts (m)."""
    if clearance_m + allowance_m <= 1e-9:
        return "cross (their centre lines meet)"
    if clearance_m < 0:
        return f"overlap by {-clearance_m:.4f} m"
    return f"come within {clearance_m:.4f} m"


def _largest_clear(
    robot: RobotConfig, jointmap: JointMap, params: GaitParams, tau: np.ndarray
) -> str:
    """The fix's pointer to what passes: the largest whole-degree amplitudes in this gait's
    body:leg proportion that keep the collision envelope clear on `robot` at phases `tau`
    (rad), and the gait name that runs them when `params` came from a gait name."""
    from dataclasses import replace

    from robot_ctl.gait.generator import GaitGenerator
    from robot_ctl.gait.names import format_degrees, is_gait_name

    required = robot.safety.collision_clearance_m

    def clear(body_rad: float, leg_rad: float) -> bool:
        scaled = replace(params, body_amp=body_rad, leg_amp=leg_rad)
        angles = jointmap.to_radians(GaitGenerator(scaled, robot.n_modules).sample(tau))
        return bool(_closest_approach(robot, angles, jointmap)[0] >= required)

    low, high = 0.0, 1.0  # the rest pose is clear (checked before), the gait is not
    for _ in range(14):
        mid = 0.5 * (low + high)
        if clear(mid * params.body_amp, mid * params.leg_amp):
            low = mid
        else:
            high = mid
    # Whole degrees of the larger amplitude, the other in proportion to 0.1°: the largest that
    # passes (the envelope's clearance need not shrink evenly, so each is checked).
    big, small = sorted((params.body_amp, params.leg_amp), reverse=True)
    ratio = small / big
    found = None
    for whole in range(math.floor(math.degrees(low * big) + 1e-9), 0, -1):
        other = round(whole * ratio, 1)
        body, leg = (whole, other) if params.body_amp >= params.leg_amp else (other, whole)
        if clear(math.radians(body), math.radians(leg)):
            found = (body, leg)
            break
    if found is None:
        return ""
    body_deg, leg_deg = (format_degrees(v) for v in found)
    text = f"; on this robot it passes up to body {body_deg}°, leg {leg_deg}°"
    if not is_gait_name(params.name):
        return text + " (body_deg, leg_deg in its file)"
    if params.body_amp and params.leg_amp:
        named = f"hybrid{body_deg}_{leg_deg}"
    else:
        named = f"body{body_deg}" if params.body_amp else f"leg{leg_deg}"
    return text + f" (--gait {named})"


def _collision_fix(*, curled: bool, neighbours: bool) -> str:
    """The fix for a refused collision: the body curling onto itself (modules two or more
    apart), neighbouring modules' legs colliding, or both."""
    if curled and not neighbours:
        return (
            "lower the body amplitude, or raise xi (more spatial waves): at this amplitude the "
            "body wave curls the body back onto itself"
        )
    if curled:
        return (
            "lower the body amplitude: the body curls back onto itself, and neighbouring "
            "modules' legs collide too (lower the leg amplitude as well if they still do)"
        )
    return "lower the amplitudes: at these, neighbouring modules' legs collide"


def rated_keep_up_hz(report: SafetyReport, rpm: float = RATED_NO_LOAD_RPM) -> float:
    """The highest gait frequency (Hz) at which every checked joint stays within `rpm` (default
    an AX-12A's rated no-load speed, 59 rpm at 12 V); inf for a gait whose joints stand still."""
    peak = report.peak_rate_rad_per_rad
    return math.inf if peak <= 0 else rpm_to_rad_s(rpm) / (TWO_PI * peak)


def servo_speed_warning(
    report: SafetyReport, freq_hz: float, simulated_rpm: float | None = None
) -> str | None:
    """A warning when the gait at `freq_hz` (cycles/s) asks a joint for more than an AX-12A's
    rated no-load speed (59 rpm at 12 V), or than `simulated_rpm` (the simulated servos' top
    speed, --servo-rpm), which the safety limit may still allow: the joint would lag and its
    swing shrink. None when every joint can follow."""
    rpm = RATED_NO_LOAD_RPM if simulated_rpm is None else simulated_rpm
    need = TWO_PI * freq_hz * report.peak_rate_rad_per_rad
    rated = rpm_to_rad_s(rpm)
    if need <= rated:
        return None
    keep_up = rated_keep_up_hz(report, rpm)
    servo = (
        "an AX-12A turns without load at 12 V"
        if simulated_rpm is None
        else "the simulated servos turn"
    )
    return (
        f"gait {report.gait} at {freq_hz:g} Hz asks {report.peak_rate_joint} for "
        f"{math.ceil(math.degrees(need))} deg/s, more than {servo} "
        f"({math.degrees(rated):.0f} deg/s, {rpm:g} rpm): the joints will lag and "
        f"the step shorten; at most {hz_at_most(keep_up)} keeps up"
    )


DOUBLE_STANCE_WARN_SHARE = 0.1
"""A lift travel this share of a commanded double stance (or more) is warned about."""


def double_stance_warning(
    robot: RobotConfig, params: GaitParams, freq_hz: float, simulated_rpm: float | None = None
) -> str | None:
    """A warning when a gait of duty factor D > 0.5 at `freq_hz` (cycles/s) commands double
    stances (both feet down, twice a cycle, (D − 0.5)/f s each) that the lift servo's travel
    (lift_angle_deg at an AX-12A's rated 354 °/s, or `simulated_rpm`) visibly shortens: the
    raised foot lands that much after the command. The model takes the commanded contacts, so
    its step differs from the robot's (the simulated world: body30, D 0.6, n 3 at 0.5 Hz walks
    1.24 × the model). None for D ≤ 0.5 or when the travel is under DOUBLE_STANCE_WARN_SHARE
    of the double stance."""
    if params.duty <= 0.5:
        return None
    window_s = (params.duty - 0.5) / freq_hz
    rpm = RATED_NO_LOAD_RPM if simulated_rpm is None else simulated_rpm
    travel_s = robot.lift_angle_rad / rpm_to_rad_s(rpm)
    share = travel_s / window_s
    if share < DOUBLE_STANCE_WARN_SHARE:
        return None
    keep_hz = DOUBLE_STANCE_WARN_SHARE * (params.duty - 0.5) / travel_s
    return (
        f"gait {params.name} at {freq_hz:g} Hz commands two double stances a cycle of "
        f"{1e3 * window_s:.0f} ms each (duty {params.duty:g}), and a lift servo takes about "
        f"{1e3 * travel_s:.0f} ms ({math.degrees(robot.lift_angle_rad):g} deg at "
        f"{math.degrees(rpm_to_rad_s(rpm)):.0f} deg/s) to set the raised foot down: the robot "
        f"stands on both feet {min(share, 1.0):.0%} less than the gait asks, which the model's "
        "step (run --sim's and analyze's prediction) leaves out: expect them to differ; at most "
        f"{hz_at_most(keep_hz)} keeps the loss under "
        f"{DOUBLE_STANCE_WARN_SHARE:.0%}"
    )


def servo_load_warning(
    robot: RobotConfig,
    params: GaitParams,
    mu: float,
    *,
    gait_arg: str | None = None,
    simulated: bool = False,
) -> str | None:
    """A warning when the quasi-static model says `params` on a floor of friction `mu` asks a
    servo of `robot` (its mass and geometry) for more than 1/5 of an AX-12A's stall torque, the
    e-manual's limit for stable motion (that joint will sag behind its goal and slow), or for
    more than the stall torque itself (the servo cannot hold it and an overload alarm will shut
    it down). It names the `model step` command that gives the same figures: `gait_arg` is the
    gait as the user gave it (a name or a YAML path; default `params.name`). `simulated`: say
    that the simulated servos do not feel the load. None when every joint stays within 1/5 of
    stall."""
    from robot_ctl.model.geometry import RobotGeometry
    from robot_ctl.model.quasistatic import simulate_cycles
    from robot_ctl.model.torques import (
        STABLE_LOAD_FRACTION,
        load_remedy,
        percent_of_stall,
        torque_summary,
    )

    geometry = RobotGeometry.from_config(robot)
    summary: dict = torque_summary(simulate_cycles([params], geometry, mu=mu), mu)
    peaks = [(p, m + 2, "body") for m, p in enumerate(summary["body"]["peak"])]
    for kind in ("retract", "lift"):
        peaks += [(p, m + 1, kind) for m, p in enumerate(summary[kind]["peak"])]
    peak, module, kind = max(peaks)
    stall = float(summary["stall_nm"])
    if peak <= STABLE_LOAD_FRACTION * stall:
        return None
    jointmap = JointMap(robot)
    j = next(
        i
        for i in range(jointmap.size)
        if jointmap.joint_modules[i] == module and jointmap.joint_kinds[i] == kind
    )
    asks = (
        f"gait {params.name} on a floor of mu {mu:g} asks {_joint_label(jointmap, j)} for "
        f"{peak:.2f} N·m at peak with this robot's {geometry.mass_kg:g} kg "
        f"({percent_of_stall(peak / stall)} of an AX-12A's {stall:g} N·m stall torque"
    )
    remedy = load_remedy(kind)
    if peak >= stall:
        text = (
            f"{asks}): the servo cannot hold that joint, and an overload alarm will turn its "
            f"torque off mid-trial; only {remedy} lowers it"
        )
    else:
        text = (
            f"{asks}, more than the 1/5 the e-manual advises for stable motion): the joints will "
            f"sag behind their goals and slow; {remedy} lowers it"
            + ("" if kind == "lift" else ", a smaller amplitude does not")
        )
    gait = shlex.quote(gait_arg if gait_arg is not None else params.name)
    text += (
        f" (`robotctl model step --gait {gait} --robot {shlex.quote(str(robot.source))} "
        f"--mu {mu:g} --json` lists every joint)"
    )
    if simulated:
        text += "; the simulated servos do not feel this load"
    return text


def require_one_foot_down(params: GaitParams) -> None:
    """Refuse a duty factor below 0.5 on the robot: one lift servo tilts each rigid leg pair,
    so it cannot raise both feet, and where the gait asks for neither foot in stance both stand
    (the lift rule in the robot YAML's header). Each foot would stand 1 − D of the cycle, not
    the D asked for and recorded. Raises ConfigError naming D and what the robot would do."""
    if params.duty >= 0.5:
        return
    both = 1.0 - 2.0 * params.duty
    duty = repr(params.duty)  # every digit: 0.4999999 is not "0.5"
    raise ConfigError(
        f"{gait_at(params, 'duty')}gait {params.name!r}: duty {duty} is below 0.5, but one "
        "lift servo tilts each rigid leg pair and cannot raise both feet: for "
        f"{_share(both)} of the cycle both would stand, each foot {_share(1 - params.duty)} of "
        f"it, so the robot would not do the duty {duty} it records",
        "use duty 0.5 or more on a robot with rigid leg pairs (0.5 keeps one foot of each pair "
        "down at a time)",
    )


def _share(fraction: float) -> str:
    """A fraction of the cycle as a percentage, with the digits it needs to not read 0 % or
    100 % when it is neither."""
    for digits in range(0, 8):
        text = f"{100 * fraction:.{digits}f}"
        if float(text) not in (0.0, 100.0) or fraction in (0.0, 1.0):
            return f"{text}%"
    return f"{100 * fraction:g}%"


def three_digits(value: float, *, up: bool) -> tuple[float, int]:
    """`value` (finite, > 0) rounded down, or `up`, to 3 significant digits, so that the number
    shown is at most (at least) `value`; and its number of decimals."""
    digits = 2 - math.floor(math.log10(value))
    scale = 10.0**digits
    if up:
        units = math.ceil(value * scale)
        if (units - 1) / scale >= value:  # the product rounded up across an integer (one ulp)
            units -= 1
    else:
        units = math.floor(value * scale)
        if units / scale > value:  # the product rounded up across a boundary (by one ulp)
            units -= 1
    return units / scale, max(digits, 0)


def hz_at_most(freq_hz: float) -> str:
    """A highest allowed frequency (Hz) as text, rounded down to 3 significant digits, so
    that the value shown is itself allowed ("any" for no limit)."""
    if math.isinf(freq_hz):
        return "any"
    if freq_hz <= 0:
        return "0 Hz"
    shown, decimals = three_digits(freq_hz, up=False)
    return f"{shown:.{decimals}f} Hz"


EXTREME_REFINE = 64
"""Phases sampled between the neighbours of each joint's grid maximum and minimum: the run
commands any phase, and a peak between grid phases can round to one tick more."""


def _near_extremes(tau: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Phases (rad) finely spread around every joint's largest and smallest sampled angle.

    `tau`: the (K,) grid; `angles`: (K, J). A smooth peak lies within one grid step of its
    grid maximum, so the fine phases find it to (step/EXTREME_REFINE)² of its curvature.
    """
    step = float(tau[1] - tau[0])
    centres = np.unique(np.concatenate((tau[angles.argmax(axis=0)], tau[angles.argmin(axis=0)])))
    offsets = np.linspace(-step, step, 2 * EXTREME_REFINE + 1)
    return np.mod(centres[:, None] + offsets[None, :], TWO_PI).ravel()


def _check_limits(
    robot: RobotConfig, jointmap: JointMap, angles: np.ndarray, tau: np.ndarray, name: str
) -> tuple[int, str]:
    """Raise for the worst joint-limit violation over `angles` (rows at phases `tau`, rad);
    return the smallest margin (ticks) and its joint."""
    ticks = jointmap.to_ticks(angles)
    below = jointmap.min_ticks - ticks
    above = ticks - jointmap.max_ticks
    excess = np.maximum(below, above)
    k, j = np.unravel_index(int(np.argmax(excess)), excess.shape)
    if excess[k, j] > 0:
        is_low = below[k, j] > 0
        limit = int(jointmap.min_ticks[j] if is_low else jointmap.max_ticks[j])
        limit_name = "min_ticks" if is_low else "max_ticks"
        limit_deg = math.degrees(float(jointmap.from_ticks(np.full(jointmap.size, limit))[j]))
        module_index = int(jointmap.joint_modules[j])
        kind = jointmap.joint_kinds[j]
        raise UnsafeGaitError(
            f"gait {name} on robot {robot.name}: {_joint_label(jointmap, int(j))} would go to "
            f"{int(ticks[k, j])} ticks ({math.degrees(float(angles[k, j])):+.1f} deg) at phase "
            f"{math.degrees(float(tau[k])):.1f} deg, beyond its {limit_name} {limit} "
            f"({limit_deg:+.1f} deg); nothing was written",
            f"lower the gait amplitude, or widen modules[{module_index - 1}].{kind}.{limit_name} "
            f"in {robot.source} if the mechanism allows",
        )
    j_min = int(np.argmin(-excess.max(axis=0)))
    return int(-excess[:, j_min].max()), _joint_label(jointmap, j_min)


def _peak_rate(
    robot: RobotConfig, jointmap: JointMap, generator: GeneratorLike
) -> tuple[float, str, float]:
    """Peak |dq/dτ| (rad/rad) over non-lift joints, its joint, and the max safe frequency (Hz).

    Differences over RATE_SAMPLES phases, then again EXTREME_REFINE times finer around each
    joint's fastest step: a swing shorter than one step (a duty near 1) would otherwise be
    averaged over the step. The lift joint steps between ±lift angle at contact changes by
    design; the slew limiter shapes those steps, so they do not bound the gait frequency.
    """
    movers = np.flatnonzero([kind != "lift" for kind in jointmap.joint_kinds])
    step = TWO_PI / RATE_SAMPLES
    tau = step * np.arange(RATE_SAMPLES)
    angles = jointmap.to_radians(generator.sample(tau))[:, movers]
    fastest = np.abs(np.roll(angles, -1, axis=0) - angles).argmax(axis=0)
    fine = np.linspace(-step, 2 * step, 3 * EXTREME_REFINE + 1)
    windows = tau[fastest][:, None] + fine[None, :]  # (J, W): around each joint's fastest step
    fine_angles = jointmap.to_radians(generator.sample(np.mod(windows, TWO_PI).ravel()))
    per_joint = fine_angles[:, movers].reshape(movers.size, fine.size, movers.size)
    own = per_joint[np.arange(movers.size), :, np.arange(movers.size)]  # (J, W)
    rates = np.abs(np.diff(own, axis=1)).max(axis=1) / (fine[1] - fine[0])
    peak = float(rates.max())
    j = int(np.flatnonzero(rates >= peak * (1 - 1e-9))[0])  # equal ones: the first, not noise's
    label = _joint_label(jointmap, int(movers[j]))
    max_freq = math.inf if peak <= 0 else robot.safety.max_joint_speed_rad_s / (TWO_PI * peak)
    return peak, label, max_freq


def _joint_label(jointmap: JointMap, j: int) -> str:
    return (
        f"module {int(jointmap.joint_modules[j])} {jointmap.joint_kinds[j]} "
        f"(servo {int(jointmap.servo_ids[j])})"
    )


def _gait_name(generator: object) -> str:
    """The gait's name for messages, with the file it was read from (`GaitParams.source`)."""
    params = getattr(generator, "params", None)
    name = str(getattr(params, "name", None) or getattr(generator, "name", "?"))
    source = getattr(params, "source", None)
    return f"{name} ({source.path})" if source is not None else name


# -- slew limiting -----------------------------------------------------------------------------


class SlewLimiter:
    """Limits each joint's change per tick to max speed × dt (rad/s, scalar or per joint)."""

    def __init__(self, max_rad_s: float | npt.ArrayLike) -> None:
        speeds = np.asarray(max_rad_s, dtype=np.float64)
        if not np.all(np.isfinite(speeds)) or np.any(speeds <= 0):
            raise ValueError(f"max joint speeds must be finite and > 0 rad/s, got {max_rad_s!r}")
        self.max_rad_s = speeds
        self.limited_ticks = 0  # how many calls had to hold back at least one joint

    @classmethod
    def for_robot(cls, robot: RobotConfig) -> SlewLimiter:
        """A limiter at the robot's `safety.max_joint_speed_rad_s` for every joint."""
        return cls(robot.safety.max_joint_speed_rad_s)

    def limit(
        self, previous_rad: npt.ArrayLike, target_rad: npt.ArrayLike, dt_s: float
    ) -> npt.NDArray[np.float64]:
        """The pose (rad) closest to `target_rad` reachable from `previous_rad` within `dt_s`."""
        if not dt_s > 0:
            raise ValueError(f"dt must be > 0 s, got {dt_s!r}")
        previous = np.asarray(previous_rad, dtype=np.float64)
        delta = np.asarray(target_rad, dtype=np.float64) - previous
        bound = self.max_rad_s * dt_s
        clipped = np.minimum(np.maximum(delta, -bound), bound)
        if (clipped != delta).any():
            self.limited_ticks += 1
        return previous + clipped
