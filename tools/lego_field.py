"""The paper's Lego obstacle board, and the loss of step length through it against Eq. 6.

Make a board (150 × 90 cm in 1.5 cm cells, 100 × 60 grid, bricks on the 120 highest of uniform
random values, seedable), as CSV (one brick per line: row,col,x_m,y_m) and PNG:

    python tools/lego_field.py --seed 1 --out DIR            # DIR/lego_field_seed1.csv, .png
    python tools/lego_field.py --seed 1 --bricks 360 --out DIR

Load it in the simulated world with `robotctl sim mocap --field DIR/lego_field_seed1.csv` or
`robotctl run --sim --field ...`.

Study the losses (`--study`): gaits of equal flat-floor model step length (an iso-line of the
performance space, n = 6) at β = atan(Θ_leg/Θ_body) = 0°, 45°, 90°, each run for 3 cycles at 1 Hz
through boards of several densities (one new board and a random lateral start per trial) in the
simulated world (servo models, 200 Hz set points), against the same world on a flat floor. Eq. 6
is fitted with one constant c = F/(γ0 v_ss): mean loss c·sin β·nρ (the chance that a leg meets an
obstacle is nρ, which we implement) and, for comparison, the printed c·sin β·(1 − nρ).

    python tools/lego_field.py --study --trials 8 --out DIR [--json]

With `--swing-stall` a raised foot that grazes a brick lower than `--brick-height-mm` (11.4) stalls
its leg pair's retraction servo (`sim_backend.obstacles.SwingStall`); the table then gives the
stall spells per cycle, the time the pairs were held and the largest retraction lag.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.config.robot import RobotConfig
from robot_ctl.gait import GaitGenerator, GaitParams
from robot_ctl.model.friction import MAX_MU, MIN_MU
from robot_ctl.model.geometry import GRAVITY_M_S2, RobotGeometry
from robot_ctl.model.performance import force_velocity
from sim_backend.obstacles import (
    DEFAULT_BRICK_HEIGHT_M,
    DEFAULT_CLIMB_RATIO,
    DEFAULT_FOOT_RADIUS_M,
    PAPER_BRICKS,
    PAPER_CELL_M,
    PAPER_COLS,
    PAPER_ROWS,
    ObstacleField,
)
from sim_backend.world import (
    DEFAULT_LEG_REACH_M,
    OfflineTrial,
    SimWorld,
    WorldConfig,
    WorldHistory,
    model_step_length,
    simulate_trial,
)

STUDY_MODULES = 6
STUDY_STEP_M = 0.16  # the paper's middle iso-height line, 16 cm/cycle
STUDY_BETAS_DEG = (0.0, 45.0, 90.0)
STUDY_BRICKS = (120, 240, 360)
STUDY_FREQ_HZ = 1.0
STUDY_CYCLES = 3
STUDY_CLIMB_RATIOS = (0.5, 1.0, 2.0)
STUDY_STEP_S = 0.002
# The robot's CoG starts 0.55 m from the board's near edge (its tail on the board), in the middle
# ± `LATERAL_SPREAD_M`, heading along the board.
START_FROM_EDGE_M = 0.55
LATERAL_SPREAD_M = 0.2


def save_png(field: ObstacleField, path: Path, title: str) -> None:
    """Draw the board seen from above: bricks as filled cells, x along the length."""
    from robot_ctl.figures import plt

    length, width = field.size_m
    fig, ax = plt.subplots(figsize=(10, 6.4))
    ax.imshow(
        field.occupied.T,
        origin="lower",
        extent=(0, length * 100, 0, width * 100),
        cmap="Reds",
        vmin=0,
        vmax=1.3,
        interpolation="nearest",
    )
    ax.set_xlabel("x along the board (cm)")
    ax.set_ylabel("y across (cm)")
    ax.set_title(title)
    ax.set_aspect("equal")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def make_board(args: argparse.Namespace) -> int:
    """Write the board's CSV and PNG; prints their paths."""
    field = ObstacleField.generate(seed=args.seed, bricks=args.bricks)
    out = Path(args.out)
    stem = f"lego_field_seed{args.seed}" + (
        "" if args.bricks == PAPER_BRICKS else f"_{args.bricks}"
    )
    csv_path, png_path = out / f"{stem}.csv", out / f"{stem}.png"
    try:
        out.mkdir(parents=True, exist_ok=True)
        field.save_csv(csv_path)
    except OSError as err:
        print(
            f"lego_field.py: error: cannot write {csv_path}: {err.strerror or err}\n"
            "  fix: pass --out a directory you can write to",
            file=sys.stderr,
        )
        return 2
    length, width = field.size_m
    save_png(
        field,
        png_path,
        f"Lego field: {field.bricks.shape[0]} bricks on {PAPER_ROWS} × {PAPER_COLS} cells of "
        f"{PAPER_CELL_M * 100:g} cm ({length * 100:.0f} × {width * 100:.0f} cm), "
        f"ρ = {field.density:.3f}, seed {args.seed}",
    )
    print(csv_path)
    print(png_path)
    return 0


