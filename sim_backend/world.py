"""The simulated world: the simulated servos' present positions move a body over a floor.

Input: samples (t, q) of every servo joint angle (rad, in `JointMap` servo order) at times t (s on
the servos' clock), taken from the AX-12A models (`ServoJoints`: the shaft angle the PRESENT
POSITION register reports, unrounded) at a fixed step (`WorldConfig.step_s`, 1 ms). From them:

- shape: body angles α_2..α_n, retraction θ (the left foot's excursion; the rigid pair puts the
  right foot at −θ), foot positions (`robot_ctl.model.kinematics.body_shape`);
- stance from the lift angle: lift > +threshold presses the left foot down and raises the right,
  lift < −threshold the reverse, |lift| ≤ threshold has both feet down (`stance_from_lift`). The
  default threshold, 1°, is where the raised foot tip of a 12 cm leg is about 4 mm up;
- motion: over each interval between samples the shape velocity is the finite difference of the
  foot positions (body frame), and the body twist comes from the locomotion model with every
  stance foot carrying mg / #stance: the quasi-static Coulomb balance
  (`robot_ctl.model.friction.solve_twists`, default; solved by `sim_backend.twist_solver`, the
  same bit for bit with less overhead) or, with `model="dynamic"`, the implicit
  momentum step of `robot_ctl.model.dynamic` (body mass, yaw inertia of the modules, friction
  regularised at `slip_eps_m_s`). With an obstacle field, stance feet pressing on a brick get its
  bounded reaction, at most κ N (`sim_backend.obstacles`); with `leg_reach_m` > 0 the outer
  part of each leg's shaft meets bricks too (`LegProbe`). With `swing_stall`, a raised foot
  that its retraction would turn into a brick below `brick_height_m` holds that pair's
  retraction angle (`SwingStall`): the world then moves the body with the stalled angle, not
  the servo's, and keeps the stalled angle in its history.

The servo model follows the e-manual's compliance curve, so a set-point increment larger than
the compliance slope is still crossed at full speed and then held. The quasi-static balance does
not mind (its motion depends on the path of the shape, not on the rate; the legs must only move
together, which the compliance slope gives), but a dynamic model whose shape is prescribed would
have to jerk the body for every burst: fed full-speed bursts it barely moves (body45 at 0.5 Hz,
μ 0.6: 3 mm per cycle instead of 0.37 m). The dynamic world therefore sees the shape through a
first-order lag of the servo angles (`shape_lag_s`, 10 ms), a stand-in for the AX-12A's
compliance and load; with the angles taken as linear between samples it is solved exactly over
each interval, so the lagged shape follows the sampled motion however far apart samples come.
Gaps in the samples longer than 1.5 steps (a starved sampler) are filled by linear
interpolation of the servo angles at `step_s`.

The world's pose is that of the model's body frame: origin at the centre of geometry of the
module centres (where the mocap markers are), x along the mean module heading. The servos move
as the models in `sim_backend.servo_model` do, so a gait faster than they can follow arrives late
and short, and the body moves less, as on the robot.

Quasi-static intervals are solved `batch` at a time (one batched Newton solve); poses are kept in a
history that `state_at(t)` interpolates (and extrapolates with the last twist just past it).
`simulate_trial` drives a world without real time: servos on a fake clock, goals written at the
control rate exactly as `robotctl run` writes them.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from robot_ctl.config.robot import RobotConfig
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.safety import SlewLimiter, check_gait
from robot_ctl.control.trial import ticks_for_cycles
from robot_ctl.gait import GaitGenerator, GaitParams
from robot_ctl.hal.units import RAD_PER_TICK, RATED_NO_LOAD_RPM, SPEED_RPM_PER_UNIT, rpm_to_rad_s
from robot_ctl.model import se2
from robot_ctl.model.friction import TwistProblem
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.kinematics import BodyShape, body_shape
from robot_ctl.model.quasistatic import simulate_cycles, stance_weights
from sim_backend.loopback import LoopbackBus
from sim_backend.obstacles import (
    DEFAULT_BRICK_HEIGHT_M,
    DEFAULT_FOOT_RADIUS_M,
    FootContacts,
    LegProbe,
    ObstacleField,
    StallState,
    SwingStall,
    solve_contact_twists,
)
from sim_backend.servo_model import AX12AServo
from sim_backend.twist_solver import solve_twists_fast

QUASISTATIC = "quasistatic"
DYNAMIC = "dynamic"
MODELS = (QUASISTATIC, DYNAMIC)
DEFAULT_STEP_S = 0.001
DEFAULT_LIFT_THRESHOLD_RAD = math.radians(1.0)
DEFAULT_SLIP_EPS_M_S = 1e-4
DEFAULT_BATCH_S = 0.04
"""Quasi-static intervals are solved this much simulated time (s) at a time (40 at 1 ms)."""
DEFAULT_SHAPE_LAG_S = 0.01
DEFAULT_LEG_REACH_M = 0.0
STALL_PASSES = 4
"""Swing stall: integrations of a batch at most, until its poses and stalls agree."""
STALL_CATCH_UP_RAD_S = rpm_to_rad_s(RATED_NO_LOAD_RPM)
"""Swing stall: a released retraction servo catches up at the AX-12A's no-load speed (rad/s)."""
LONG_GAP_S = 0.025
"""A gap between servo samples longer than this (s) is counted, and warned of: the sampler was
starved. Shorter ones are routine under `run --sim`: the sampler thread waits for the control
loop's interpreter lock (its tick and its 2 ms spin before each deadline hold it), which on a
quiet 2-CPU machine leaves about 28 gaps of 10-15 ms in a 10 s body60 run. Interpolated across
25 ms, a 60° joint at 1 Hz is off by at most 0.2° (a ω² h² / 8)."""
_STILL_M_S = 1e-9  # below this foot shape speed an interval has no quasi-static motion
_EXTRAPOLATE_MAX_S = 0.05
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class WorldConfig:
    """How the world moves the robot.

    mu: floor friction coefficient. model: "quasistatic" or "dynamic". start_pose: (x m, y m,
    heading rad) of the body frame when the first sample arrives. step_s: sampling step (s).
    lift_threshold_rad: |lift| at or below which both feet are down. field: bricks (or None).
    foot_radius_m: foot tip radius for the bricks. leg_reach_m: how much of each leg, from its tip
    inward, can strike a brick (m; 0: the tip only; `sim_backend.obstacles.LegProbe`).
    slip_eps_m_s: friction regularisation of the dynamic model (m/s). batch: quasi-static
    intervals solved together (None: DEFAULT_BATCH_S of steps; `batch_samples`). shape_lag_s:
    dynamic model only, time constant of the first-order lag between the servo shafts and the
    body's shape. swing_stall: with a field, a raised foot (or the probed low part of its
    shaft) that the retraction would move into a brick lower than `brick_height_m` (m) stalls
    that leg pair's retraction (`sim_backend.obstacles.SwingStall`); off by default.
    """

    mu: float = 0.5
    model: str = QUASISTATIC
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    step_s: float = DEFAULT_STEP_S
    lift_threshold_rad: float = DEFAULT_LIFT_THRESHOLD_RAD
    field: ObstacleField | None = None
    foot_radius_m: float = DEFAULT_FOOT_RADIUS_M
    leg_reach_m: float = DEFAULT_LEG_REACH_M
    slip_eps_m_s: float = DEFAULT_SLIP_EPS_M_S
    batch: int | None = None
    shape_lag_s: float = DEFAULT_SHAPE_LAG_S
    swing_stall: bool = False
    brick_height_m: float = DEFAULT_BRICK_HEIGHT_M

    def __post_init__(self) -> None:
        checks = (
            ("mu", self.mu > 0),
            ("step_s", 0 < self.step_s <= 0.05),
            ("lift_threshold_rad", 0 <= self.lift_threshold_rad < math.pi / 2),
            ("foot_radius_m", 0 < self.foot_radius_m < 0.1),
            ("leg_reach_m", 0 <= self.leg_reach_m < 1),
            ("slip_eps_m_s", self.slip_eps_m_s > 0),
            ("shape_lag_s", 0 <= self.shape_lag_s <= 1),
            ("brick_height_m", 0 < self.brick_height_m < 0.1),
        )
        for name, ok in checks:
            value = getattr(self, name)
            if not (math.isfinite(value) and ok):
                raise ValueError(f"world {name} = {value!r} is out of range")
        if self.model not in MODELS:
            raise ValueError(f"world model {self.model!r}: use one of {', '.join(MODELS)}")
        if len(self.start_pose) != 3 or not all(math.isfinite(v) for v in self.start_pose):
            raise ValueError(f"start pose {self.start_pose!r} must be three finite numbers")
        if self.batch is not None and self.batch < 1:
            raise ValueError(f"batch {self.batch} must be >= 1")

    @property
    def batch_samples(self) -> int:
        """Samples integrated together: `batch`, or DEFAULT_BATCH_S of them at `step_s`."""
        if self.batch is not None:
            return self.batch
        return max(1, round(DEFAULT_BATCH_S / self.step_s))


