"""The simulated world's kernel: joint samples in, body poses out, against the locomotion model."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.jointmap import JointMap
from robot_ctl.gait import GaitGenerator, parse_gait
from robot_ctl.model.dynamic import simulate_dynamic
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.quasistatic import simulate_cycles
from sim_backend.markers import MarkerConfig, MarkerSynth
from sim_backend.world import (
    FakeClock,
    ServoJoints,
    SimWorld,
    WorldConfig,
    gait_motion,
    make_servos,
    model_step_length,
    stance_from_lift,
)

ROBOT = load_robot(default_robot_path(6))
JM = JointMap(ROBOT)


def feed_gait(world: SimWorld, name: str, cycles: float, freq: float = 1.0) -> None:
    """Feed the exact gait kinematics (no servos) every step_s."""
    gen = GaitGenerator(parse_gait(name), ROBOT.n_modules)
    step = world.config.step_s
    for t in np.arange(0.0, cycles / freq + 1e-9, step):
        world.feed(float(t), JM.to_radians(gen.at(2 * math.pi * freq * t)))
    world.flush()


def test_stance_follows_the_lift_sign_with_both_feet_down_inside_the_threshold() -> None:
    lift = np.radians([20.0, -20.0, 0.5, -0.5, 0.0, 1.5, -1.5])
    stance = stance_from_lift(lift, math.radians(1.0))
    assert stance.tolist() == [
        [True, False],  # lift > 0 presses the left (+y) foot down, raises the right
        [False, True],
        [True, True],
        [True, True],
        [True, True],
        [True, False],
        [False, True],
    ]


@pytest.mark.parametrize("name", ["body60", "hybrid45_15"])
def test_exact_gait_kinematics_reproduce_the_model_step_length(name: str) -> None:
    world = SimWorld(ROBOT, WorldConfig(mu=0.5))
    feed_gait(world, name, cycles=2)
    motion = gait_motion(world.history(), 0.0, 1.0, 2)
    model = model_step_length(ROBOT, parse_gait(name), 0.5)
    err = motion.cycle_steps_m[-1] / model - 1
    assert model > 0 and motion.cycle_steps_m[-1] > 0, "moves head first"
    assert abs(err) < 0.005, f"{name}: world {motion.cycle_steps_m} m vs model {model:.4f} m"


@pytest.mark.parametrize("duty", [0.3, 0.4, 0.7])
def test_the_model_moves_the_feet_the_robot_moves_at_a_duty_off_half(
    tmp_path: Path, duty: float
) -> None:
    """D = 0.7: one servo turns the rigid leg pair, so the right foot follows −θ_l, not the
    paper's θ_l(τ_c + π). The model took the paper's right leg and predicted +17.7 cm/cycle and
    no turn, where the world (and the robot) step +11 cm and turn (audit18_model 1). D < 0.5:
    one lift servo cannot raise both feet, so both stand where the paper has both in swing; the
    model let them swing and predicted 3 times the world's step (review18 1)."""
    gait_file = tmp_path / "legd.yaml"
    gait_file.write_text(f"leg_deg: 30\nduty: {duty}\n", encoding="utf-8")
    world = SimWorld(ROBOT, WorldConfig(mu=0.5))
    feed_gait(world, str(gait_file), cycles=2)
    motion = gait_motion(world.history(), 0.0, 1.0, 2)
    model = model_step_length(ROBOT, parse_gait(str(gait_file)), 0.5)
    err = motion.cycle_steps_m[-1] / model - 1
    assert abs(err) < 0.01, f"world {motion.cycle_steps_m} m vs model {model:.4f} m"


def test_quasistatic_world_does_not_depend_on_mu_and_does_not_move_without_shape_change() -> None:
    slow = SimWorld(ROBOT, WorldConfig(mu=0.1, step_s=0.002))
    grippy = SimWorld(ROBOT, WorldConfig(mu=0.9, step_s=0.002))
    feed_gait(slow, "body45", cycles=0.5)
    feed_gait(grippy, "body45", cycles=0.5)
    assert np.allclose(slow.history().pose, grippy.history().pose, atol=1e-9)
    still = SimWorld(ROBOT, WorldConfig(start_pose=(0.3, -0.2, 0.5)))
    q = JM.to_radians(GaitGenerator(parse_gait("body60"), 6).at(1.0))
    for t in np.arange(0, 0.2, 0.001):
        still.feed(float(t), q)
    still.flush()
    assert np.allclose(still.history().pose, [0.3, -0.2, 0.5])