# ---------------------------------------------------------------------------- study


def iso_step_gait(robot: RobotConfig, beta_rad: float, step_m: float, mu: float) -> GaitParams:
    """The gait Θ_body = s cos β, Θ_leg = s sin β whose model step length is `step_m` (m/cycle),
    found by bisection on s."""
    lo, hi = 0.0, math.radians(80.0)

    def gait(s: float) -> GaitParams:
        name = f"beta{math.degrees(beta_rad):.0f}"
        return GaitParams(name, s * math.cos(beta_rad), s * math.sin(beta_rad))

    if model_step_length(robot, gait(hi), mu) < step_m:
        raise ValueError(f"no gait at β = {math.degrees(beta_rad):.0f}° reaches {step_m} m/cycle")
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if model_step_length(robot, gait(mid), mu) < step_m:
            lo = mid
        else:
            hi = mid
    return gait(0.5 * (lo + hi))


def world_iso_step_gait(
    robot: RobotConfig, beta_rad: float, step_m: float, options: dict, tol: float = 0.005
) -> tuple[GaitParams, float]:
    """The gait at β whose step length *in the world on a flat floor* is `step_m` (within `tol`
    relative, or the closest of 10 bisections): both amplitudes scaled from the model's iso-step
    gait by a factor in [0.85, 1.25]. Returns the gait and its flat step (m/cycle). `options`:
    `run_lego_trial` keywords (mu, cycles, step_s, …)."""
    model = iso_step_gait(robot, beta_rad, step_m, options.get("mu", 0.5))
    lo, hi = 0.85, 1.25
    best: tuple[float, GaitParams, float] | None = None
    for _ in range(10):
        scale = 0.5 * (lo + hi) if best is not None else 1.0
        gait = GaitParams(model.name, scale * model.body_amp, scale * model.leg_amp)
        step = run_lego_trial(robot, gait, 0, 0, **options).step_m
        error = step / step_m - 1.0
        if best is None or abs(error) < abs(best[0]):
            best = (error, gait, step)
        if abs(error) <= tol:
            break
        lo, hi = (scale, hi) if error < 0 else (lo, scale)
    assert best is not None
    return best[1], best[2]


@dataclass(frozen=True)
class Encounters:
    """Where in the stance legs met bricks in one trial, per whole cycle of the gait, from the
    reactions the world applied (`WorldHistory.brick_impulse`).

    A contact spell is a run of consecutive intervals in which the bricks push on one leg (a
    non-zero reaction impulse); spells per cycle are counted in the quarter of that leg's stance
    in which they began (Q1 follows touchdown: the paper's "preceding slip"), the stance taken
    from the gait's phase (`stance_quarters`). impulse_ns (4,): the bricks' reaction impulse
    along world x (the direction of travel; negative pushes the robot back) per cycle, N s, by
    the quarter of the spell it belongs to: together, all the impulse the world applied over
    the whole cycles. climbs: contact spells per cycle that ended with the leg over the brick's
    edge (standing on it).
    """

    spells: tuple[float, float, float, float]
    impulse_ns: tuple[float, float, float, float]
    climbs: float

    @property
    def total_impulse_ns(self) -> float:
        """Fore-aft brick impulse per cycle (N s)."""
        return float(sum(self.impulse_ns))


NO_ENCOUNTERS = Encounters((0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), 0.0)


def stance_position(gait: GaitParams, n_modules: int, phase: np.ndarray) -> np.ndarray:
    """How far each leg is into its commanded stance at body phases `phase` (K,) rad: (K, 2n),
    legs left then right of each module (as `WorldHistory.brick_impulse`), 0 at touchdown, 1 at
    lift-off, 1 … 1/D through the swing that follows (D the duty factor)."""
    generator = GaitGenerator(gait, n_modules)
    left = -generator.lag - generator.module_offsets
    shift = np.column_stack((left, left + math.pi)).reshape(-1)
    u = np.mod(np.asarray(phase, dtype=float)[:, None] + shift, 2 * math.pi)
    return u / (2 * math.pi * gait.duty)


def stance_quarters(
    gait: GaitParams, n_modules: int, phase: np.ndarray, delay: float = 0.0
) -> np.ndarray:
    """The quarter (0..3) of each leg's stance at body phases `phase` (K,) rad, for feet that
    touch down and lift off `delay` stances after their commands: (K, 2n), legs as
    `stance_position`. A phase outside that stance counts as the last quarter of the stance
    before it in the first half of the swing, as the first of the next stance in the second."""
    position = stance_position(gait, n_modules, phase)
    f = np.mod(position - delay, 1.0 / gait.duty)
    swing = (f - 1.0) * gait.duty / (1.0 - gait.duty)  # 0 … 1 through the swing
    return np.where(f < 1.0, np.minimum(np.floor(4.0 * f), 3.0), np.where(swing < 0.5, 3.0, 0.0))


