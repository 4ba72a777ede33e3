"""The swing stall: a raised foot that grazes a brick stalls its leg pair's retraction servo."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.jointmap import JointMap
from robot_ctl.gait import GaitParams
from sim_backend.obstacles import LegProbe, ObstacleField, StallState, SwingStall
from sim_backend.world import STALL_CATCH_UP_RAD_S, SimWorld, WorldConfig, simulate_trial

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import lego_field  # noqa: E402  (tools/lego_field.py: the study's trial)

ROBOT = load_robot(default_robot_path(6))
LEG_M = 0.12
RADIUS_M = 0.005
CELL_M = 0.015
# Equal flat-floor step (16 cm/cycle), as in tests/test_lego_field.py.
BODY_DOMINATED = GaitParams("beta0", math.radians(16.304014), 0.0)
LEG_DOMINATED = GaitParams("beta90", 0.0, math.radians(18.992063))


def right_foot(theta: float) -> np.ndarray:
    """The right foot tip of a pair with its hip at the origin, heading 0, retraction θ (m)."""
    return np.array([-LEG_M * math.sin(theta), -LEG_M * math.cos(theta)])


def brick_at(point: np.ndarray) -> ObstacleField:
    """A board whose one brick is the cell centred on `point` (world, m)."""
    origin = (float(point[0]) - 1.5 * CELL_M, float(point[1]) - 1.5 * CELL_M)
    return ObstacleField(np.array([[1, 1]]), rows=3, cols=3, cell_m=CELL_M, origin=origin)


def stall_model(field: ObstacleField, reach_m: float = 0.0) -> SwingStall:
    """The swing stall of a 12 cm leg probed at its tip (and over its outer `reach_m`), bricks
    11.4 mm high, threshold 1°."""
    return SwingStall(
        field,
        LegProbe.along(LEG_M, reach_m, RADIUS_M),
        leg_length_m=LEG_M,
        reach_m=reach_m,
        foot_radius_m=RADIUS_M,
        brick_height_m=0.0114,
        lift_threshold_rad=math.radians(1.0),
        max_speed_rad_s=STALL_CATCH_UP_RAD_S,
    )


def sweep(
    stall: SwingStall, theta: np.ndarray, lift_deg: np.ndarray
) -> tuple[np.ndarray, StallState]:
    """One pair (hip at the origin, heading 0) driven through servo angles `theta` (K,) rad with
    lifts `lift_deg` (K,), 1 ms apart, from rest at θ = 0."""
    k = theta.size
    out, state = stall.advance(
        StallState.at(np.zeros(1)),
        np.full(k, 0.001),
        theta[:, None],
        np.radians(lift_deg)[:, None],
        np.zeros((k, 1, 2)),
        np.zeros((k, 1)),
    )
    return out[:, 0], state


def test_a_raised_foot_on_a_brick_holds_the_retraction_until_it_rises_then_catches_up() -> None:
    """The right foot swings back along its arc at 1 rad/s, 2° of lift (tip 8 mm up, below the
    11.4 mm brick): it stops where its tip's disc meets the brick and the pair's angle holds;
    lifted to 6° (tip 24 mm up) it passes, the angle catching up at the AX-12A's no-load
    speed until it is back on the servo's own angle."""
    stall = stall_model(brick_at(right_foot(0.35)))
    raw = np.concatenate((np.linspace(0.001, 0.6, 600), np.full(100, 0.6)))
    lift = np.where(np.arange(raw.size) < 600, 2.0, 6.0)
    theta, state = sweep(stall, raw, lift)
    held = np.flatnonzero(theta[:600] < raw[:600] - 1e-9)
    assert held.size > 100, "the brick never blocked the foot"
    blocked_at = theta[held[0]]
    assert 0.2 < blocked_at < 0.35
    assert np.all(theta[held[0] : 600] == blocked_at), "the angle moved on while blocked"
    dist, _ = stall.field.nearest(right_foot(blocked_at)[None])
    assert RADIUS_M - 2e-4 < dist[0] <= RADIUS_M + 1e-6, f"stopped {dist[0] * 1000:.2f} mm off"
    catch = np.diff(theta[599:])
    assert catch[0] == pytest.approx(STALL_CATCH_UP_RAD_S * 0.001)
    assert np.all(catch <= STALL_CATCH_UP_RAD_S * 0.001 + 1e-12)
    assert theta[-1] == raw[-1] and state.lag[0] == 0.0 and not state.blocked[0]
    assert state.spells == 1
    assert state.blocked_s == pytest.approx((600 - held[0]) * 0.001, abs=0.0015)
    assert state.max_lag_rad == pytest.approx(0.6 - blocked_at, abs=1e-9)


