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
from robot_ctl.model import se2
from robot_ctl.model.friction import (
    TwistProblem,
    friction_wrench,
    slip_velocities,
    solve_twists,
    speed_scale,
)
from sim_backend.obstacles import FootContacts, LegProbe, ObstacleField, solve_contact_twists
from sim_backend.world import OfflineTrial, WorldConfig, leg_ends, simulate_trial

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import lego_field  # noqa: E402  (tools/lego_field.py: the study's trial and encounter counting)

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


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--seed", "-1"], "--seed -1 must be 0 or more"),
        (["--bricks", "7000"], "does not fit the 100 × 60 cells: give 1..6000"),
        # audit21_sim U1: a board without bricks is the flat floor, which --field then refused.
        (["--bricks", "0"], "--bricks 0 is a board without bricks, the flat floor"),
        (["--mu", "5", "--json"], "--mu, --json apply only to the study (--study)"),
        (["--leg-reach-mm", "10"], "--leg-reach-mm applies only to the study (--study)"),
        (["--betas", "0,45"], "--betas applies only to the study (--study)"),
        (["--climb-ratios", "2"], "--climb-ratios applies only to the study (--study)"),
        (["--study", "--seed", "3"], "--seed applies only to a board (without --study)"),
        # audit19_tools 2: --cycles 0 wrote a study of NaN (exit 0); the rest were tracebacks.
        (["--study", "--cycles", "0"], "--cycles 0 must lie within 1..100"),
        (["--study", "--trials", "0"], "--trials 0 must be at least 1"),
        (["--study", "--mu", "nan"], "--mu nan must lie within"),
        (["--study", "--step-cm", "0"], "--step-cm 0 must lie within"),
        (["--study", "--betas", "nan"], "--betas 'nan': every value must be a finite number"),
        (["--study", "--study-bricks", "99999"], "each count must fit the board's 6000 cells"),
        # audit21_sim C3: the example was the β one (0,45,90).
        (
            ["--study", "--study-bricks", "1.5"],
            "--study-bricks '1.5': give comma-separated whole numbers, e.g. --study-bricks 120,360",
        ),
        (["--study", "--climb-ratios", "a"], "e.g. --climb-ratios 0.5,1,2"),
        (["--study", "--study-rows", "0"], "--study-rows 0 must lie within"),
    ],
)
def test_lego_field_tool_refuses_bad_flags_and_unwritable_outputs(
    tmp_path: Path, flags: list[str], needle: str
) -> None:
    tool = [sys.executable, str(ROOT / "tools" / "lego_field.py")]
    proc = subprocess.run([*tool, *flags, "--out", str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    proc = subprocess.run([*tool, "--out", str(a_file)], capture_output=True, text=True)
    assert proc.returncode == 2 and "cannot write" in proc.stderr and "fix:" in proc.stderr
    assert "Traceback" not in proc.stderr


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
    free = solve_contact_twists(problem, np.zeros((12, 10, 2)), np.zeros((12, 10)))
    assert np.allclose(free.twist, solve_twists(problem).twist, atol=1e-9)
    assert not free.reaction.any()


def brick_wrench(problem: TwistProblem, reaction: np.ndarray) -> np.ndarray:
    """Net force and torque (B, 3) of the bricks' reactions (B, F, 2) on the body."""
    p = problem.points
    torque = (p[..., 0] * reaction[..., 1] - p[..., 1] * reaction[..., 0]).sum(1)
    return np.column_stack((reaction.sum(1), torque))


@pytest.mark.parametrize("limit", [0.3, 100.0])
def test_a_brick_resists_a_foot_up_to_its_limit_and_the_forces_balance(limit: float) -> None:
    problem = random_problem(2)
    normals = np.zeros((12, 10, 2))
    normals[:, 0] = (-1.0, 0.0)  # a brick ahead (+x) of foot 0
    limits = np.zeros((12, 10))
    limits[:, 0] = limit
    solution = solve_contact_twists(problem, normals, limits)
    r = solution.reaction
    assert (r[:, 0, 0] <= 0).all() and not r[:, 0, 1].any() and not r[:, 1:].any()
    assert (-r[:, 0, 0] <= limit * (1 + 1e-9)).all(), "never more than F_b"
    v = slip_velocities(problem, solution.twist)[:, 0, 0]
    scale = np.abs(problem.shape_vel).max()
    pushed = slip_velocities(problem, solve_twists(problem).twist)[:, 0, 0] > 0
    assert pushed.sum() >= 3
    into = v > 1e-4 * scale
    # A foot slips into its brick only while the brick gives all it can (it climbs).
    assert np.allclose(-r[into, 0, 0], limit, rtol=1e-3)
    if limit > 10:
        assert not into.any(), f"strong brick: foot 0 moves into it at {v.max():.3g}"
    else:
        assert into.any(), "a weak brick is climbed where the foot is pushed hard"
    # Friction plus the brick's reaction: no net force or torque on the body.
    eps = 1e-7 * speed_scale(problem)
    friction = np.concatenate(
        [
            friction_wrench(
                TwistProblem(
                    problem.points[i : i + 1],
                    problem.shape_vel[i : i + 1],
                    problem.weights[i : i + 1],
                ),
                solution.twist[i : i + 1],
                eps=eps[i],
            )
            for i in range(12)
        ]
    )
    total = problem.weights.sum(axis=1).max()
    assert np.abs(friction + brick_wrench(problem, r)).max() < 1e-3 * total


def test_a_foot_pushed_over_a_brick_edge_stands_on_it_until_clear() -> None:
    contacts = FootContacts(1, radius_m=0.005)
    # Distances to the brick over 7 steps: approach, press, over the edge, on top, off, clear.
    dist = np.array([[0.008], [0.004], [0.001], [-0.002], [0.003], [0.006], [0.004]])
    stance = np.ones((7, 1), dtype=bool)
    contact, on_top = contacts.masks(dist, stance)
    assert contact[:, 0].tolist() == [False, True, True, False, False, False, True]
    assert on_top[:, 0].tolist() == [False, False, False, True, True, False, False]
    lifted = stance.copy()
    lifted[4] = False  # lifting while on top ends it: the next touchdown near the brick presses
    contact, on_top = contacts.masks(dist, lifted)
    assert not on_top[4:, 0].any() and contact[6, 0]
    assert not contacts.on_top.any(), "masks() leaves the tracker's state alone"


def stance_feet_stay_out_of_bricks(trial, probe: LegProbe | None = None) -> tuple[int, float]:
    """Stance phases that began outside a brick, and the deepest any of them went into one:
    the legs' parts the world probes (the tips, and the shafts with `leg_reach_m`), or `probe`'s."""
    world = trial.world
    history = world.history()
    stance = world.stance(history.joints).reshape(len(history.t), -1)
    if probe is None:
        dist = world.leg_brick_distances(history.joints, history.pose)
    else:
        hips, feet = leg_ends(world.shape(history.joints))
        poses = history.pose
        dist, _ = probe.distances(
            world.config.field, se2.to_world(hips, poses), se2.to_world(feet, poses)
        )
        dist = dist.min(axis=-1)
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


def test_strong_bricks_hold_feet_out_and_weak_ones_are_climbed() -> None:
    board = ObstacleField.generate(seed=11, bricks=900).placed((-0.55, -0.45))
    gait = GaitParams("leg25", 0.0, math.radians(25))
    flat = simulate_trial(ROBOT, gait, 1.0, 1, config=WorldConfig(step_s=0.002))
    strong = simulate_trial(
        ROBOT, gait, 1.0, 1, config=WorldConfig(step_s=0.002, field=board.with_climb_ratio(20))
    )
    assert strong.world.contact_steps > 50
    assert strong.world.history().brick_impulse_x.any()
    assert strong.motion.end_pose != pytest.approx(flat.motion.end_pose, abs=1e-3)
    checked, deepest = stance_feet_stay_out_of_bricks(strong)
    assert checked >= 8 and deepest > -1e-4, f"{checked} stances, deepest {deepest * 1000:.2f} mm"
    weak = simulate_trial(
        ROBOT, gait, 1.0, 1, config=WorldConfig(step_s=0.002, field=board.with_climb_ratio(0.1))
    )
    _, deepest_weak = stance_feet_stay_out_of_bricks(weak)
    assert deepest_weak < -1e-3, "weak bricks let pushed feet ride over their edges"
    # Impulse per contact step: bounded by κ N dt, so weak bricks give far less.
    per_step = [
        np.abs(t.world.history().brick_impulse_x).sum() / t.world.contact_steps
        for t in (strong, weak)
    ]
    assert per_step[1] < 0.5 * per_step[0], per_step


def test_leg_probe_finds_a_brick_beside_the_shaft_that_the_tip_misses() -> None:
    # One brick, cell (0, 0) spans x, y in [0, 15) mm; a leg along +y whose shaft passes 3 mm
    # in front of the brick's +x face, its tip 30 mm beyond the brick.
    board = ObstacleField(np.array([[0, 0]]), rows=4, cols=8)
    hips = np.array([[0.018, -0.075]])
    feet = np.array([[0.018, 0.045]])
    tip_only = LegProbe.along(0.12, 0.0, 0.005)
    dist, _ = tip_only.distances(board, hips, feet)
    assert dist.shape == (1, 1) and dist[0, 0] == math.inf, "no brick within a cell of the tip"
    probe = LegProbe.along(0.12, 0.04, 0.005)
    assert probe.fractions.size == 9 and probe.fractions[-1] == pytest.approx(1 - 0.04 / 0.12)
    dist, normal = probe.distances(board, hips, feet)
    samples = probe.samples(hips, feet)[0]
    beside = (samples[:, 1] >= 0) & (samples[:, 1] <= 0.015)
    assert beside.sum() >= 3 and dist[0, beside] == pytest.approx(0.003)
    assert normal[0, beside] == pytest.approx(np.array([[1.0, 0.0]] * int(beside.sum()))), (
        "pushed across the shaft, out of the +x face"
    )
    touching, share = LegProbe.contacts(dist, np.array([True]), 0.005)
    assert touching[0].sum() >= 3 and share[0].sum() == pytest.approx(1.0), "one κN per leg"
    touching, _ = LegProbe.contacts(dist, np.array([False]), 0.005)
    assert not touching.any(), "a leg that does not press has no contacts"
    with pytest.raises(ValueError, match="leg reach"):
        LegProbe.along(0.12, 0.2, 0.005)


@pytest.mark.parametrize("model", ["quasistatic", "dynamic"])
def test_strong_bricks_hold_leg_shafts_out_too(model: str) -> None:
    """With `leg_reach_m` the outer 4 cm of each leg meet bricks: strong bricks then keep the
    shafts out of them as they keep the tips out (the contact points and their velocities enter
    the balance correctly), where probing the tips alone lets the shafts pass through them.

    On this board no leg jams. Where one does (a shaft wedged between two bricks, or two legs
    pressing on bricks from opposite sides: reactions at their bounds that cancel), the servos'
    prescribed sweep pushes it through, as no model here stalls a servo."""
    board = ObstacleField.generate(seed=11, bricks=400).placed((-0.55, -0.45))
    gait = GaitParams("leg25", 0.0, math.radians(25))
    options = {"mu": 0.6, "model": model, "step_s": 0.002, "field": board.with_climb_ratio(20)}
    tips = simulate_trial(ROBOT, gait, 1.0, 1, config=WorldConfig(**options))
    shafts = simulate_trial(ROBOT, gait, 1.0, 1, config=WorldConfig(leg_reach_m=0.04, **options))
    _, tips_deepest = stance_feet_stay_out_of_bricks(tips, LegProbe.along(0.12, 0.04, 0.005))
    assert tips_deepest < -3e-3, "probing only the tips lets the shafts sweep through bricks"
    checked, deepest = stance_feet_stay_out_of_bricks(shafts)
    assert checked >= 8 and deepest > -2e-4, f"{checked} stances, deepest {deepest * 1000:.2f} mm"
    assert np.abs(shafts.world.history().brick_impulse_x).sum() > 0.1, "the shafts were pushed"


# One iso-step line, n = 6: both gaits make 16.0 cm/cycle on the world's flat floor (calibrated
# with tools/lego_field.py `world_iso_step_gait`; checked below).
BODY_DOMINATED = GaitParams("beta0", math.radians(16.304014), 0.0)
LEG_DOMINATED = GaitParams("beta90", 0.0, math.radians(18.992063))


def lego_losses(
    gait: GaitParams, seeds: range, climb_ratio: float, cycles: int = 2, leg_reach_m: float = 0.0
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Flat step (m/cycle), and per board (ρ = 0.06, one new board and lateral start per seed):
    the loss of step length, the fore-aft brick impulse (N s/cycle) and the contact spells per
    cycle by stance quarter (K, 4)."""
    options = {"cycles": cycles, "step_s": 0.002, "leg_reach_m": leg_reach_m}
    flat = lego_field.run_lego_trial(ROBOT, gait, 0, 0, **options).step_m
    trials = [
        lego_field.run_lego_trial(
            ROBOT, gait, 360, 360000 + seed, climb_ratio=climb_ratio, **options
        )
        for seed in seeds
    ]
    losses = 1 - np.array([t.step_m for t in trials]) / flat
    impulse = np.array([t.met.total_impulse_ns for t in trials])
    spells = np.array([t.met.spells for t in trials])
    return flat, losses, impulse, spells


def compare_gaits(
    seeds: range, climb_ratio: float, cycles: int, leg_reach_m: float = 0.0
) -> tuple[dict, str]:
    """Both gaits through the same boards; (figures by gait, a report line)."""
    out = {}
    for gait in (BODY_DOMINATED, LEG_DOMINATED):
        flat, losses, impulse, spells = lego_losses(gait, seeds, climb_ratio, cycles, leg_reach_m)
        drag = lego_field.gait_drag(ROBOT, gait, 0.5)
        out[gait.name] = {
            "flat": flat,
            "loss": float(losses.mean()),
            "sem": float(losses.std(ddof=1) / math.sqrt(losses.size)),
            "impulse": float(impulse.mean()),
            "fore_aft_loss": -float(impulse.mean()) / drag / flat,  # 1 Hz: F̄ = impulse/cycle
            "spells": spells.mean(axis=0),
        }
    report = f"κ {climb_ratio:g}, ρ 0.06, reach {leg_reach_m} m, {len(seeds)} boards: " + "; ".join(
        f"{name}: flat {r['flat'] * 100:.2f} cm, loss {r['loss']:+.1%} ± {r['sem']:.1%}, "
        f"fore-aft impulse {r['impulse'] * 1000:+.1f} mN s/cycle (→ {r['fore_aft_loss']:+.2%}), "
        f"spells Q1–Q4 {np.round(r['spells'], 1)}"
        for name, r in out.items()
    )
    return out, report


def test_lego_field_body_dominated_gait_loses_more_than_leg_dominated_unlike_the_paper() -> None:
    """Equal flat-floor step (16 cm/cycle, n = 6): β = 0 (Θ_body 16°) and β = 90° (Θ_leg 20°)
    through the same three boards at ρ = 0.06, bricks of climb ratio κ = 1 (a bounded reaction,
    as Eq. 6 assumes).

    The paper (Eq. 6, Fig. 5): the loss grows with sin β. This world gives the REVERSE: the
    body-dominated gait loses more. What the model does (tools/paper_checks.md §8): leg-dominated
    feet do meet bricks mostly just after touchdown (stance quarter Q1, the paper's preceding
    slip), but the fore-aft brick impulse is small in both gaits and explains under 0.5 % of
    either loss through the gait's drag γ; the body-dominated loss comes from the lateral
    reactions (and their torque), which Eq. 6 takes to be harmless.
    """
    figures, report = compare_gaits(range(3), 1.0, 2)
    body, leg = figures["beta0"], figures["beta90"]
    assert body["flat"] == pytest.approx(leg["flat"], rel=0.03), report
    assert body["loss"] > 0.01 and body["loss"] > leg["loss"] + 0.005, report
    assert abs(body["fore_aft_loss"]) < 0.005 and abs(leg["fore_aft_loss"]) < 0.005, report
    assert leg["spells"][0] > leg["spells"][2], report


@pytest.mark.slow
@pytest.mark.parametrize("climb_ratio", [0.5, 1.0, 2.0])
def test_lego_field_ordering_holds_for_each_climb_ratio(climb_ratio: float) -> None:
    """The fast test's comparison over six boards and three cycles, for κ = 0.5, 1, 2: the
    body-dominated gait loses at least as much as the leg-dominated one (the paper's ordering is
    not reproduced at any κ), and the loss grows with κ for the body-dominated gait."""
    figures, report = compare_gaits(range(6), climb_ratio, 3)
    body, leg = figures["beta0"], figures["beta90"]
    assert body["loss"] > 0.005, report
    assert body["loss"] >= leg["loss"], report


@pytest.mark.slow
def test_lego_field_with_leg_shafts_the_leg_dominated_gait_is_pushed_back_harder_yet_no_ordering():
    """The same comparison with each leg's outer 4 cm striking bricks (tools/paper_checks.md §8):
    the bricks now push the leg-dominated gait back harder than the body-dominated one, as the
    paper argues, and it loses several per cent; the body-dominated gait still loses about as
    much or more, so the paper's ordering is still not reproduced."""
    figures, report = compare_gaits(range(6), 1.0, 3, leg_reach_m=0.04)
    body, leg = figures["beta0"], figures["beta90"]
    assert leg["impulse"] < body["impulse"] < 0, report
    assert leg["loss"] > 0.03, report
    assert body["loss"] > leg["loss"] - 0.01, report


@pytest.fixture(scope="module")
def leg_dominated_through_bricks() -> OfflineTrial:
    """β = 90° for three cycles at 1 Hz through a 360-brick board, started (as the study starts
    its trials) in the gait's first pose, so half the feet are in a stance that began before
    the trial."""
    board = ObstacleField.generate(seed=360000, bricks=360).placed((-0.55, -0.45))
    return simulate_trial(
        ROBOT, LEG_DOMINATED, 1.0, 3, config=WorldConfig(field=board, step_s=0.002)
    )


def test_encounters_account_for_every_impulse_the_world_applied(
    leg_dominated_through_bricks: OfflineTrial,
) -> None:
    """audit21_sim S1: `encounters` replayed the contacts with other geometry and dropped the
    stances cut by the history's start: -137 of the world's -191 mN s/cycle. Its quarters now
    share out exactly what the world applied over the whole cycles."""
    trial = leg_dominated_through_bricks
    history = trial.world.history()
    t0 = trial.t_gait_start
    window = (history.t > t0) & (history.t <= t0 + 3.0)
    world_total = float(history.brick_impulse_x[window].sum()) / 3
    assert abs(world_total) > 0.05, "the bricks must push for this to test anything"
    met = lego_field.encounters(trial, LEG_DOMINATED, 1.0, 3)
    assert met.total_impulse_ns == pytest.approx(world_total, rel=1e-9, abs=1e-12)


def test_a_contact_in_a_stance_that_began_before_the_trial_is_a_spell(
    leg_dominated_through_bricks: OfflineTrial,
) -> None:
    """Every run of intervals in which the bricks push a leg is one spell, also one in the
    first stance of a foot that stood at the start (its touchdown is not in the history, so
    the replay gave it no stance quarter and counted it nowhere)."""
    trial = leg_dominated_through_bricks
    world = trial.world
    history = world.history()
    pushed = (history.brick_impulse[1:] != 0).any(axis=2)
    starts = pushed & ~np.vstack((np.zeros((1, pushed.shape[1]), dtype=bool), pushed[:-1]))
    window = history.t[1:] <= trial.t_gait_start + 3.0
    stance = world.stance(0.5 * (history.joints[1:] + history.joints[:-1]))
    stance = stance.reshape(pushed.shape)
    # Spells before each leg's first lift-off, of legs standing from the start.
    first_lift = np.argmax(~stance, axis=0)
    early = starts & (np.arange(pushed.shape[0])[:, None] < first_lift) & stance[0]
    assert early.sum() >= 1, "a foot standing at the start must meet a brick for this test"
    met = lego_field.encounters(trial, LEG_DOMINATED, 1.0, 3)
    assert sum(met.spells) * 3 == pytest.approx(float((starts & window[:, None]).sum()))


def test_stance_quarters_follow_the_gait_phase_as_the_world_stands() -> None:
    """A leg's stance quarter comes from the gait's phase, delayed by as much as the world's
    feet trail their commands (the lift servo's slew, ~60 ms at 1 Hz): the delayed stance is
    where the world has the foot down, and each quarter holds a quarter of it."""
    trial = simulate_trial(ROBOT, LEG_DOMINATED, 1.0, 2, config=WorldConfig(step_s=0.002))
    world, history = trial.world, trial.world.history()
    delay = lego_field.stance_delay(world, history, LEG_DOMINATED, 1.0, trial.t_gait_start)
    assert 0.05 < delay < 0.25, delay
    mid_t = 0.5 * (history.t[1:] + history.t[:-1])
    down = world.stance(0.5 * (history.joints[1:] + history.joints[:-1]))
    down = down.reshape(mid_t.size, -1)
    phase = 2 * math.pi * (mid_t - trial.t_gait_start)
    position = np.mod(lego_field.stance_position(LEG_DOMINATED, 6, phase) - delay, 2.0)
    # Apart from a few ms at each contact change (the world's stance is 6 ms longer).
    assert ((position < 1.0) == down).mean() > 0.97
    quarters = lego_field.stance_quarters(LEG_DOMINATED, 6, phase, delay)[down]
    share = np.bincount(quarters.astype(int), minlength=4) / quarters.size
    assert share == pytest.approx([0.25] * 4, abs=0.02), share
    # Without the delay, Q1 would start ~60 ms before the feet are down.
    plain = lego_field.stance_quarters(LEG_DOMINATED, 6, phase)[down]
    assert (plain != quarters).mean() > 0.05