def stance_delay(
    world: SimWorld, history: WorldHistory, gait: GaitParams, freq_hz: float, t_gait_start: float
) -> float:
    """How far the world's stances trail the gait's commanded ones in a trial (in stances; the
    median over the touchdowns and lift-offs of its gait, 0 if it saw none): the lift servo
    slews through its ±threshold some 60 ms after each contact change is commanded at 1 Hz."""
    mid_t = 0.5 * (history.t[1:] + history.t[:-1])
    mid_q = 0.5 * (history.joints[1:] + history.joints[:-1])
    gait_part = mid_t >= t_gait_start
    mid_t, mid_q = mid_t[gait_part], mid_q[gait_part]
    actual = world.stance(mid_q).reshape(mid_t.size, -1)
    phase = 2 * math.pi * freq_hz * (mid_t - t_gait_start)
    commanded = stance_position(gait, world.n, phase) < 1.0
    stance_s = gait.duty / freq_hz
    delays = []
    for leg in range(actual.shape[1]):
        for down in (True, False):
            seen = mid_t[1:][(actual[1:, leg] == down) & (actual[:-1, leg] != down)]
            asked = mid_t[1:][(commanded[1:, leg] == down) & (commanded[:-1, leg] != down)]
            for t in seen:
                before = asked[asked <= t]
                if before.size and t - before[-1] < 0.5 * stance_s:
                    delays.append((t - before[-1]) / stance_s)
    return float(np.median(delays)) if delays else 0.0


def encounters(trial: OfflineTrial, gait: GaitParams, freq_hz: float, cycles: float) -> Encounters:
    """The bricks' contact spells and impulse over the whole cycles of a trial of `gait` at
    `freq_hz` (`Encounters`), read from what the world applied; none on a flat floor. A spell's
    stance quarter comes from the gait's phase, delayed as the world's stances trail it
    (`stance_delay`), so a stance that began before the trial counts too. Reads the world's
    full-rate history (trials shorter than `HISTORY_FULL_S`)."""
    world = trial.world
    whole = math.floor(cycles + 1e-9)
    if world.config.field is None or whole < 1:
        return NO_ENCOUNTERS
    history = world.history()
    impulse = history.brick_impulse[1:]  # interval k: from sample k to k + 1
    t_start, t_end = history.t[:-1], history.t[1:]
    end = trial.t_gait_start + whole / freq_hz
    keep = ((t_end > trial.t_gait_start) & (t_end <= end))[:, None]
    pushed = (impulse != 0.0).any(axis=2)
    none = np.zeros((1, pushed.shape[1]), dtype=bool)
    starts = pushed & ~np.vstack((none, pushed[:-1]))
    phase = 2 * math.pi * freq_hz * (0.5 * (t_start + t_end) - trial.t_gait_start)
    delay = stance_delay(world, history, gait, freq_hz, trial.t_gait_start)
    at = stance_quarters(gait, world.n, phase, delay)
    # Each pushed interval belongs to the spell that began at its leg's last spell start.
    index = np.arange(pushed.shape[0])[:, None]
    began = np.maximum.accumulate(np.where(starts, index, 0), axis=0)
    quarter = np.where(pushed, np.take_along_axis(at, began, axis=0), -1.0)
    x = impulse[..., 0]
    per_q = tuple(float(x[keep & (quarter == q)].sum()) / whole for q in range(4))
    spells = tuple(float((starts & keep & (quarter == q)).sum()) / whole for q in range(4))
    return Encounters(spells, per_q, _climbs(world, history, pushed, keep) / whole)  # type: ignore[arg-type]


def _climbs(world: SimWorld, history: WorldHistory, pushed: np.ndarray, keep: np.ndarray) -> int:
    """Contact spells (`pushed` (K, L) per interval) that ended, in the intervals `keep`, with
    the leg over its brick's edge: in stance and inside a brick in the next interval, as the
    world takes its contacts there (the interval's start pose, its midpoint shape)."""
    after = np.zeros_like(pushed)
    after[1:] = pushed[:-1] & ~pushed[1:]  # the first interval after a spell
    rows, legs = np.nonzero(after & keep)
    if rows.size == 0:
        return 0
    mid_q = 0.5 * (history.joints[rows] + history.joints[rows + 1])
    dist = world.leg_brick_distances(mid_q, history.pose[rows])
    stance = world.stance(mid_q).reshape(rows.size, -1)
    pick = np.arange(rows.size), legs
    return int((stance[pick] & (dist[pick] <= 0.0)).sum())