def stance_from_lift(lift_rad: np.ndarray, threshold_rad: float) -> np.ndarray:
    """Stance feet (..., n, 2) [left, right] from lift angles (..., n) in rad (JointMap sign)."""
    lift = np.asarray(lift_rad, dtype=float)
    return np.stack((lift >= -threshold_rad, lift <= threshold_rad), axis=-1)


def servo_no_load_register(rpm: float) -> int:
    """The Moving Speed register value (0.111 rpm units) that caps a simulated servo at `rpm`."""
    if not 0 < rpm <= RATED_NO_LOAD_RPM:
        raise ValueError(
            f"servo speed {rpm} rpm: an AX-12A turns at most {RATED_NO_LOAD_RPM:g} rpm (0 < rpm)"
        )
    return max(1, min(1023, round(rpm / SPEED_RPM_PER_UNIT)))


def make_servos(
    ids: Sequence[int],
    clock: Callable[[], float] = time.monotonic,
    no_load_rpm: float | None = None,
    start_ticks: Mapping[int, int] | None = None,
    baud_register: int | None = None,
) -> dict[int, AX12AServo]:
    """Simulated AX-12A servos for these ids, keyed by id.

    no_load_rpm: cap every servo below the motor's no-load 59 rpm by starting it with that
    Moving Speed (a driver that writes Moving Speed changes it); None keeps the servo model's
    default (Moving Speed 0: the no-load speed). start_ticks: initial shaft positions (ticks;
    512, the centre, for an id not in it). baud_register: the Baud Rate register (2 Mbps /
    (value + 1)); None keeps the model's default (1 Mbps). A robot's servos: `robot_servos`.
    """
    extra = {} if no_load_rpm is None else {"moving_speed": servo_no_load_register(no_load_rpm)}
    if baud_register is not None:
        extra["baud_rate"] = baud_register
    start = start_ticks or {}
    return {
        int(i): AX12AServo(int(i), clock=clock, present_position=int(start.get(i, 512)), **extra)
        for i in ids
    }


def robot_servos(
    robot: RobotConfig,
    clock: Callable[[], float] = time.monotonic,
    no_load_rpm: float | None = None,
    pose_rad: np.ndarray | None = None,
    baud_register: int | None = None,
) -> dict[int, AX12AServo]:
    """Simulated AX-12A servos for `robot`'s joints, keyed by id in id order, every shaft at its
    joint's angle in `pose_rad` (rad, `JointMap` servo order; None: the rest pose, each servo at
    its `zero_offset_ticks`, which the config keeps inside the joint's limits, as a robot at rest
    stands). Every simulator that knows the robot makes its servos here, so that a calibrated
    robot whose zeros are far from the centre tick 512 starts inside its limits.
    no_load_rpm, baud_register: as `make_servos`.
    """
    jointmap = JointMap(robot)
    ticks = jointmap.to_ticks(jointmap.rest_pose() if pose_rad is None else pose_rad)
    start = {int(i): int(v) for i, v in zip(jointmap.servo_ids, ticks, strict=True)}
    return make_servos(sorted(start), clock, no_load_rpm, start, baud_register)


class ServoJoints:
    """Reads every servo's present shaft angle and returns joint angles in servo order (rad).

    `lock` is held while the models are read (LoopbackBus: its transaction lock; VirtualU2D2:
    `lock`), so a sample never sees a half-executed packet.
    """

    def __init__(
        self,
        jointmap: JointMap,
        servos: Mapping[int, AX12AServo],
        lock: threading.Lock | None = None,
    ) -> None:
        missing = [int(i) for i in jointmap.servo_ids if int(i) not in servos]
        if missing:
            raise ValueError(f"no simulated servo for ids {missing}")
        self.jointmap = jointmap
        self.servos = [servos[int(i)] for i in jointmap.servo_ids]
        self.clock = self.servos[0].clock
        self.lock = lock if lock is not None else threading.Lock()

    def read(self) -> tuple[float, np.ndarray]:
        """(t s, joint angles rad in servo order) now."""
        with self.lock:
            t0 = self.clock()
            rad = [s.present_position_rad for s in self.servos]
            t1 = self.clock()
        ticks = 512.0 + np.asarray(rad) / RAD_PER_TICK
        return 0.5 * (t0 + t1), self.jointmap.from_ticks(ticks)