def test_a_stalled_pair_follows_its_servo_again_when_the_motion_reverses() -> None:
    """Still low, the servo turns back: the pair stays at the brick until the servo's angle is
    back below it, then follows it exactly (the foot moves away from the brick)."""
    stall = stall_model(brick_at(right_foot(0.35)))
    raw = np.concatenate((np.linspace(0.001, 0.6, 600), np.linspace(0.599, 0.0, 600)))
    theta, _ = sweep(stall, raw, np.full(raw.size, 2.0))
    blocked_at = theta[599]
    assert blocked_at < 0.35
    free = raw < blocked_at
    assert np.all(theta[600:][~free[600:]] == blocked_at)
    assert np.array_equal(theta[600:][free[600:]], raw[600:][free[600:]])


@pytest.mark.parametrize("lift_deg", [0.5, -2.0, 8.0])
def test_no_stall_with_both_feet_down_the_foot_in_stance_or_high_above_the_brick(
    lift_deg: float,
) -> None:
    """0.5°: both feet down (the stance contacts deal with bricks); −2°: the right foot is the
    stance foot, the left one is raised on the other side; 8°: the right foot is 32 mm up."""
    stall = stall_model(brick_at(right_foot(0.35)))
    raw = np.linspace(0.001, 0.6, 600)
    theta, state = sweep(stall, raw, np.full(raw.size, lift_deg))
    assert np.array_equal(theta, raw) and state.spells == 0


def test_raised_foot_height_grows_with_lift_and_along_the_leg() -> None:
    """Tip of a level pair: 2 l sin|lift| (4.2 mm at 1°, the brick's top at 2.7°); a shaft
    probed over 40 mm rises from its tip to the brick's top at the probe's inner end."""
    tips = stall_model(brick_at(np.zeros(2)))
    up = tips.heights(np.array([0.0, 0.0]), np.radians([1.0, 2.72]))[:, 0]
    assert up[0] == pytest.approx(2 * LEG_M * math.sin(math.radians(1.0)))
    assert up[1] == pytest.approx(0.0114, abs=1e-4)
    shafts = stall_model(brick_at(np.zeros(2)), reach_m=0.04)
    level = shafts.heights(np.array(0.0), np.array(0.0))
    assert level[0] == 0.0 and level[-1] == pytest.approx(0.0114)
    assert np.all(np.diff(level) > 0)


def synthetic_joints(jm: JointMap, t: np.ndarray, lift_deg: np.ndarray) -> np.ndarray:
    """Joint samples (K, J): straight body, every foot down and still except module 3's pair,
    tilted `lift_deg` (K,) (left foot down, right raised) and sweeping θ 0 → 0.5 rad over the
    first 0.5 s, then held."""
    q = np.zeros((t.size, jm.size))
    q[:, jm.lift_index[2]] = np.radians(lift_deg)
    q[:, jm.retract_index[2]] = np.minimum(t, 0.5)
    return q


