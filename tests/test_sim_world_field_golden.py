"""The world with a Lego field, made faster, moves the body exactly as before.

Golden values: `simulate_trial` (1 cycle at 1 Hz, n = 6, the 120-brick board of seed 1 placed as
`robotctl run --sim --field` places it) run with the world before its speed-up (the checkout's
sim_backend with `ObstacleField.nearest`'s 3 × 3 loop and `robot_ctl.model.friction.solve_twists`
for every solve), numpy 2.4, x86-64. The new code reproduced them bit for bit; the test allows
1e-9 m (and rad) so that another numpy build's last bits do not fail it. The solver and the
brick look-up are also checked bit for bit against their references on the spot.
"""

from __future__ import annotations

import numpy as np
import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.gait import parse_gait
from robot_ctl.model.friction import TwistProblem, solve_twists
from sim_backend.obstacles import (
    CONTACT_EPS_LEVELS,
    BrickTerm,
    ObstacleField,
    solve_contact_twists,
)
from sim_backend.twist_solver import solve_twists_fast
from sim_backend.world import WorldConfig, simulate_trial

ROBOT = load_robot(default_robot_path(6))
BOARD = ObstacleField.generate(seed=1)
FIELD = BOARD.placed((-0.55, -0.5 * BOARD.size_m[1]))