def test_start_pose_rotates_and_shifts_the_whole_motion() -> None:
    base = SimWorld(ROBOT, WorldConfig(step_s=0.002))
    turned = SimWorld(ROBOT, WorldConfig(step_s=0.002, start_pose=(1.0, 2.0, math.pi / 2)))
    feed_gait(base, "body60", cycles=0.5)
    feed_gait(turned, "body60", cycles=0.5)
    a, b = base.history().pose[-1], turned.history().pose[-1]
    # Heading +90°: the base's forward x becomes +y.
    assert b[0] == pytest.approx(1.0 - a[1], abs=1e-9)
    assert b[1] == pytest.approx(2.0 + a[0], abs=1e-9)
    assert b[2] == pytest.approx(a[2] + math.pi / 2, abs=1e-9)


def test_bodies_are_placed_about_the_pose_and_interpolated_between_samples() -> None:
    world = SimWorld(ROBOT, WorldConfig(step_s=0.002))
    feed_gait(world, "body60", cycles=0.25)
    history = world.history()
    t = 0.5 * (history.t[10] + history.t[11])
    centres, headings, feet = world.bodies_at(t)
    pose, _ = world.state_at(t)
    assert np.allclose(centres.mean(axis=0), pose[:2], atol=1e-12), "pose origin is the CoG"
    assert np.allclose(pose, 0.5 * (history.pose[10] + history.pose[11]))
    assert headings.mean() == pytest.approx(pose[2], abs=1e-12)
    hip_to_foot = np.linalg.norm(feet - centres[:, None, :], axis=-1)
    assert np.allclose(hip_to_foot, ROBOT.geometry.leg_length_m)
    # Past the last sample the pose moves on with the last twist (no jump back to rest).
    later, _ = world.state_at(history.t[-1] + 0.01)
    assert not np.allclose(later, history.pose[-1])


def test_dynamic_world_follows_the_model_dynamic_full_model() -> None:
    """The same implicit momentum step as robot_ctl.model.dynamic, driven by joint samples."""
    world = SimWorld(ROBOT, WorldConfig(mu=0.6, model="dynamic", step_s=0.002))
    feed_gait(world, "body60", cycles=2, freq=1.0)
    motion = gait_motion(world.history(), 0.0, 1.0, 2)
    geometry = RobotGeometry.from_config(ROBOT)
    run = simulate_dynamic(parse_gait("body60"), geometry, [1.0], [0.6], cycles=2)
    assert np.allclose(motion.cycle_steps_m, run.cycle_step_m[0], rtol=0.005), (
        f"dynamic world per cycle {motion.cycle_steps_m} vs model {run.cycle_step_m[0]}"
    )


def test_servo_joints_read_the_shaft_angles_in_joint_map_order() -> None:
    clock = FakeClock()
    ticks = {int(i): 512 + k for k, i in enumerate(JM.servo_ids)}
    servos = make_servos(list(ticks), clock, start_ticks=ticks)
    t, q = ServoJoints(JM, servos).read()
    assert t == 0.0
    assert np.allclose(q, JM.from_ticks(np.array(list(ticks.values()), dtype=float)))
    capped = make_servos([2, 3], clock, no_load_rpm=59.0)
    assert capped[2].memory[32] | capped[2].memory[33] << 8 == round(59.0 / 0.111)


def test_model_step_length_is_the_quasistatic_cycle() -> None:
    gait = parse_gait("leg30")
    batch = simulate_cycles([gait], RobotGeometry.from_config(ROBOT), mu=0.3)
    assert model_step_length(ROBOT, gait, 0.3) == pytest.approx(float(batch.step_length_m[0]))


