"""The Lego obstacle board (paper, Methods) and blocked feet in the simulated world."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.errors import ConfigError
from robot_ctl.gait import GaitParams
from robot_ctl.model.friction import (
    TwistProblem,
    friction_wrench,
    slip_velocities,
    solve_twists,
    speed_scale,
)
from sim_backend.obstacles import ObstacleField, solve_contact_twists
from sim_backend.world import WorldConfig, model_step_length, simulate_trial

ROOT = Path(__file__).resolve().parents[1]
ROBOT = load_robot(default_robot_path(6))


def test_board_is_the_paper_procedure_seeded() -> None:
    board = ObstacleField.generate(seed=42)
    assert (board.rows, board.cols, board.cell_m) == (100, 60, 0.015)
    assert board.bricks.shape == (120, 2) and board.occupied.sum() == 120
    assert board.size_m == pytest.approx((1.5, 0.9))
    assert board.density == pytest.approx(0.02)
    # The 120 highest of a 100 × 60 uniform matrix, drawn independently here.
    values = np.random.default_rng(42).random((100, 60))
    threshold = np.sort(values, axis=None)[-120]
    assert np.array_equal(board.occupied, values >= threshold)
    assert np.array_equal(ObstacleField.generate(seed=42).bricks, board.bricks)
    assert not np.array_equal(ObstacleField.generate(seed=43).bricks, board.bricks)


def test_board_csv_round_trips_and_bad_files_name_the_line(tmp_path: Path) -> None:
    board = ObstacleField.generate(seed=5, bricks=30)
    path = tmp_path / "field.csv"
    board.save_csv(path)
    lines = path.read_text().splitlines()
    assert lines[0] == "row,col,x_m,y_m" and len(lines) == 31
    back = ObstacleField.load_csv(path, origin=(1.0, -0.5))
    assert np.array_equal(back.bricks, board.bricks) and back.origin == (1.0, -0.5)
    bad = tmp_path / "bad.csv"
    bad.write_text("row,col,x_m,y_m\n1,2,0.0225,0.0375\n3,x,0.1,0.1\n")
    with pytest.raises(ConfigError, match="line 3"):
        ObstacleField.load_csv(bad)
    bad.write_text("row,col,x_m,y_m\n1,2,0.5,0.0375\n")
    with pytest.raises(ConfigError, match="does not match cell"):
        ObstacleField.load_csv(bad)
    bad.write_text("a,b\n")
    with pytest.raises(ConfigError, match="first line"):
        ObstacleField.load_csv(bad)
    bad.write_text("row,col,x_m,y_m\n100,0,1.5075,0.0075\n")
    with pytest.raises(ConfigError, match="off the 100 × 60 board"):
        ObstacleField.load_csv(bad)


def test_lego_field_tool_writes_csv_and_png(tmp_path: Path) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tools" / "lego_field.py"),
            "--seed",
            "3",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    csv_path, png_path = (Path(line) for line in proc.stdout.split())
    assert csv_path.name == "lego_field_seed3.csv" and png_path.suffix == ".png"
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    loaded = ObstacleField.load_csv(csv_path)
    assert np.array_equal(loaded.bricks, ObstacleField.generate(seed=3).bricks)


def test_nearest_brick_distance_and_outward_normal() -> None:
    board = ObstacleField(np.array([[2, 3]]), rows=10, cols=10, cell_m=0.1, origin=(1.0, 0.0))
    # The brick spans x 1.2..1.3, y 0.3..0.4.
    points = np.array([[1.25, 0.41], [1.19, 0.35], [1.33, 0.44], [1.21, 0.35], [1.9, 0.9]])
    dist, normal = board.nearest(points)
    assert dist[:4] == pytest.approx([0.01, 0.01, 0.05, -0.01])
    assert normal[0] == pytest.approx([0, 1]) and normal[1] == pytest.approx([-1, 0])
    assert normal[2] == pytest.approx([0.6, 0.8]) and normal[3] == pytest.approx([-1, 0])
    assert math.isinf(dist[4]) and not normal[4].any()


def random_problem(seed: int, b: int = 12, f: int = 10) -> TwistProblem:
    rng = np.random.default_rng(seed)
    weights = np.where(rng.random((b, f)) < 0.6, 1.0, 0.0)
    weights[:, 0] = 1.0
    return TwistProblem(rng.normal(0, 0.2, (b, f, 2)), rng.normal(0, 1, (b, f, 2)), weights)


def test_contact_solver_without_contacts_is_the_model_solver() -> None:
    problem = random_problem(1)
    free = solve_contact_twists(problem, np.zeros((12, 10, 2)), np.zeros((12, 10), dtype=bool))
    assert np.allclose(free.twist, solve_twists(problem).twist, atol=1e-9)
    assert not free.reaction.any()


def test_a_blocked_foot_does_not_move_into_its_brick_and_the_reaction_balances() -> None:
    problem = random_problem(2)
    normals = np.zeros((12, 10, 2))
    normals[:, 0] = (-1.0, 0.0)  # a brick ahead (+x) of foot 0: it may not slip forward
    contact = np.zeros((12, 10), dtype=bool)
    contact[:, 0] = True
    solution = solve_contact_twists(problem, normals, contact)
    v = slip_velocities(problem, solution.twist)
    scale = np.abs(problem.shape_vel).max()
    assert (v[:, 0, 0] <= 1e-3 * scale).all(), "the blocked foot stays out of the brick"
    r = solution.reaction
    assert (r[:, 0, 0] <= 0).all() and not r[:, 1:].any(), "the brick only pushes back"
    free = solve_twists(problem).twist
    pushed = slip_velocities(problem, free)[:, 0, 0] > 0
    assert pushed.any() and (r[pushed, 0, 0] < 0).any()
    # Friction plus the brick's reaction: no net force or torque on the body.
    p = problem.points
    brick = np.stack(
        (
            r[..., 0].sum(1),
            r[..., 1].sum(1),
            (p[..., 0] * r[..., 1] - p[..., 1] * r[..., 0]).sum(1),
        ),
        axis=1,
    )
    eps = 1e-7 * speed_scale(problem)
    w = problem.weights
    wrench = np.concatenate(
        [
            friction_wrench(
                TwistProblem(
                    p[i : i + 1], problem.shape_vel[i : i + 1], problem.weights[i : i + 1]
                ),
                solution.twist[i : i + 1],
                eps=eps[i],
            )
            for i in range(12)
        ]
    )
    total = w.sum(axis=1, keepdims=True)
    assert np.abs(wrench + brick).max() < 1e-3 * total.max()


def stance_feet_stay_out_of_bricks(trial) -> tuple[int, float]:
    """Stance phases that began outside a brick, and the deepest any of them went into one."""
    world = trial.world
    field = world.config.field
    history = world.history()
    stance = world.stance(history.joints).reshape(len(history.t), -1)
    feet = np.array([world.bodies_at(t)[2].reshape(-1, 2) for t in history.t])
    dist, _ = field.nearest(feet)
    checked, deepest = 0, 0.0
    for j in range(stance.shape[1]):
        start = None
        for k in range(len(history.t)):
            if stance[k, j] and start is None:
                start = k
            if not stance[k, j]:
                start = None
            if start is not None and dist[start, j] > 0:
                checked += k == start
                deepest = min(deepest, float(dist[k, j]))
    return checked, deepest


def test_feet_that_meet_a_brick_are_blocked_and_the_motion_changes() -> None:
    board = ObstacleField.generate(seed=11, bricks=900).placed((-0.55, -0.45))
    gait = GaitParams("leg25", 0.0, math.radians(25))
    flat = simulate_trial(ROBOT, gait, 1.0, 1, config=WorldConfig(step_s=0.002))
    rough = simulate_trial(ROBOT, gait, 1.0, 1, config=WorldConfig(step_s=0.002, field=board))
    assert rough.world.contact_steps > 50
    assert rough.world.history().brick_impulse_x.any()
    assert rough.motion.end_pose != pytest.approx(flat.motion.end_pose, abs=1e-3)
    checked, deepest = stance_feet_stay_out_of_bricks(rough)
    assert checked >= 8 and deepest > -1e-4, f"{checked} stances, deepest {deepest * 1000:.2f} mm"


def iso_gait(beta: float, step_m: float) -> GaitParams:
    """Θ_body = s cos β, Θ_leg = s sin β with model step `step_m` (bisection on s)."""
    lo, hi = 0.0, math.radians(80)
    for _ in range(30):
        s = 0.5 * (lo + hi)
        g = GaitParams(f"beta{math.degrees(beta):.0f}", s * math.cos(beta), s * math.sin(beta))
        lo, hi = (s, hi) if model_step_length(ROBOT, g, 0.5) < step_m else (lo, s)
    return g


def lego_losses(gait: GaitParams, bricks: int, seeds: range) -> np.ndarray:
    """Loss of step length (fraction of the same world's flat-floor step) on boards of `bricks`
    bricks per 100 × 60 cells (a 140-cell-long board), 2 cycles at 1 Hz, random lateral start."""
    flat = simulate_trial(ROBOT, gait, 1.0, 2, config=WorldConfig(step_s=0.002))
    steps = []
    for seed in seeds:
        board = ObstacleField.generate(seed=seed, bricks=round(bricks * 1.4), rows=140)
        y0 = np.random.default_rng(seed).uniform(-0.2, 0.2)
        field = board.placed((-0.55, -0.45 - y0))
        trial = simulate_trial(ROBOT, gait, 1.0, 2, config=WorldConfig(step_s=0.002, field=field))
        steps.append(trial.motion.mean_step_m)
    return 1 - np.array(steps) / flat.motion.mean_step_m


@pytest.mark.slow
def test_lego_field_body_and_leg_dominated_gaits_of_equal_step_length() -> None:
    """Equal flat-floor model step (28 cm/cycle, n = 6): β = 0 (Θ_body 29°) and β = 90° (Θ_leg
    36°), 8 boards each.

    The paper (Eq. 6, Fig. 5): the loss grows with sin β, nil for β = 0. Measured in this world
    (tools/lego_field.py --study gives the full table): the loss grows with the density, as Eq. 6
    with nρ says (the printed 1 − nρ would make it shrink), but the body-dominated gait loses at
    least as much as the leg-dominated one: the paper's ordering is NOT reproduced. Why: in the
    quasi-static model body-dominated feet slip ~35 mm forward per stance besides ~90 mm sideways
    (Eq. 6 takes Ψ ≈ β, no fore-aft slip at β = 0), as much forward as the leg-dominated feet
    (31 mm), and a brick ahead of a forward-slipping foot pushes the robot back; leg-dominated feet
    also slip ~32 mm back mid-stance, where a brick behind the foot is a foothold.
    """
    body = iso_gait(0.0, 0.28)
    leg = iso_gait(math.pi / 2, 0.28)
    body_sparse = lego_losses(body, 120, range(8))
    body_dense = lego_losses(body, 360, range(8))
    leg_dense = lego_losses(leg, 360, range(8))
    report = (
        f"β=0: ρ 0.02 loss {body_sparse.mean():.1%}, ρ 0.06 {body_dense.mean():.1%} "
        f"(per board {np.round(body_dense * 100, 1)} %); β=90° at ρ 0.06: {leg_dense.mean():.1%} "
        f"({np.round(leg_dense * 100, 1)} %)"
    )
    assert body_dense.mean() > body_sparse.mean() + 0.01 > 0.01, report
    assert body_dense.mean() >= leg_dense.mean() - 0.01, report