@dataclass
class WorldHistory:
    """Integrated samples: times (N,) s, body-frame poses (N, 3) (m, m, rad), joints (N, J) rad,
    and the bricks' reaction impulse on each leg over each interval (N, L, 2), world frame (N s;
    L = 2n legs, left then right of each module as `BodyShape.feet`, or 0 without a field)."""

    t: np.ndarray
    pose: np.ndarray
    joints: np.ndarray
    brick_impulse: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))

    @property
    def brick_impulse_x(self) -> np.ndarray:
        """The bricks' impulse on the whole robot along world x (+ forward), per interval (N s)."""
        if self.brick_impulse.shape[0] != self.t.shape[0]:
            return np.zeros(self.t.shape[0])
        return self.brick_impulse[..., 0].sum(axis=1)


HISTORY_FULL_S = 20.0
"""The world keeps its last HISTORY_FULL_S seconds at full rate (the simulated OptiTrack's frames
and the servos' lag read there); older samples are thinned to every HISTORY_STRIDE-th (10 ms
at the 1 ms step), so an untimed run's memory grows 10× slower (the soak audit measured 12 MiB
per minute kept whole). Impulses of the dropped samples are added to the kept one."""
HISTORY_STRIDE = 10


class _Buffer:
    """Growable arrays for the history; samples older than HISTORY_FULL_S are thinned. impulse:
    (N, legs, 2) per interval (`WorldHistory.brick_impulse`)."""

    def __init__(self, joints: int, legs: int = 0) -> None:
        self.n = 0
        self.coarse = 0  # samples [0, coarse) are already thinned
        self.t = np.empty(1024)
        self.pose = np.empty((1024, 3))
        self.joints = np.empty((1024, joints))
        self.impulse = np.empty((1024, legs, 2))

    def append(self, t: np.ndarray, pose: np.ndarray, joints: np.ndarray, imp: np.ndarray) -> None:
        k = t.shape[0]
        # Thin once the full-rate part spans twice HISTORY_FULL_S, not only when the arrays are
        # full: after each doubling it kept minutes at full rate (279 s at 45 min; review24f).
        full_rate_s = self.t[self.n - 1] - self.t[self.coarse] if self.n > self.coarse else 0.0
        if self.n + k > self.t.shape[0] or full_rate_s > 2 * HISTORY_FULL_S:
            self._thin()
        if self.n + k > self.t.shape[0]:
            size = max(2 * self.t.shape[0], self.n + k)
            for name in ("t", "pose", "joints", "impulse"):
                old = getattr(self, name)
                new = np.empty((size, *old.shape[1:]))
                new[: self.n] = old[: self.n]
                setattr(self, name, new)
        self.t[self.n : self.n + k] = t
        self.pose[self.n : self.n + k] = pose
        self.joints[self.n : self.n + k] = joints
        self.impulse[self.n : self.n + k] = imp
        self.n += k

    def _thin(self) -> None:
        """Keep every HISTORY_STRIDE-th sample (the last of each group) of those between the
        thinned part and the last HISTORY_FULL_S seconds; the group's impulses add up on it."""
        if self.n == 0:
            return
        recent = int(np.searchsorted(self.t[: self.n], self.t[self.n - 1] - HISTORY_FULL_S))
        groups = (recent - self.coarse) // HISTORY_STRIDE
        if groups < 1:
            return
        a, b = self.coarse, self.coarse + groups * HISTORY_STRIDE
        keep = np.arange(a + HISTORY_STRIDE - 1, b, HISTORY_STRIDE)
        impulse = self.impulse[a:b].reshape(groups, HISTORY_STRIDE, *self.impulse.shape[1:])
        impulse = impulse.sum(axis=1)
        for name in ("t", "pose", "joints"):
            arr = getattr(self, name)
            arr[a : a + groups] = arr[keep]
        self.impulse[a : a + groups] = impulse
        tail = self.n - b  # the samples after the thinned groups move down behind them
        for name in ("t", "pose", "joints", "impulse"):
            arr = getattr(self, name)
            arr[a + groups : a + groups + tail] = arr[b : self.n].copy()
        self.coarse = a + groups
        self.n = self.coarse + tail