@dataclass(frozen=True)
class Stalls:
    """Retraction servos stalled by raised feet on bricks (`WorldConfig.swing_stall`), per whole
    cycle of the trial: stall spells, pair-seconds held (s), and the largest lag of a pair
    behind its unobstructed servo over the trial (rad)."""

    spells: float
    blocked_s: float
    max_lag_rad: float


NO_STALLS = Stalls(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LegoTrial:
    """One trial: gait, bricks, seed, lateral start (m), mean step length (m/cycle), samples with
    a brick contact, the brick's climb ratio κ, where the feet met bricks and the swing stalls."""

    gait: str
    beta_deg: float
    bricks: int
    seed: int
    start_y_m: float
    step_m: float
    contact_steps: int
    climb_ratio: float
    met: Encounters
    stalls: Stalls = NO_STALLS


def run_lego_trial(
    robot: RobotConfig,
    gait: GaitParams,
    bricks: int,
    seed: int,
    *,
    cycles: float = STUDY_CYCLES,
    freq_hz: float = STUDY_FREQ_HZ,
    mu: float = 0.5,
    step_s: float = 0.001,
    rows: int = PAPER_ROWS,
    foot_radius_m: float = DEFAULT_FOOT_RADIUS_M,
    climb_ratio: float = DEFAULT_CLIMB_RATIO,
    leg_reach_m: float = DEFAULT_LEG_REACH_M,
    swing_stall: bool = False,
    brick_height_m: float = DEFAULT_BRICK_HEIGHT_M,
) -> LegoTrial:
    """Run `gait` through a new board (seed) with `bricks` bricks per 100 × 60 cells (a board of
    `rows` rows gets proportionally more) of climb ratio κ; bricks = 0 is the flat floor.
    swing_stall: raised feet grazing bricks `brick_height_m` (m) high stall their pair's
    retraction (`WorldConfig.swing_stall`)."""
    rng = np.random.default_rng(seed)
    start_y = float(rng.uniform(-LATERAL_SPREAD_M, LATERAL_SPREAD_M))
    field = None
    if bricks:
        count = round(bricks * rows / PAPER_ROWS)
        board = ObstacleField.generate(seed=seed, bricks=count, rows=rows, climb_ratio=climb_ratio)
        width = board.size_m[1]
        field = board.placed((-START_FROM_EDGE_M, -0.5 * width - start_y))
    config = WorldConfig(
        mu=mu,
        field=field,
        step_s=step_s,
        foot_radius_m=foot_radius_m,
        leg_reach_m=leg_reach_m,
        swing_stall=swing_stall,
        brick_height_m=brick_height_m,
    )
    trial = simulate_trial(robot, gait, freq_hz, cycles, config=config)
    beta = math.degrees(math.atan2(gait.leg_amp, gait.body_amp))
    stall = trial.world.stall_state
    whole = max(math.floor(cycles + 1e-9), 1)
    stalls = (
        NO_STALLS
        if stall is None
        else Stalls(stall.spells / whole, stall.blocked_s / whole, stall.max_lag_rad)
    )
    return LegoTrial(
        gait.name,
        beta,
        bricks,
        seed,
        start_y,
        trial.motion.mean_step_m,
        trial.world.contact_steps,
        climb_ratio,
        encounters(trial, gait, freq_hz, cycles),
        stalls,
    )


def fit_eq6(
    losses: np.ndarray, betas_rad: np.ndarray, n_rho: np.ndarray, printed: bool
) -> tuple[float, np.ndarray]:
    """Least-squares c of loss = c·sin β·p, p = nρ (or 1 − nρ as printed); (c, predictions)."""
    p = (1.0 - n_rho) if printed else n_rho
    basis = np.sin(betas_rad) * p
    denom = float(basis @ basis)
    c = float(basis @ losses / denom) if denom > 0 else 0.0
    return c, c * basis


def gait_drag(robot: RobotConfig, gait: GaitParams, mu: float) -> float:
    """The gait's effective drag γ in the quasi-static model: the external fore-aft force per
    m/cycle of step length it costs (N per m/cycle), from the force–velocity slope (Eq. 5)."""
    geometry = RobotGeometry.from_config(robot)
    fv = force_velocity(gait, geometry, np.linspace(-0.05, 0.05, 5), mu=mu, phases_per_cycle=64)
    return mu * geometry.mass_kg * GRAVITY_M_S2 / fv.slope_m_per_rel


def study_stem(leg_reach_m: float, swing_stall: bool = False) -> str:
    """File stem of a study's outputs: lego_study, lego_study_reach<MM> for probed shafts, and
    _swingstall appended with the swing stall."""
    stem = "lego_study" if leg_reach_m == 0 else f"lego_study_reach{leg_reach_m * 1000:g}"
    return stem + ("_swingstall" if swing_stall else "")


def study(args: argparse.Namespace) -> int:
    """Run the loss study and write lego_study.json, lego_study.csv and lego_study.png
    (`study_stem`: lego_study_reach<MM>.* with --leg-reach-mm)."""
    robot = load_robot(default_robot_path(STUDY_MODULES))
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        print(
            f"lego_field.py: error: cannot make {out}: {err.strerror or err}\n"
            "  fix: pass --out a directory you can write to",
            file=sys.stderr,
        )
        return 2
    started = time.perf_counter()
    options = {
        "mu": args.mu,
        "cycles": args.cycles,
        "rows": args.study_rows,
        "foot_radius_m": args.foot_radius_mm / 1000,
        "step_s": args.step_ms / 1000,
        "leg_reach_m": args.leg_reach_mm / 1000,
        "swing_stall": args.swing_stall,
        "brick_height_m": args.brick_height_mm / 1000,
    }
    gaits, flat = [], {}
    for beta in args.betas:
        try:
            gait, step = world_iso_step_gait(robot, math.radians(beta), args.step_cm / 100, options)
        except ValueError as err:  # no gait of that β steps that far
            print(
                f"lego_field.py: error: {err}\n  fix: lower --step-cm (the paper's lines: 12, "
                "16 and 18 cm/cycle)",
                file=sys.stderr,
            )
            return 2
        gaits.append(gait)
        flat[gait.name] = step
    trials: list[LegoTrial] = []
    for kappa in args.climb_ratios:
        for gait in gaits:
            for bricks in args.bricks:
                for k in range(args.trials):
                    t = run_lego_trial(
                        robot, gait, bricks, 1000 * bricks + k, climb_ratio=kappa, **options
                    )
                    trials.append(t)
                    if not args.json:
                        stalled = (
                            f", stalls {t.stalls.spells:.1f}/cycle" if args.swing_stall else ""
                        )
                        print(
                            f"  κ {kappa:g} {t.gait:<7} bricks {t.bricks:4d} seed {t.seed:6d}: "
                            f"step {t.step_m * 100:6.2f} cm (flat {flat[gait.name] * 100:.2f})"
                            f"{stalled}",
                            file=sys.stderr,
                        )
    drags = {g.name: gait_drag(robot, g, args.mu) for g in gaits}
    rows = [
        _study_row(gait, kappa, bricks, flat[gait.name], drags[gait.name], trials)
        for kappa in args.climb_ratios
        for gait in gaits
        for bricks in args.bricks
    ]
    fits = {}
    for kappa in args.climb_ratios:
        sel = [r for r in rows if r["climb_ratio"] == kappa]
        losses = np.array([r["loss"] for r in sel])
        betas = np.radians([r["beta_deg"] for r in sel])
        n_rho = np.array([r["n_rho"] for r in sel])
        c_ours, pred_ours = fit_eq6(losses, betas, n_rho, printed=False)
        c_printed, pred_printed = fit_eq6(losses, betas, n_rho, printed=True)
        for r, a_, b_ in zip(sel, pred_ours, pred_printed, strict=True):
            r["eq6_loss"] = float(a_)
            r["eq6_printed_loss"] = float(b_)
        fits[f"{kappa:g}"] = {
            "eq6_c_n_rho": c_ours,
            "eq6_c_printed": c_printed,
            "eq6_rms_n_rho": float(np.sqrt(np.mean((losses - pred_ours) ** 2))),
            "eq6_rms_printed": float(np.sqrt(np.mean((losses - pred_printed) ** 2))),
        }
    result = {
        "robot": robot.name,
        "freq_hz": STUDY_FREQ_HZ,
        "cycles": args.cycles,
        "board_rows": args.study_rows,
        "foot_radius_m": args.foot_radius_mm / 1000,
        "leg_reach_m": args.leg_reach_mm / 1000,
        "swing_stall": args.swing_stall,
        "brick_height_m": args.brick_height_mm / 1000,
        "step_s": args.step_ms / 1000,
        "mu": args.mu,
        "iso_step_m": args.step_cm / 100,
        "trials_per_point": args.trials,
        "climb_ratios": list(args.climb_ratios),
        "eq6_fits": fits,
        "rows": rows,
        "elapsed_s": time.perf_counter() - started,
    }
    stem = study_stem(args.leg_reach_mm / 1000, args.swing_stall)
    (out / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    with open(out / f"{stem}.csv", "w", encoding="utf-8") as f:
        keys = [k for k in rows[0] if not isinstance(rows[0][k], list)]
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k]) for k in keys))
            f.write("\n")
    _plot_study(rows, args.climb_ratios, out / f"{stem}.png")
    if args.json:
        print(json.dumps(result))
    else:
        print(study_table(result))
    return 0