def test_markers_sit_on_the_modules_with_seeded_noise_and_occlusions() -> None:
    world = SimWorld(ROBOT, WorldConfig(step_s=0.002))
    feed_gait(world, "body60", cycles=0.5)
    clean = MarkerSynth(world.bodies_at, 6, MarkerConfig(height_m=0.04))
    truth, _ = world.bodies_at(0.1)[:2]
    pos = clean.positions(0.1)
    assert pos.shape == (6, 3) and np.allclose(pos[:, :2], truth) and np.allclose(pos[:, 2], 0.04)
    config = MarkerConfig(
        foot_markers=True, noise_m=0.001, dropout_rate=0.05, dropout_frames=5, seed=7
    )
    runs = []
    for _ in range(2):
        synth = MarkerSynth(world.bodies_at, 6, config)
        runs.append(np.stack([synth.positions(t) for t in np.arange(0.0, 0.5, 1 / 360)]))
    a, b = runs
    assert a.shape[1] == 18, "6 module markers + 12 foot markers"
    assert np.array_equal(np.isnan(a), np.isnan(b)) and np.allclose(a, b, equal_nan=True)
    occluded = np.isnan(a[..., 0]).mean()
    expected = 0.05 * 5 / (1 + 0.05 * 5)
    assert 0.5 * expected < occluded < 1.5 * expected, occluded
    seen = ~np.isnan(a[..., 0])
    noise = (
        a[:, :6][seen[:, :6]]
        - np.array([synth.true_positions(t)[0][:6] for t in np.arange(0.0, 0.5, 1 / 360)])[
            seen[:, :6]
        ]
    )
    assert 0.0007 < noise.std() < 0.0013
    # Asking again for the same frame gives the same markers (no new randomness).
    synth = MarkerSynth(world.bodies_at, 6, config)
    assert np.allclose(synth.positions(0.2), synth.positions(0.2), equal_nan=True)


def test_sampling_gaps_are_bridged_so_contact_switches_stay_in_place() -> None:
    dense = SimWorld(ROBOT, WorldConfig(step_s=0.002))
    feed_gait(dense, "body60", cycles=1)
    sparse = SimWorld(ROBOT, WorldConfig(step_s=0.002))
    gen = GaitGenerator(parse_gait("body60"), 6)
    for t in np.arange(0.0, 1.0 + 1e-9, 0.025):  # a sampler starved to 40 Hz
        sparse.feed(float(t), JM.to_radians(gen.at(2 * math.pi * t)))
    sparse.flush()
    assert sparse.history().t.size > 400, "the gaps were filled at step_s"
    a = gait_motion(dense.history(), 0.0, 1.0, 1).cycle_steps_m[0]
    b = gait_motion(sparse.history(), 0.0, 1.0, 1).cycle_steps_m[0]
    assert b == pytest.approx(a, rel=0.03), (a, b)


def test_only_gaps_a_starved_sampler_leaves_are_counted_as_long() -> None:
    """Gaps of 10-15 ms are routine under `run --sim` (the sampler waits for the control loop's
    interpreter lock) and are only bridged; gaps over 25 ms are counted for the summary's
    warning."""
    gen = GaitGenerator(parse_gait("body60"), 6)
    counted = {}
    for gap_s in (0.015, 0.03):
        world = SimWorld(ROBOT, WorldConfig())
        for t in np.arange(0.0, 0.5 + 1e-9, gap_s):
            world.feed(float(t), JM.to_radians(gen.at(2 * math.pi * t)))
        world.flush()
        counted[gap_s] = world.long_gap_s
    assert counted[0.015] == 0.0
    assert counted[0.03] == pytest.approx(0.48, abs=0.031)