# name: (gait, control Hz, world options, golden: mid pose, end pose, step (m), Σ impulse (N s),
# contact steps, stall spells)
GOLDEN = {
    "body60_200": (
        "body60",
        200.0,
        {},
        (0.21371442637874563, -0.02636727821955355, -0.009472674322459324),
        (0.43995548240598525, 0.0048883460347503155, 0.010311577318045816),
        0.4317699952102361,
        -0.024370183284105156,
        51,
        None,
    ),
    "leg30_50": (
        "leg30",
        50.0,
        {},
        (0.1246651811839517, 0.0038120921856257, 0.01753500971699897),
        (0.25272494577137594, 0.0031899103151628843, -0.0002793731785003534),
        0.2474640463522889,
        0.5989976974724189,
        500,
        None,
    ),
    "body60_200_reach40": (
        "body60",
        200.0,
        {"leg_reach_m": 0.04},
        (0.17991323240738272, 0.0045888211578420076, 0.039992938398243257),
        (0.40022553971605573, 0.037887399137491555, 0.10560728106623662),
        0.39366364549543964,
        -0.5174221764876995,
        422,
        None,
    ),
    "leg30_200_reach40_stall": (
        "leg30",
        200.0,
        {"leg_reach_m": 0.04, "swing_stall": True},
        (0.11242142077540794, 0.0032278262093769932, 0.0044265002596072965),
        (0.25218821762740296, -0.0019912358342561963, -0.022182686024413607),
        0.24723926699658277,
        0.36825845506814103,
        625,
        3,
    ),
    # Re-taken when the dynamic world's shape lag became exact over each sample interval (it
    # held each interval's end value before; review26R): 6 µm less step, 2 more contact steps.
    "body60_200_dynamic": (
        "body60",
        200.0,
        {"model": "dynamic"},
        (0.1826158707357532, -0.02336563563208317, -0.00743660405671057),
        (0.4166579394130097, -0.014344470417587104, -0.08228074254197762),
        0.4086295372876918,
        -0.13833767211427603,
        130,
        None,
    ),
}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_field_world_moves_as_before_the_speed_up(name: str) -> None:
    gait, hz, options, mid, end, step, impulse, contact_steps, spells = GOLDEN[name]
    config = WorldConfig(field=FIELD, **options)
    trial = simulate_trial(
        ROBOT, parse_gait(gait), 1.0, 1.0, hz=hz, config=config, check_safety=False
    )
    history = trial.world.history()
    assert history.t.size == 1021
    assert history.pose[history.t.size // 2] == pytest.approx(mid, abs=1e-9)
    assert history.pose[-1] == pytest.approx(end, abs=1e-9)
    assert trial.motion.cycle_steps_m == pytest.approx((step,), abs=1e-9)
    assert history.brick_impulse_x.sum() == pytest.approx(impulse, abs=1e-9)
    assert trial.world.contact_steps == contact_steps
    stall = trial.world.stall_state
    assert (None if stall is None else stall.spells) == spells


def world_like_problems(rng: np.random.Generator, b: int, f: int = 12) -> TwistProblem:
    """Problems shaped like the world's: feet within 0.4 m, shape speeds up to 1 m/s, some
    feet in swing (weight 0)."""
    points = rng.uniform(-0.4, 0.4, (b, f, 2))
    vel = rng.normal(0.0, 0.3, (b, f, 2)) * rng.uniform(1e-3, 1.0, (b, 1, 1))
    weights = rng.uniform(0.5, 1.5, (b, f)) * (rng.random((b, f)) < 0.7)
    weights[:, :2] += 0.5  # at least two stance feet
    return TwistProblem(points, vel, weights)


@pytest.mark.parametrize("b", [1, 7, 40])
def test_fast_solver_is_the_reference_bit_for_bit(b: int) -> None:
    rng = np.random.default_rng(b)
    problem = world_like_problems(rng, b)
    ref, fast = solve_twists(problem), solve_twists_fast(problem)
    assert np.array_equal(fast.twist, ref.twist)
    assert fast.iterations == ref.iterations
    assert np.array_equal(fast.decrement, ref.decrement)
    # The dynamic world's implicit step: inertia, predicted twist, fixed ε.
    stiffness = rng.uniform(1.0, 300.0, (b, 3))
    pred = rng.normal(0.0, 0.2, (b, 3))
    kwargs = {"eps": 1e-4, "stiffness": stiffness, "twist_pred": pred}
    ref, fast = solve_twists(problem, **kwargs), solve_twists_fast(problem, **kwargs)
    assert np.array_equal(fast.twist, ref.twist) and fast.iterations == ref.iterations


@pytest.mark.parametrize("samples", [1, 9])
def test_contact_solve_is_the_reference_bit_for_bit(samples: int) -> None:
    """`solve_contact_twists` (fast solver, pushing contacts only) against `solve_twists` with
    the `BrickTerm`, for tip contacts and 9 probe samples per leg (leg reach 40 mm)."""
    rng = np.random.default_rng(samples)
    b, c = 12, 12 * samples
    problem = world_like_problems(rng, b)
    angle = rng.uniform(0, 2 * np.pi, (b, c))
    touching = rng.random((b, c)) < 0.1
    touching[:, 0] = True
    normals = np.where(touching[..., None], np.stack((np.cos(angle), np.sin(angle)), -1), 0.0)
    limit = np.where(touching, rng.uniform(0.2, 2.0, (b, c)), 0.0)
    points = rng.uniform(-0.4, 0.4, (b, c, 2))
    vel = rng.normal(0.0, 0.3, (b, c, 2))
    start = solve_twists(problem).twist
    got = solve_contact_twists(problem, normals, limit, start=start, points=points, shape_vel=vel)
    term = BrickTerm(problem, normals, limit, points, vel)
    ref = solve_twists(problem, start=start, extra=term, eps_levels=CONTACT_EPS_LEVELS)
    assert np.array_equal(got.twist, ref.twist) and got.iterations == ref.iterations


def nearest_reference(board: ObstacleField, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`ObstacleField.nearest` before the speed-up: each of the 9 cells around every point."""
    flat = np.asarray(points, dtype=float).reshape(-1, 2)
    local = (flat - np.asarray(board.origin)) / board.cell_m
    base = np.floor(local).astype(np.int64)
    best = np.full(flat.shape[0], np.inf)
    normal = np.zeros_like(flat)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            i, j = base[:, 0] + di, base[:, 1] + dj
            ok = (i >= 0) & (i < board.rows) & (j >= 0) & (j < board.cols)
            has = np.zeros(flat.shape[0], dtype=bool)
            has[ok] = board.occupied[i[ok], j[ok]]
            d = local - np.column_stack((i + 0.5, j + 0.5))
            q = np.abs(d) - 0.5
            dist = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
            dist = dist * board.cell_m
            side = np.where(d >= 0, 1.0, -1.0)
            nrm = np.maximum(q, 0.0) * side
            length = np.linalg.norm(nrm, axis=1)
            face = np.argmax(q, axis=1)
            inner = np.zeros_like(d)
            rows = np.arange(d.shape[0])
            inner[rows, face] = side[rows, face]
            safe = np.where(length > 0, length, 1.0)[:, None]
            unit = np.where((length > 0)[:, None], nrm / safe, inner)
            better = has & (dist < best)
            best[better] = dist[better]
            normal[better] = unit[better]
    return best, normal


@pytest.mark.parametrize("bricks", [120, 3000])
def test_nearest_brick_is_the_reference_bit_for_bit(bricks: int) -> None:
    board = ObstacleField.generate(seed=7, bricks=bricks).placed((-0.55, -0.45))
    rng = np.random.default_rng(bricks)
    cells = np.floor(rng.uniform(-3, 103, (4000, 2)))
    on_edges = rng.choice([0.0, 0.5, 1e-12, -1e-12, 1 - 1e-13], (4000, 2))
    points = np.concatenate(
        (
            rng.uniform(-0.7, 1.1, (4000, 2)),  # anywhere on and around the board
            (cells + on_edges) * board.cell_m + np.array(board.origin),  # on cell edges
            rng.uniform(-1e3, 1e3, (50, 2)),  # far away
        )
    )
    dist, normal = board.nearest(points.reshape(-1, 5, 2))
    ref_dist, ref_normal = nearest_reference(board, points)
    assert np.array_equal(dist.reshape(-1), ref_dist)
    assert np.array_equal(normal.reshape(-1, 2), ref_normal)
    assert np.array_equal(np.signbit(normal.reshape(-1, 2)), np.signbit(ref_normal))
    assert np.isfinite(ref_dist).sum() > 100  # many points are near bricks