def _study_row(
    gait: GaitParams,
    kappa: float,
    bricks: int,
    flat_m: float,
    drag: float,
    trials: list[LegoTrial],
) -> dict:
    """One line of the study: the trials of `gait` through `bricks` bricks of climb ratio κ."""
    sel = [
        t for t in trials if t.gait == gait.name and t.bricks == bricks and t.climb_ratio == kappa
    ]
    steps = np.array([t.step_m for t in sel])
    impulse = np.array([t.met.impulse_ns for t in sel]).mean(axis=0)
    spells = np.array([t.met.spells for t in sel]).mean(axis=0)
    rho = bricks / (PAPER_ROWS * PAPER_COLS)
    sem = float(steps.std(ddof=1) / math.sqrt(steps.size)) if steps.size > 1 else 0.0
    # Eq. 5's linear response: a mean fore-aft force F on the body changes the step by F/γ.
    fore_aft_step = float(impulse.sum()) * STUDY_FREQ_HZ / drag
    return {
        "gait": gait.name,
        "body_deg": math.degrees(gait.body_amp),
        "leg_deg": math.degrees(gait.leg_amp),
        "beta_deg": math.degrees(math.atan2(gait.leg_amp, gait.body_amp)),
        "climb_ratio": kappa,
        "bricks": bricks,
        "rho": rho,
        "n_rho": STUDY_MODULES * rho,
        "flat_step_m": flat_m,
        "mean_step_m": float(steps.mean()),
        "std_step_m": float(steps.std(ddof=1)) if steps.size > 1 else 0.0,
        "loss": 1.0 - float(steps.mean()) / flat_m,
        "loss_sem": sem / flat_m,
        "impulse_x_ns": float(impulse.sum()),
        "impulse_x_q1_ns": float(impulse[0]),
        "impulse_x_by_quarter_ns": [float(v) for v in impulse],
        "spells_by_quarter": [float(v) for v in spells],
        "climbs": float(np.mean([t.met.climbs for t in sel])),
        "drag_n_per_m": drag,
        "fore_aft_loss": -fore_aft_step / flat_m,
        "stall_spells": float(np.mean([t.stalls.spells for t in sel])),
        "stall_blocked_s": float(np.mean([t.stalls.blocked_s for t in sel])),
        "stall_max_lag_deg": math.degrees(max(t.stalls.max_lag_rad for t in sel)),
        "trials": int(steps.size),
    }