def test_the_world_history_of_a_long_run_is_thinned_beyond_its_recent_seconds() -> None:
    """The soak audit measured the world child growing 12 MiB per minute (every 1 ms sample
    kept): an untimed run grows without bound. Beyond HISTORY_FULL_S the history keeps every
    HISTORY_STRIDE-th sample, the fore-aft impulses summed onto it."""
    from sim_backend.world import HISTORY_FULL_S, HISTORY_STRIDE, _Buffer

    buffer = _Buffer(2, legs=2)
    t = 0.0
    for _ in range(2400):  # 120 s in 50 ms batches of 1 ms samples
        times = t + 0.001 * np.arange(1, 51)
        poses = np.column_stack([0.1 * times, np.zeros(50), np.zeros(50)])
        buffer.append(times, poses, np.zeros((50, 2)), np.full((50, 2, 2), 0.5e-3))
        t = float(times[-1])
    n = buffer.n
    kept = buffer.t[:n]
    assert n < 120_000 / 3, n  # 120000 samples kept whole before
    assert np.all(np.diff(kept) > 0) and kept[-1] == pytest.approx(120.0)
    assert buffer.impulse[:n, :, 0].sum() == pytest.approx(120 * 1000 * 1e-3)
    recent = kept[kept > kept[-1] - HISTORY_FULL_S]
    assert np.diff(recent).max() == pytest.approx(0.001)
    old = kept[: buffer.coarse]
    assert np.diff(old).max() == pytest.approx(0.001 * HISTORY_STRIDE)
    np.testing.assert_allclose(buffer.pose[:n, 0], 0.1 * kept)  # poses stay on their times


def _walk(model: str, spacing_s: Callable[[np.random.Generator], float]) -> float:
    """One body60 cycle at 1 Hz, the gait's own angles fed at times `spacing_s` apart (s):
    the step (m)."""
    gen = GaitGenerator(parse_gait("body60"), ROBOT.n_modules)
    world = SimWorld(ROBOT, WorldConfig(model=model))
    rng = np.random.default_rng(1)
    t = 0.0
    while t <= 1.0:
        world.feed(t, JM.to_radians(gen.at(2 * math.pi * t)))
        t += spacing_s(rng)
    world.feed(1.0, JM.to_radians(gen.at(2 * math.pi)))
    world.flush()
    return gait_motion(world.history(), 0.0, 1.0, 1).cycle_steps_m[0]


SPACINGS: dict[str, Callable[[np.random.Generator], float]] = {
    "2 ms": lambda rng: 0.002,
    "1.4 ms": lambda rng: 0.0014,
    "1-2 ms": lambda rng: rng.uniform(0.001, 0.002),
    "1 ms, 12 ms gaps": lambda rng: 0.012 if rng.random() < 0.01 else 0.001,
}


@pytest.mark.parametrize("spacing", sorted(SPACINGS))
@pytest.mark.parametrize("model", ["quasistatic", "dynamic"])
def test_the_world_walks_the_same_however_its_samples_are_spaced(model: str, spacing: str) -> None:
    """review26R: the dynamic world filled a gap from its lagged shape, not from the servo
    angles, and lagged the fill once more: with samples 2 ms apart it walked 13 % short (n = 6;
    `run --sim` 17 %, n = 3: 27 %). Now only the sampling itself (how well the samples trace
    the joints' path) moves the body differently: 0.2 % here."""
    every_1 = _walk(model, lambda rng: 0.001)
    other = _walk(model, SPACINGS[spacing])
    assert other == pytest.approx(every_1, rel=0.002), (
        f"{model} world: {every_1:.4f} m with a sample every 1 ms, {other:.4f} m every {spacing}"
    )


def test_the_dynamic_shape_lag_is_exact_for_joints_moving_linearly_between_samples() -> None:
    """The dynamic world's shape is the first-order lag of the servo angles taken as linear
    between samples, solved exactly: a ramp's lag is s (t - τ (1 - e^(-t/τ))) at every sample,
    however the samples are spaced (gaps filled or not), and the quasi-static world keeps the
    angles as they came."""
    slope = np.linspace(-0.5, 0.5, JM.size)  # rad/s
    rng = np.random.default_rng(3)
    t = np.cumsum(np.concatenate(([0.0], rng.choice([0.0004, 0.0011, 0.0014, 0.006], 150))))
    for model in ("dynamic", "quasistatic"):
        world = SimWorld(ROBOT, WorldConfig(model=model))
        world.feed_many(t, t[:, None] * slope)
        world.flush()
        history = world.history()
        got = history.joints[np.isin(history.t, t)]
        tau = world.config.shape_lag_s
        lag = t - tau * -np.expm1(-t / tau) if model == "dynamic" else t
        assert np.abs(got - lag[:, None] * slope).max() < 1e-12, model