def test_in_the_world_a_grazed_brick_holds_the_pair_and_its_stance_foot_loses_stroke() -> None:
    """Module 3's pair sweeps with its right foot raised 2° (the other feet stand). A brick put
    on that foot's path (found in a run without bricks) holds module 3's retraction while the
    foot is low, so its stance foot's stroke is lost and the body moves less; lifted to 10°,
    the pair catches up with its servo. Without the swing stall the joints are the servos'."""
    jm = JointMap(ROBOT)
    t = np.arange(0, 0.701, 0.001)
    q = synthetic_joints(jm, t, np.where(t < 0.6, 2.0, 10.0))
    free = SimWorld(ROBOT, WorldConfig())
    free.feed_many(t, q)
    free.flush()
    feet = free.bodies_at(0.3)
    assert feet is not None
    brick = brick_at(feet[2][2, 1])  # module 3, right foot, at θ = 0.3 rad
    worlds = {}
    for on in (False, True):
        world = SimWorld(ROBOT, WorldConfig(field=brick, swing_stall=on))
        world.feed_many(t, q)
        world.flush()
        worlds[on] = world
    history = worlds[True].history()
    theta = history.joints[:, jm.retract_index[2]]
    servo = q[:, jm.retract_index[2]]
    held = theta < servo - 1e-9
    first = np.flatnonzero(held)[0]
    low_end = round(0.6 / 0.001)
    assert 0.15 < theta[first] < 0.3  # the tip disc (5 mm) meets the cell 12.5 mm early
    assert np.all(theta[first:low_end] == theta[first]), "the pair moved on while low"
    assert theta[-1] == servo[-1]
    catch = np.diff(theta[low_end - 1 :])
    assert catch.max() == pytest.approx(STALL_CATCH_UP_RAD_S * 0.001)
    state = worlds[True].stall_state
    assert state is not None and state.spells == 1
    off = worlds[False].history()
    assert np.array_equal(off.joints, q), "without the swing stall the joints are the servos'"
    # The stance foot's stroke is lost while held: the body moves less until the pair is free.
    moved_free = np.linalg.norm(np.diff(off.pose[: low_end + 1, :2], axis=0), axis=1).sum()
    moved_held = np.linalg.norm(np.diff(history.pose[: low_end + 1, :2], axis=0), axis=1).sum()
    assert moved_held < 0.8 * moved_free, f"{moved_held * 1000:.2f} vs {moved_free * 1000:.2f} mm"


def test_swing_stall_without_bricks_is_the_world_without_a_field() -> None:
    """The leg-dominated gait with the swing stall over an empty board moves exactly as on the
    bare floor."""
    empty = ObstacleField(np.zeros((0, 2), dtype=int), origin=(-0.55, -0.45))
    runs = [
        simulate_trial(ROBOT, LEG_DOMINATED, 1.0, 1, config=config).world.history()
        for config in (
            WorldConfig(step_s=0.002),
            WorldConfig(step_s=0.002, field=empty, swing_stall=True),
        )
    ]
    assert np.array_equal(runs[0].pose, runs[1].pose)
    assert np.array_equal(runs[0].joints, runs[1].joints)


def test_the_swing_stall_leaves_a_body_dominated_gait_alone_and_stalls_a_leg_dominated_one() -> (
    None
):
    """Through the same seeded board (ρ = 0.06): the body-dominated gait (Θ_leg = 0) never moves
    its retraction joints, so nothing stalls and its step is the same with or without the
    swing stall; the leg-dominated gait's raised feet do graze bricks and stall."""
    options = {"cycles": 2, "step_s": 0.002}
    out = {}
    for gait in (BODY_DOMINATED, LEG_DOMINATED):
        trials = [
            lego_field.run_lego_trial(ROBOT, gait, 360, 360002, swing_stall=on, **options)
            for on in (False, True)
        ]
        out[gait.name] = trials
    body_off, body_on = out["beta0"]
    assert body_on.stalls.spells == 0 and body_on.step_m == body_off.step_m
    leg_on = out["beta90"][1]
    assert leg_on.stalls.spells > 0, "no raised foot of the leg-dominated gait met a brick"
    assert 0 < leg_on.stalls.max_lag_rad < math.radians(5)


def test_world_config_rejects_a_bad_brick_height() -> None:
    """A brick height must be positive and below 10 cm."""
    for bad in (0.0, -0.01, 0.2, math.nan):
        with pytest.raises(ValueError, match="brick_height_m"):
            WorldConfig(brick_height_m=bad)


def test_lego_field_study_rejects_a_bad_brick_height(capsys: pytest.CaptureFixture[str]) -> None:
    """`--brick-height-mm 0` is a usage error (exit 2) naming the flag."""
    with pytest.raises(SystemExit) as exit_info:
        lego_field.main(["--study", "--swing-stall", "--brick-height-mm", "0", "--out", "/tmp"])
    assert exit_info.value.code == 2
    assert "--brick-height-mm" in capsys.readouterr().err