def study_table(result: dict) -> str:
    """The study as Markdown: one table per climb ratio κ, with the Eq. 6 fits."""
    lines = [
        f"Iso-line {result['iso_step_m'] * 100:.0f} cm/cycle on the world's flat floor, "
        f"n = {STUDY_MODULES}, μ = {result['mu']:g}, {result['trials_per_point']} boards per "
        f"point, {result['cycles']:g} cycles at 1 Hz, board {result['board_rows']} cells long, "
        f"foot radius {result['foot_radius_m'] * 1000:g} mm. Impulse: the bricks' reaction "
        "as the world applied it, along the direction of travel (+ pushes the robot forward), "
        "mN s per cycle, total and in the spells that began in the first quarter of a stance "
        "(Q1, the preceding slip); spells Q1–Q4: runs of a leg pushed by bricks, per cycle, by "
        "the quarter of its stance (from the gait's phase, as the world's feet trail it) in "
        "which they begin; 'fore-aft' is the loss that impulse alone gives through the gait's "
        "drag γ (Eq. 5: Δstep = −F̄/γ).",
    ]
    stalled = bool(result.get("swing_stall"))
    if stalled:
        lines[0] += (
            f" Swing stall on (bricks {result['brick_height_m'] * 1000:g} mm high, legs probed "
            f"over their outer {result['leg_reach_m'] * 1000:g} mm): stalls, spells per cycle in "
            "which a raised foot on a brick held its pair's retraction (ms held per cycle, "
            "summed over the pairs; the largest lag behind the unobstructed servo)."
        )
    for kappa in result["climb_ratios"]:
        fit = result["eq6_fits"][f"{kappa:g}"]
        lines += [
            "",
            f"κ = F_b/N = {kappa:g}:",
            "",
            "| gait | Θ_body | Θ_leg | β | ρ | nρ | flat cm | Lego cm | loss | impulse (Q1) "
            "| spells Q1–Q4 | climbs | fore-aft | Eq.6 nρ |"
            + (" stalls (ms, lag) |" if stalled else ""),
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
            + ("---|" if stalled else ""),
        ]
        for r in result["rows"]:
            if r["climb_ratio"] != kappa:
                continue
            spells = "/".join(f"{v:.1f}" for v in r["spells_by_quarter"])
            lines.append(
                f"| {r['gait']} | {r['body_deg']:.1f}° | {r['leg_deg']:.1f}° "
                f"| {r['beta_deg']:.0f}° | {r['rho']:.3f} | {r['n_rho']:.2f} "
                f"| {r['flat_step_m'] * 100:.2f} | {r['mean_step_m'] * 100:.2f} "
                f"| {r['loss'] * 100:+.1f} ± {r['loss_sem'] * 100:.1f} % "
                f"| {r['impulse_x_ns'] * 1000:+.0f} ({r['impulse_x_q1_ns'] * 1000:+.0f}) "
                f"| {spells} | {r['climbs']:.1f} | {r['fore_aft_loss'] * 100:+.1f} % "
                f"| {r['eq6_loss'] * 100:+.1f} % |"
                + (
                    f" {r['stall_spells']:.1f} ({r['stall_blocked_s'] * 1000:.0f} ms, "
                    f"{r['stall_max_lag_deg']:.2f}°) |"
                    if stalled
                    else ""
                )
            )
        lines.append("")
        lines.append(
            f"Eq. 6 fit (loss = c sin β · p): c = {fit['eq6_c_n_rho']:.3f} with p = nρ (rms "
            f"{fit['eq6_rms_n_rho'] * 100:.1f} %), c = {fit['eq6_c_printed']:.3f} with the "
            f"printed p = 1 − nρ (rms {fit['eq6_rms_printed'] * 100:.1f} %)."
        )
    return "\n".join(lines)