class SimWorld:
    """The robot's body on the floor, moved by joint-angle samples (`feed`), see the module doc."""

    def __init__(self, robot: RobotConfig, config: WorldConfig | None = None) -> None:
        self.robot = robot
        self.config = config or WorldConfig()
        self.jointmap = JointMap(robot)
        self.geometry = RobotGeometry.from_config(robot)
        self.n = robot.n_modules
        self._lock = threading.RLock()  # the history and the pending samples
        self._integrating = threading.Lock()  # one integration at a time
        self._buffer = _Buffer(self.jointmap.size, 2 * self.n if self.config.field else 0)
        self._pending_t: list[float] = []
        self._pending_q: list[np.ndarray] = []
        self._pose = np.array(self.config.start_pose, dtype=float)
        self._last_twist = np.zeros(3)  # body frame, per s
        self._velocity = np.zeros(2)  # dynamic model: CoG velocity, world (m/s)
        self._ang_mom = 0.0  # dynamic model: angular momentum about the CoG (kg m²/s)
        self._contacts = (
            FootContacts(2 * self.n, self.config.foot_radius_m) if self.config.field else None
        )
        self._probe = LegProbe.along(
            self.geometry.leg_length_m, self.config.leg_reach_m, self.config.foot_radius_m
        )
        self._stall = (
            SwingStall(
                self.config.field,
                self._probe,
                leg_length_m=self.geometry.leg_length_m,
                reach_m=self.config.leg_reach_m,
                foot_radius_m=self.config.foot_radius_m,
                brick_height_m=self.config.brick_height_m,
                lift_threshold_rad=self.config.lift_threshold_rad,
                max_speed_rad_s=STALL_CATCH_UP_RAD_S,
            )
            if self.config.swing_stall and self.config.field is not None
            else None
        )
        self._stall_state: StallState | None = None
        self._last_raw_q: np.ndarray | None = None  # last queued servo angles, before any lag
        self.contact_steps = 0
        self.long_gap_s = 0.0  # time spent in input gaps longer than LONG_GAP_S (s)
        self.solve_s = 0.0
        self._lagged = np.zeros(self.jointmap.size)
        self.on_advance: Callable[[], None] | None = None  # after each growth of the history

    # ------------------------------------------------------------------ input

    def feed(self, t: float, q: np.ndarray) -> None:
        """Add the joint angles `q` (rad, servo order) at time `t` (s); integrates a batch when
        enough samples wait. Samples not later than the previous one are ignored; a gap longer
        than 1.5 steps is filled with samples interpolated every step (so that a contact switch
        inside it falls where the lift crosses the threshold, not at the gap's midpoint)."""
        if self._queue_sample(t, q):
            self._integrate_due()

    def feed_many(self, t: np.ndarray, q: np.ndarray) -> None:
        """`feed` for samples t (K,) and q (K, J), integrated together where that gives the
        same poses (`_integrate_due`)."""
        due = False
        for tk, qk in zip(np.asarray(t), np.asarray(q), strict=True):
            due = self._queue_sample(float(tk), qk) or due
        if due:
            self._integrate_due()

    def _queue_sample(self, t: float, q: np.ndarray) -> bool:
        """Queue a sample (and the gap filling before it, see `feed`); True when a batch is due."""
        q = np.asarray(q, dtype=float)
        with self._lock:
            last = self._pending_t[-1] if self._pending_t else self._last_time()
            if last is not None and t <= last:
                return False
            if last is not None:
                # From the servo angles, not the dynamic model's lagged shape: filling from
                # that lagged the gap's ramp once more and shortened the step (review26R).
                last_q = self._last_raw_q
                assert last_q is not None
                gap = t - last
                steps = int(gap / self.config.step_s + 0.5)
                if gap > 1.5 * self.config.step_s:
                    for j in range(1, steps):
                        a = j / steps
                        self._add_sample(last + a * gap, last_q + a * (q - last_q))
                    if gap > LONG_GAP_S:
                        self.long_gap_s += gap
            self._add_sample(float(t), q)
            if self._buffer.n == 0:
                self._commit_first()
                return False
            return len(self._pending_t) >= self.config.batch_samples

    def _integrate_due(self) -> None:
        """Integrate the waiting samples that make a batch. With bricks, whole batches of
        `batch_samples` only, so that batches start at the same samples however the samples
        arrive: a contact pass takes the poses of a batch's earlier intervals as its previous
        pass left them, so the result depends (slightly, and chaotically after) on where a batch
        starts; and larger batches cost more there (passes redo a batch's tail). On a flat floor
        every waiting sample at once: the poses do not depend on the batches, and one batch of
        400 intervals costs a third of ten of 40 (body60, 6 modules: 0.09 vs 0.28 s per
        simulated second), so a world that fell behind catches up by feeding its backlog."""
        if self.config.field is None:
            self.flush()
            return
        size = self.config.batch_samples
        while len(self._pending_t) >= size:
            self._integrate_pending(size)

    def flush(self) -> None:
        """Integrate every waiting sample now (the end of a run). Readers (`state_at`) are not
        held up meanwhile: the history lock is taken only to pick up the samples and to append
        the result."""
        self._integrate_pending(None)

    def _integrate_pending(self, most: int | None) -> None:
        """Integrate the first `most` waiting samples (None: all of them)."""
        with self._integrating:
            with self._lock:
                if not self._pending_t or self._buffer.n == 0:
                    return
                take = len(self._pending_t) if most is None else min(most, len(self._pending_t))
                t = np.array([self._buffer.t[self._buffer.n - 1], *self._pending_t[:take]])
                q = np.vstack(
                    [self._buffer.joints[self._buffer.n - 1][None], *self._pending_q[:take]]
                )
                del self._pending_t[:take]
                del self._pending_q[:take]
            start = time.perf_counter()
            if self._stall is not None:
                poses, impulse, q = self._integrate_stalled(t, q)
            else:
                poses, impulse = self._integrate(t, q)
            self.solve_s += time.perf_counter() - start
            with self._lock:
                self._buffer.append(t[1:], poses, q[1:], impulse)
        if self.on_advance is not None:
            self.on_advance()

    def _add_sample(self, t: float, q: np.ndarray) -> None:
        """Queue the servo joint angles `q` (rad, servo order) at `t` (s). The dynamic model
        queues the shape instead: the first-order lag (`shape_lag_s`) of the servo angles, taken
        to move linearly from the previous sample to this one, solved exactly over the interval
        (so the lagged shape at a sample does not depend on how many samples lie before it on
        that line, e.g. a gap's filling)."""
        previous = self._last_raw_q
        self._last_raw_q = queued = np.array(q, dtype=float)
        if self.config.model == DYNAMIC and self.config.shape_lag_s > 0:
            last_t = self._pending_t[-1] if self._pending_t else self._last_time()
            if previous is None or last_t is None:  # the first sample
                self._lagged = queued.copy()
            else:
                x = (t - last_t) / self.config.shape_lag_s
                decay = -math.expm1(-x)  # 1 - e^-x
                # τ y' = u - y with u ramping from `previous` to `queued` over the interval.
                self._lagged = (
                    self._lagged
                    + decay * (previous - self._lagged)
                    + (1.0 - decay / x) * (queued - previous)
                )
            queued = self._lagged.copy()
        self._pending_t.append(t)
        self._pending_q.append(queued)

    def _commit_first(self) -> None:
        t = np.array(self._pending_t[:1])
        q = np.vstack(self._pending_q[:1])
        self._pending_t.pop(0)
        self._pending_q.pop(0)
        self._buffer.append(t, self._pose[None], q, self._no_impulse(1))
        if self._stall is not None:
            self._stall_state = StallState.at(q[0, self.jointmap.retract_index])
        if self._contacts is not None:
            dist = self.leg_brick_distances(q[0], self._pose)
            self._contacts.update(dist, self.stance(q[0]).reshape(-1))

    def _no_impulse(self, k: int) -> np.ndarray:
        """Zero brick impulses for k intervals, shaped as the history keeps them."""
        return np.zeros((k, *self._buffer.impulse.shape[1:]))

    def _last_time(self) -> float | None:
        return float(self._buffer.t[self._buffer.n - 1]) if self._buffer.n else None

    # ------------------------------------------------------------------ kinematics

    def shape(self, q: np.ndarray) -> BodyShape:
        """Body-frame shape for joint angles (..., J) in servo order."""
        q = np.asarray(q, dtype=float)
        jm = self.jointmap
        theta = q[..., jm.retract_index]
        return body_shape(q[..., jm.body_index], theta, -theta, self.geometry)

    def leg_brick_distances(self, q: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Signed distance (..., F) m from each leg's probed part (`LegProbe`) to its nearest
        brick, joints q (..., J) rad with the body at world poses (..., 3); +inf far from any."""
        if self.config.field is None:
            raise ValueError("the world has no obstacle field")
        hips, feet = leg_ends(self.shape(q))
        dist, _ = self._probe.distances(
            self.config.field, se2.to_world(hips, poses), se2.to_world(feet, poses)
        )
        return dist.min(axis=-1)

    def stance(self, q: np.ndarray) -> np.ndarray:
        """Stance feet (..., n, 2) for joint angles (..., J)."""
        q = np.asarray(q, dtype=float)
        return stance_from_lift(q[..., self.jointmap.lift_index], self.config.lift_threshold_rad)

    # ------------------------------------------------------------------ integration

    def _integrate(self, t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Poses (K, 3) and brick impulses (K, L, 2) (`WorldHistory.brick_impulse`) over the K
        intervals of samples t, q (K + 1)."""
        if self.config.model == DYNAMIC:
            return self._integrate_dynamic(t, q)
        return self._integrate_quasistatic(t, q)

    def _integrate_stalled(
        self, t: np.ndarray, q: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`_integrate` with the swing stall: the retraction angles of rows 1..K of q replaced by
        the stalled ones (`SwingStall.advance`), which depend on the poses they produce. The
        first pass takes the poses of the last twist carried on; each further pass restarts the
        batch from the same state with the poses of the previous one, until the stalled angles
        no longer change (at most `STALL_PASSES`). Returns poses, impulses and the q used."""
        stall, state0 = self._stall, self._stall_state
        assert stall is not None and state0 is not None
        jm = self.jointmap
        retract, lift = q[1:, jm.retract_index], q[1:, jm.lift_index]
        if stall.idle(state0, retract, lift):
            caught_up = state0.copy()
            caught_up.theta = retract[-1].copy()
            caught_up.blocked[:] = False
            self._stall_state = caught_up
            poses, impulse = self._integrate(t, q)
            return poses, impulse, q
        dt = np.diff(t)
        shape = self.shape(q[1:])
        saved = self._integration_state()
        poses = _compose_steps(self._pose, np.broadcast_to(self._last_twist, (dt.size, 3)), dt)
        used: np.ndarray | None = None
        used_state = state0
        for attempt in range(STALL_PASSES + 1):
            hips = se2.to_world(shape.hips, poses)
            headings = shape.headings + poses[:, 2:3]
            theta, state = stall.advance(state0, dt, retract, lift, hips, headings)
            if used is not None and np.array_equal(theta, used[1:, jm.retract_index]):
                break
            if attempt == STALL_PASSES:  # stalls and poses may still differ a little: take them
                break
            if used is not None:
                self._restore_integration_state(saved)
            used, used_state = q.copy(), state
            used[1:, jm.retract_index] = theta
            poses, impulse = self._integrate(t, used)
        assert used is not None
        self._stall_state = used_state
        return poses, impulse, used

    def _integration_state(self) -> tuple:
        """What integrating a batch changes, to run it again (`_restore_integration_state`)."""
        on_top = None if self._contacts is None else self._contacts.on_top.copy()
        return (
            self._pose.copy(),
            self._last_twist.copy(),
            self._velocity.copy(),
            self._ang_mom,
            on_top,
            self.contact_steps,
        )

    def _restore_integration_state(self, saved: tuple) -> None:
        pose, twist, velocity, ang_mom, on_top, steps = saved
        self._pose, self._last_twist, self._velocity = pose.copy(), twist.copy(), velocity.copy()
        self._ang_mom, self.contact_steps = ang_mom, steps
        if self._contacts is not None and on_top is not None:
            self._contacts.on_top = on_top.copy()

    @property
    def stall_state(self) -> StallState | None:
        """The swing stall's counts so far (a copy; None without the swing stall)."""
        with self._lock:
            return None if self._stall_state is None else self._stall_state.copy()

    def _intervals(
        self, t: np.ndarray, q: np.ndarray
    ) -> tuple[np.ndarray, BodyShape, BodyShape, np.ndarray, np.ndarray, np.ndarray]:
        """dt (K,), shapes at the K + 1 samples and the K midpoints, foot velocities (K, F, 2)
        in the body frame (m/s), stance (K, F) and friction weights μN (K, F)."""
        dt = np.diff(t)
        ends = self.shape(q)
        mid_q = 0.5 * (q[1:] + q[:-1])
        mids = self.shape(mid_q)
        feet_vel = (ends.feet[1:] - ends.feet[:-1]).reshape(dt.size, -1, 2) / dt[:, None, None]
        stance = self.stance(mid_q)
        weights = stance_weights(stance, self.geometry, self.config.mu).reshape(dt.size, -1)
        return dt, ends, mids, feet_vel, stance.reshape(dt.size, -1), weights

    def _integrate_quasistatic(self, t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dt, ends, mids, feet_vel, stance, weights = self._intervals(t, q)
        k = dt.size
        feet = mids.feet.reshape(k, -1, 2)
        twist = np.zeros((k, 3))
        moving = np.abs(feet_vel).max(axis=(1, 2)) > _STILL_M_S
        if moving.any():
            problem = TwistProblem(feet[moving], feet_vel[moving], weights[moving])
            twist[moving] = solve_twists_fast(problem).twist
        impulse = self._no_impulse(k)
        if self._contacts is not None:
            hips, hips_vel = _hip_motion(ends, mids, dt)
            twist, impulse = self._resolve_contacts(
                dt, (hips, hips_vel), (feet, feet_vel), stance, weights, twist
            )
        poses = _compose_steps(self._pose, twist, dt)
        self._pose = poses[-1].copy()
        self._last_twist = twist[-1].copy()
        return poses, impulse

    def _resolve_contacts(
        self,
        dt: np.ndarray,
        hips: tuple[np.ndarray, np.ndarray],
        feet: tuple[np.ndarray, np.ndarray],
        stance: np.ndarray,
        weights: np.ndarray,
        twist: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Re-solve the intervals whose stance legs meet a brick (hips and feet: positions and
        velocities (K, F, 2), body frame, at the midpoints). Contacts are taken at each
        interval's start pose, which only the earlier intervals' twists set, so one pass makes
        the first interval whose contacts changed final: pass after pass, from there on, the
        intervals are solved again (free where no foot presses) until no contact changes. An
        interval whose shape stands still does not move and gets no reaction."""
        field_ = self.config.field
        contacts = self._contacts
        assert field_ is not None and contacts is not None
        (hip_pos, hip_vel), (feet_pos, feet_vel) = hips, feet
        k = dt.size
        free = twist.copy()
        reaction = np.zeros((k, stance.shape[1], 2))  # on each leg, world frame (N)
        used = np.zeros((k, stance.shape[1], self._probe.fractions.size), dtype=bool)
        moving = np.abs(feet_vel).max(axis=(1, 2)) > _STILL_M_S
        for _ in range(k + 1):
            ends = _compose_steps(self._pose, twist, dt)
            start_pose = np.vstack((self._pose[None], ends[:-1]))
            dist, normal_world = self._probe.distances(
                field_, se2.to_world(hip_pos, start_pose), se2.to_world(feet_pos, start_pose)
            )
            mask, on_top = contacts.masks(dist.min(axis=-1), stance)
            mask &= moving[:, None]
            touching, share = LegProbe.contacts(dist, mask, self.config.foot_radius_m)
            changed = np.flatnonzero((touching != used).any(axis=(1, 2)))
            if changed.size == 0:
                break
            redo = np.arange(changed[0], k)
            twist[redo], reaction[redo], used[redo] = free[redo], 0.0, touching[redo]
            rows = redo[mask[redo].any(axis=1)]
            if rows.size == 0:
                continue
            normals, limit, points, points_vel = self._brick_contacts(
                touching[rows],
                share[rows],
                normal_world[rows],
                start_pose[rows, 2],
                weights[rows],
                (hip_pos[rows], hip_vel[rows]),
                (feet_pos[rows], feet_vel[rows]),
            )
            solution = solve_contact_twists(
                TwistProblem(feet_pos[rows], feet_vel[rows], weights[rows]),
                normals,
                limit,
                start=free[rows],
                points=points,
                shape_vel=points_vel,
            )
            twist[rows] = solution.twist
            world_reaction = se2.rotate_vectors(solution.reaction, start_pose[rows, 2])
            reaction[rows] = world_reaction.reshape(rows.size, stance.shape[1], -1, 2).sum(axis=2)
        contacts.on_top = on_top[-1].copy()
        self.contact_steps += int(used.any(axis=(1, 2)).sum())
        return twist, reaction * dt[:, None, None]

    def _brick_contacts(
        self,
        touching: np.ndarray,
        share: np.ndarray,
        normal_world: np.ndarray,
        heading: np.ndarray,
        weights: np.ndarray,
        hips: tuple[np.ndarray, np.ndarray],
        feet: tuple[np.ndarray, np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The contacts of R intervals, the probe samples `touching` bricks and their `share`s of
        their legs' reactions (R, F, S, from `LegProbe.contacts`), flattened to C = F·S for
        `solve_contact_twists`: body-frame normals (R, C, 2), reaction limits (R, C) N (each
        pressing leg's κN shared by its touching samples), and the samples' positions and
        velocities (R, C, 2) from the hips' and feet's (m, m/s)."""
        field_ = self.config.field
        assert field_ is not None
        r = touching.shape[0]
        leg_limit = field_.reaction_limit(weights / self.config.mu)
        limit = np.where(touching, leg_limit[..., None] * share, 0.0).reshape(r, -1)
        normals = se2.rotate_vectors(normal_world.reshape(r, -1, 2), -heading)
        normals = np.where(touching.reshape(r, -1)[..., None], normals, 0.0)
        points = self._probe.samples(hips[0], feet[0]).reshape(r, -1, 2)
        points_vel = self._probe.samples(hips[1], feet[1]).reshape(r, -1, 2)
        return normals, limit, points, points_vel

    def _integrate_dynamic(self, t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dt, ends, mids, feet_vel, stance, weights = self._intervals(t, q)
        k = dt.size
        g = self.geometry
        m = float(g.mass_kg)
        m_mod = g.module_mass_kg
        feet = mids.feet.reshape(k, -1, 2)
        centers = mids.centers
        center_vel = (ends.centers[1:] - ends.centers[:-1]) / dt[:, None, None]
        inertia = m_mod * (
            np.einsum("kic,kic->k", centers, centers) + self.n * g.module_length_m**2 / 12.0
        )
        coupling = m_mod * (
            centers[..., 0] * center_vel[..., 1] - centers[..., 1] * center_vel[..., 0]
        ).sum(axis=-1)
        poses = np.empty((k, 3))
        impulse = self._no_impulse(k)
        eps = np.array([self.config.slip_eps_m_s])
        field_, contacts = self.config.field, self._contacts
        if field_ is not None:
            hips, hips_vel = _hip_motion(ends, mids, dt)
        for i in range(k):
            w_pred = (self._ang_mom - coupling[i]) / inertia[i]
            heading_mid = self._pose[2] + 0.5 * dt[i] * w_pred
            c, s = math.cos(heading_mid), math.sin(heading_mid)
            vx, vy = self._velocity
            pred = np.array([[c * vx + s * vy, -s * vx + c * vy, w_pred]])
            stiffness = np.array([[m, m, inertia[i]]]) / dt[i]
            problem = TwistProblem(feet[i : i + 1], feet_vel[i : i + 1], weights[i : i + 1])
            solved = False
            if field_ is not None and contacts is not None:
                mid_pose = np.array([self._pose[0], self._pose[1], heading_mid])
                dist, normal_world = self._probe.distances(
                    field_, se2.to_world(hips[i], mid_pose), se2.to_world(feet[i], mid_pose)
                )
                mask, on_top = contacts.masks(dist.min(axis=-1)[None], stance[i : i + 1])
                contacts.on_top = on_top[-1].copy()
                if mask.any():
                    touching, share = LegProbe.contacts(dist[None], mask, self.config.foot_radius_m)
                    normals, limit, points, points_vel = self._brick_contacts(
                        touching,
                        share,
                        normal_world[None],
                        np.array([heading_mid]),
                        weights[i : i + 1],
                        (hips[i : i + 1], hips_vel[i : i + 1]),
                        (feet[i : i + 1], feet_vel[i : i + 1]),
                    )
                    sol = solve_contact_twists(
                        problem,
                        normals,
                        limit,
                        eps=eps,
                        stiffness=stiffness,
                        twist_pred=pred,
                        points=points,
                        shape_vel=points_vel,
                    )
                    twist = sol.twist[0]
                    reaction = se2.rotate_vectors(sol.reaction, np.array([heading_mid]))
                    impulse[i] = reaction[0].reshape(impulse.shape[1], -1, 2).sum(axis=1) * dt[i]
                    self.contact_steps += 1
                    solved = True
            if not solved:
                twist = solve_twists_fast(
                    problem, eps=eps, stiffness=stiffness, twist_pred=pred
                ).twist[0]
            self._velocity = np.array([c * twist[0] - s * twist[1], s * twist[0] + c * twist[1]])
            self._ang_mom = inertia[i] * twist[2] + coupling[i]
            self._pose = se2.compose(self._pose, se2.exp_twist(twist * dt[i]))
            poses[i] = self._pose
            self._last_twist = twist
        return poses, impulse

    # ------------------------------------------------------------------ output

    def history(self) -> WorldHistory:
        """A copy of every integrated sample so far."""
        with self._lock:
            n = self._buffer.n
            b = self._buffer
            return WorldHistory(
                b.t[:n].copy(), b.pose[:n].copy(), b.joints[:n].copy(), b.impulse[:n].copy()
            )

    @property
    def latest_time(self) -> float | None:
        """Time (s) of the last integrated sample, or None before the first."""
        with self._lock:
            return self._last_time()

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(pose (3,), joints (J,)) at time t (s), interpolated in the history; after its end the
        pose moves on with the last twist (up to 50 ms) and the joints hold the newest sample.
        Before the first sample: the first state. None when there is no sample yet."""
        with self._lock:
            n = self._buffer.n
            if n == 0:
                return None
            times = self._buffer.t[:n]
            if t >= times[-1]:
                pose = self._buffer.pose[n - 1].copy()
                ahead = min(t - times[-1], _EXTRAPOLATE_MAX_S)
                if ahead > 0 and np.any(self._last_twist):
                    pose = se2.compose(pose, se2.exp_twist(self._last_twist * ahead))
                q = self._pending_q[-1] if self._pending_q else self._buffer.joints[n - 1]
                return pose, q.copy()
            i = int(np.searchsorted(times, t, side="right"))
            if i == 0:
                return self._buffer.pose[0].copy(), self._buffer.joints[0].copy()
            t0, t1 = times[i - 1], times[i]
            a = (t - t0) / (t1 - t0)
            p0, p1 = self._buffer.pose[i - 1], self._buffer.pose[i]
            pose = p0 + a * (p1 - p0)
            q = self._buffer.joints[i - 1] + a * (
                self._buffer.joints[i] - self._buffer.joints[i - 1]
            )
            return pose, q

    def bodies_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """World module centres (n, 2) m, module headings (n,) rad and feet (n, 2, 2) m at t."""
        state = self.state_at(t)
        if state is None:
            return None
        pose, q = state
        shape = self.shape(q)
        centres = se2.to_world(shape.centers, pose)
        feet = se2.to_world(shape.feet.reshape(-1, 2), pose).reshape(self.n, 2, 2)
        return centres, shape.headings + pose[2], feet


def leg_ends(shape: BodyShape) -> tuple[np.ndarray, np.ndarray]:
    """Each leg's hip and foot tip (..., F, 2), F = 2n legs in foot order [module, side] (m)."""
    lead = shape.feet.shape[:-3]
    return shape.leg_hips.reshape(*lead, -1, 2), shape.feet.reshape(*lead, -1, 2)


def _hip_motion(ends: BodyShape, mids: BodyShape, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The legs' hips at the K interval midpoints and their velocities (K, F, 2), body frame."""
    hips_end, _ = leg_ends(ends)
    hips_mid, _ = leg_ends(mids)
    return hips_mid, (hips_end[1:] - hips_end[:-1]) / dt[:, None, None]


def _compose_steps(
    pose: np.ndarray, twist: np.ndarray, dt: np.ndarray, half: bool = False
) -> np.ndarray:
    """World poses (K, 3) after each interval of body twist (K, 3) per s over dt (K,), from
    `pose`; with `half`, the poses at each interval's midpoint instead."""
    delta = se2.exp_twist(twist * dt[:, None])
    half_delta = se2.exp_twist(twist * (0.5 * dt)[:, None]) if half else None
    out = np.empty((dt.size, 3))
    x, y, h = (float(v) for v in pose)
    for i in range(dt.size):
        c, s = math.cos(h), math.sin(h)
        if half_delta is not None:
            dx, dy, dh = half_delta[i]
            out[i] = (x + c * dx - s * dy, y + s * dx + c * dy, h + dh)
        dx, dy, dh = delta[i]
        x, y, h = x + c * dx - s * dy, y + s * dx + c * dy, h + dh
        if half_delta is None:
            out[i] = (x, y, h)
    return out


# ---------------------------------------------------------------------------- measuring


@dataclass(frozen=True)
class GaitMotion:
    """What the body did over the gait: per-cycle step lengths and the totals.

    cycle_steps_m: CoG displacement of each whole cycle along that cycle's mean heading (m, + is
    head first). distance_m: straight-line CoG displacement over the gait; path_m: CoG path length
    over the gait; heading_change_rad; total_distance_m: from the first to the last sample.
    """

    cycle_steps_m: tuple[float, ...]
    distance_m: float
    path_m: float
    heading_change_rad: float
    total_distance_m: float
    start_pose: tuple[float, float, float]
    end_pose: tuple[float, float, float]

    @property
    def mean_step_m(self) -> float:
        """Mean step length over the whole cycles (m/cycle), NaN if there is none."""
        return float(np.mean(self.cycle_steps_m)) if self.cycle_steps_m else math.nan


def pose_at(history: WorldHistory, t: np.ndarray) -> np.ndarray:
    """Poses (K, 3) at times t (K,) by linear interpolation in the history (clamped at its ends)."""
    t = np.asarray(t, dtype=float)
    return np.stack([np.interp(t, history.t, history.pose[:, j]) for j in range(3)], axis=-1)


def gait_motion(
    history: WorldHistory, t_start: float, freq_hz: float, cycles: float | None = None
) -> GaitMotion:
    """Step lengths of the whole cycles from `t_start` (s, the first gait set point) at `freq_hz`,
    up to `cycles` cycles or the end of the history; like the model's step length, each cycle's
    displacement is projected on its mean heading."""
    end_t = float(history.t[-1])
    period = 1.0 / freq_hz
    whole = math.floor((end_t - t_start) / period + 1e-9)
    if cycles is not None:
        whole = min(whole, math.floor(cycles + 1e-9))
    steps = []
    for c in range(max(whole, 0)):
        ts = t_start + period * np.linspace(c, c + 1, 65)
        poses = pose_at(history, ts)
        axis = se2.unit_heading(poses[:-1, 2] + 0.5 * np.diff(poses[:, 2])).mean(axis=0)
        axis /= np.linalg.norm(axis)
        steps.append(float(np.dot(poses[-1, :2] - poses[0, :2], axis)))
    gait_end = t_start + period * (cycles if cycles is not None else (end_t - t_start) / period)
    inside = (history.t >= t_start) & (history.t <= gait_end)
    ends = pose_at(history, np.array([t_start, min(gait_end, end_t)]))
    path_pts = history.pose[inside, :2]
    path = (
        float(np.linalg.norm(np.diff(path_pts, axis=0), axis=1).sum()) if inside.sum() > 1 else 0.0
    )
    return GaitMotion(
        tuple(steps),
        float(np.linalg.norm(ends[1, :2] - ends[0, :2])),
        path,
        float(ends[1, 2] - ends[0, 2]),
        float(np.linalg.norm(history.pose[-1, :2] - history.pose[0, :2])),
        tuple(float(v) for v in history.pose[0]),  # type: ignore[arg-type]
        tuple(float(v) for v in history.pose[-1]),  # type: ignore[arg-type]
    )


@dataclass(frozen=True)
class FieldCycles:
    """Per whole gait cycle (as `gait_motion` counts them) of a run with a field: the share of
    the feet that stood over the board (0..1, sampled 64 times a cycle) and how long a brick
    pushed some leg (s; in the history's thinned part, `HISTORY_FULL_S`, a whole thinned
    interval counts)."""

    on_board: tuple[float, ...]
    contact_s: tuple[float, ...]


def field_cycles(
    world: SimWorld, history: WorldHistory, t_start: float, freq_hz: float, cycles: int
) -> FieldCycles:
    """`FieldCycles` of the first `cycles` whole cycles from `t_start` (s) at `freq_hz` of a
    `history` integrated by `world` (which has the field)."""
    field_ = world.config.field
    assert field_ is not None
    period = 1.0 / freq_hz
    on_board: list[float] = []
    contacts: list[float] = []
    pushed = np.abs(history.brick_impulse).sum(axis=(1, 2)) > 0
    dt = np.diff(history.t, prepend=history.t[0])
    x0, y0 = field_.origin
    x1, y1 = x0 + field_.size_m[0], y0 + field_.size_m[1]
    for c in range(cycles):
        a, b = t_start + c * period, t_start + (c + 1) * period
        ts = a + period * (np.arange(64) + 0.5) / 64
        rows = np.clip(np.searchsorted(history.t, ts), 0, history.t.size - 1)
        feet = world.shape(history.joints[rows]).feet.reshape(ts.size, -1, 2)
        xy = se2.to_world(feet, pose_at(history, ts))
        inside = (xy[..., 0] >= x0) & (xy[..., 0] <= x1) & (xy[..., 1] >= y0) & (xy[..., 1] <= y1)
        on_board.append(float(inside.mean()))
        span = (history.t > a) & (history.t <= b)
        contacts.append(float(dt[span & pushed].sum()) if pushed.size == history.t.size else 0.0)
    return FieldCycles(tuple(on_board), tuple(contacts))


def model_step_length(robot: RobotConfig, gait: GaitParams, mu: float) -> float:
    """The quasi-static model's step length (m/cycle, + head first) for this robot, gait and μ."""
    geometry = RobotGeometry.from_config(robot)
    return float(simulate_cycles([gait], geometry, mu=mu).step_length_m[0])


# ---------------------------------------------------------------------------- offline trials


class FakeClock:
    """A settable clock (s) for servos and worlds that run faster than real time."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@dataclass(frozen=True)
class OfflineTrial:
    """An offline trial: the world after it, the gait start time (s) and the motion."""

    world: SimWorld
    t_gait_start: float
    motion: GaitMotion
    bus: LoopbackBus


def simulate_trial(
    robot: RobotConfig,
    gait: GaitParams,
    freq_hz: float,
    cycles: float,
    *,
    hz: float = 200.0,
    config: WorldConfig | None = None,
    no_load_rpm: float | None = None,
    check_safety: bool = True,
    from_rest: bool = False,
    ramp_speed_rad_s: float = 1.0,
) -> OfflineTrial:
    """Run `cycles` cycles of `gait` at `freq_hz` without real time, as `robotctl run --sim` does.

    The servos start in the gait's first pose (or, with `from_rest`, in the rest pose, ramped into
    the gait at `ramp_speed_rad_s` as the run lifecycle does); each control tick (`hz`) writes the
    slew-limited goals in one SYNC_WRITE on a loopback bus whose servos run on a fake clock, and
    the world samples them every `config.step_s`. `check_safety` runs `check_gait` at `freq_hz`
    first (UnsafeGaitError as `robotctl run` would refuse it).
    """
    from robot_ctl.control.ramps import ramp_between

    config = config or WorldConfig()
    generator = GaitGenerator(gait, robot.n_modules)
    if check_safety:
        check_gait(robot, generator, freq_hz=freq_hz)
    jointmap = JointMap(robot)
    first = jointmap.to_radians(generator.at(0.0))
    start = jointmap.rest_pose() if from_rest else first
    ramp = list(ramp_between(start, first, ramp_speed_rad_s, hz)) if from_rest else []
    clock = FakeClock()
    ids = [int(i) for i in jointmap.servo_ids]
    servos = robot_servos(robot, clock, no_load_rpm, start)
    bus = LoopbackBus(servos=servos, clock=clock)
    bus.open()
    bus.set_torque(ids, True)
    world = SimWorld(robot, config)
    joints = ServoJoints(jointmap, servos)
    slew = SlewLimiter.for_robot(robot)
    step = config.step_s
    period = 1.0 / hz
    gait_ticks = ticks_for_cycles(cycles, hz, freq_hz)
    total_ticks = len(ramp) + gait_ticks
    t_gait = len(ramp) * period
    end_t = total_ticks * period + 0.02
    commanded = start
    next_tick = 0
    k = 0
    omega = TWO_PI * freq_hz
    while True:
        t = k * step
        if t > end_t + 1e-12:
            break
        while next_tick <= total_ticks and next_tick * period <= t + 1e-12:
            clock.t = next_tick * period
            if next_tick < len(ramp):
                pose = ramp[next_tick]
            else:
                pose = jointmap.to_radians(generator.at(omega * (next_tick * period - t_gait)))
            commanded = slew.limit(commanded, pose, period)
            bus.write_goals(ids, jointmap.to_ticks(commanded).tolist())
            next_tick += 1
        clock.t = t
        world.feed(*joints.read())
        k += 1
    world.flush()
    motion = gait_motion(world.history(), t_gait, freq_hz, cycles)
    return OfflineTrial(world, t_gait, motion, bus)