def _plot_study(rows: list[dict], kappas: list[float], path: Path) -> None:
    from robot_ctl.figures import plt

    fig, axes = plt.subplots(
        1, len(kappas), figsize=(4.2 * len(kappas), 4.2), sharey=True, squeeze=False
    )
    for ax, kappa in zip(axes[0], kappas, strict=True):
        mine = [r for r in rows if r["climb_ratio"] == kappa]
        for gait in dict.fromkeys(r["gait"] for r in mine):
            sel = [r for r in mine if r["gait"] == gait]
            rho = [r["rho"] for r in sel]
            line = ax.errorbar(
                rho,
                [100 * r["loss"] for r in sel],
                yerr=[100 * r["loss_sem"] for r in sel],
                marker="o",
                capsize=3,
                label=f"world β = {sel[0]['beta_deg']:.0f}°",
            )
            color = line[0].get_color()
            ax.plot(rho, [100 * r["eq6_loss"] for r in sel], "--", color=color)
            ax.plot(rho, [100 * r["fore_aft_loss"] for r in sel], ":", color=color)
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set_xlabel("brick density ρ (bricks per cell)")
        ax.set_title(f"κ = F_b/N = {kappa:g}", fontsize=9)
    axes[0][0].set_ylabel("loss of step length (%)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(
        "Lego field: world (points), Eq. 6 fit with nρ (dashed), fore-aft impulse / γ (dotted)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _numbers(
    parser: argparse.ArgumentParser, flag: str, text: str, kind: type, example: str
) -> list:
    """The comma-separated numbers of `flag` (of type `kind`), or a parser error naming it and
    showing `example`."""
    try:
        values = [kind(item) for item in str(text).split(",")]
    except ValueError:
        what = "whole numbers" if kind is int else "numbers"
        parser.error(f"{flag} {text!r}: give comma-separated {what}, e.g. {flag} {example}")
    if not all(math.isfinite(v) for v in values):
        parser.error(f"{flag} {text!r}: every value must be a finite number")
    return values


def _check_flags(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse (exit 2, naming the flag) every value the board or the study cannot use, and the
    flags of the other mode, before anything is simulated or written."""
    given = [  # before the comma-separated flags become lists
        dest
        for dest in vars(args)
        if dest not in ("out", "study") and getattr(args, dest) != parser.get_default(dest)
    ]
    args.betas = _numbers(parser, "--betas", args.betas, float, "0,45,90")
    args.bricks_list = _numbers(parser, "--study-bricks", args.study_bricks, int, "120,360")
    args.climb_ratios = _numbers(parser, "--climb-ratios", args.climb_ratios, float, "0.5,1,2")
    for flag, value, low, high in (
        ("--mu", args.mu, MIN_MU, MAX_MU),
        ("--cycles", args.cycles, 1.0, 100.0),
        ("--step-cm", args.step_cm, 1.0, 40.0),
        ("--foot-radius-mm", args.foot_radius_mm, 0.5, 50.0),
        ("--step-ms", args.step_ms, 0.1, 20.0),
        ("--brick-height-mm", args.brick_height_mm, 1.0, 100.0),
    ):
        if not (math.isfinite(value) and low <= value <= high):
            parser.error(f"{flag} {value:g} must lie within {low:g}..{high:g}")
    if args.trials < 1:
        parser.error(f"--trials {args.trials} must be at least 1")
    if not 10 <= args.study_rows <= 10 * PAPER_ROWS:
        parser.error(f"--study-rows {args.study_rows} must lie within 10..{10 * PAPER_ROWS}")
    if not all(0 <= b <= 90 for b in args.betas):
        parser.error("--betas: each β must lie within 0..90 degrees")
    if not all(k > 0 for k in args.climb_ratios):
        parser.error("--climb-ratios must be positive")
    cells = args.study_rows * PAPER_COLS
    if not all(0 <= b <= cells for b in args.bricks_list):
        parser.error(f"--study-bricks: each count must fit the board's {cells} cells (0..{cells})")
    leg_mm = RobotGeometry.from_config(load_robot(default_robot_path(STUDY_MODULES))).leg_length_m
    leg_mm *= 1000
    if not 0 <= args.leg_reach_mm <= leg_mm:
        parser.error(f"--leg-reach-mm {args.leg_reach_mm:g} must lie within the {leg_mm:g} mm legs")
    if args.bricks == 0 and not args.study:
        parser.error(
            "--bricks 0 is a board without bricks, the flat floor (run the world without "
            f"--field for that): give 1..{PAPER_ROWS * PAPER_COLS}"
        )
    if not 0 <= args.bricks <= PAPER_ROWS * PAPER_COLS:
        parser.error(
            f"--bricks {args.bricks} does not fit the {PAPER_ROWS} × {PAPER_COLS} cells: give "
            f"1..{PAPER_ROWS * PAPER_COLS} (the paper's board has {PAPER_BRICKS})"
        )
    if args.seed < 0:
        parser.error(f"--seed {args.seed} must be 0 or more")
    board_only = ("seed", "bricks")
    wrong = [d for d in given if (d in board_only) == args.study]
    if wrong:
        flags = ", ".join("--" + d.replace("_", "-") for d in wrong)
        mode = "a board (without --study)" if args.study else "the study (--study)"
        one = len(wrong) == 1
        parser.error(
            f"{flags} {'applies' if one else 'apply'} only to {mode}: drop "
            f"{'it' if one else 'them'}, or {'drop' if args.study else 'add'} --study"
        )


def main(argv: list[str] | None = None) -> int:
    """Make a board, or (--study) run the loss study."""
    parser = argparse.ArgumentParser(
        prog="python tools/lego_field.py", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--out", default=".", help="output directory (default: here)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the board (0)")
    parser.add_argument("--bricks", type=int, default=PAPER_BRICKS, help="bricks (120)")
    parser.add_argument("--study", action="store_true", help="run the loss study instead")
    parser.add_argument("--trials", type=int, default=8, help="study: trials per point (8)")
    parser.add_argument("--mu", type=float, default=0.5, help="study: floor friction (0.5)")
    parser.add_argument("--step-cm", type=float, default=STUDY_STEP_M * 100, help="iso-line")
    parser.add_argument(
        "--study-bricks",
        default=",".join(str(b) for b in STUDY_BRICKS),
        help="study: brick counts, comma separated (120,240,360)",
    )
    parser.add_argument(
        "--betas",
        default=",".join(f"{b:g}" for b in STUDY_BETAS_DEG),
        help="study: β in degrees, comma separated (0,45,90)",
    )
    parser.add_argument("--cycles", type=float, default=STUDY_CYCLES, help="study: cycles (3)")
    parser.add_argument(
        "--study-rows", type=int, default=PAPER_ROWS, help="study: board length in cells (100)"
    )
    parser.add_argument(
        "--foot-radius-mm", type=float, default=DEFAULT_FOOT_RADIUS_M * 1000, help="study: (5)"
    )
    parser.add_argument(
        "--leg-reach-mm",
        type=float,
        default=DEFAULT_LEG_REACH_M * 1000,
        help="study: length of each leg, from its tip, that meets bricks (0: the tip only); "
        "its files are named lego_study_reach<MM>",
    )
    parser.add_argument(
        "--swing-stall",
        action="store_true",
        help="study: raised feet grazing a brick stall their leg pair's retraction servo; "
        "its files are named ..._swingstall",
    )
    parser.add_argument(
        "--brick-height-mm",
        type=float,
        default=DEFAULT_BRICK_HEIGHT_M * 1000,
        help="study, with --swing-stall: brick height with studs, mm (11.4)",
    )
    parser.add_argument(
        "--climb-ratios",
        default=",".join(f"{k:g}" for k in STUDY_CLIMB_RATIOS),
        help="study: brick climb ratios κ = F_b/N, comma separated (0.5,1,2)",
    )
    parser.add_argument(
        "--step-ms", type=float, default=STUDY_STEP_S * 1000, help="study: world step, ms (2)"
    )
    parser.add_argument("--json", action="store_true", help="study: print one JSON object")
    args = parser.parse_args(argv)
    _check_flags(parser, args)
    if args.study:
        args.bricks = args.bricks_list
        return study(args)
    return make_board(args)


if __name__ == "__main__":
    sys.exit(main())
