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
from robot_ctl.gait import GaitParams
from sim_backend.obstacles import (
    DEFAULT_FOOT_RADIUS_M,
    PAPER_BRICKS,
    PAPER_CELL_M,
    PAPER_COLS,
    PAPER_ROWS,
    ObstacleField,
)
from sim_backend.world import WorldConfig, model_step_length, simulate_trial

STUDY_MODULES = 6
STUDY_STEP_M = 0.16  # the paper's middle iso-height line, 16 cm/cycle
STUDY_BETAS_DEG = (0.0, 45.0, 90.0)
STUDY_BRICKS = (120, 240, 360)
STUDY_FREQ_HZ = 1.0
STUDY_CYCLES = 3
# The robot's CoG starts 0.55 m from the board's near edge (its tail on the board), in the middle
# ± `LATERAL_SPREAD_M`, heading along the board.
START_FROM_EDGE_M = 0.55
LATERAL_SPREAD_M = 0.2


def save_png(field: ObstacleField, path: Path, title: str) -> None:
    """Draw the board seen from above: bricks as filled cells, x along the length."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    field = ObstacleField.generate(
        seed=args.seed,
        bricks=args.bricks,
        rows=args.rows,
        cols=args.cols,
        cell_m=args.cell_cm / 100,
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"lego_field_seed{args.seed}" + (
        "" if args.bricks == PAPER_BRICKS else f"_{args.bricks}"
    )
    csv_path, png_path = out / f"{stem}.csv", out / f"{stem}.png"
    field.save_csv(csv_path)
    length, width = field.size_m
    save_png(
        field,
        png_path,
        f"Lego field: {field.bricks.shape[0]} bricks on {args.rows} × {args.cols} cells of "
        f"{args.cell_cm:g} cm ({length * 100:.0f} × {width * 100:.0f} cm), "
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


@dataclass(frozen=True)
class LegoTrial:
    """One trial: gait, bricks, seed, lateral start (m) and mean step length (m/cycle)."""

    gait: str
    beta_deg: float
    bricks: int
    seed: int
    start_y_m: float
    step_m: float
    contact_steps: int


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
) -> LegoTrial:
    """Run `gait` through a new board (seed) with `bricks` bricks per 100 × 60 cells (a board of
    `rows` rows gets proportionally more); bricks = 0 is the flat floor."""
    rng = np.random.default_rng(seed)
    start_y = float(rng.uniform(-LATERAL_SPREAD_M, LATERAL_SPREAD_M))
    field = None
    if bricks:
        count = round(bricks * rows / PAPER_ROWS)
        board = ObstacleField.generate(seed=seed, bricks=count, rows=rows)
        width = board.size_m[1]
        field = board.placed((-START_FROM_EDGE_M, -0.5 * width - start_y))
    config = WorldConfig(mu=mu, field=field, step_s=step_s, foot_radius_m=foot_radius_m)
    trial = simulate_trial(robot, gait, freq_hz, cycles, config=config)
    beta = math.degrees(math.atan2(gait.leg_amp, gait.body_amp))
    return LegoTrial(
        gait.name, beta, bricks, seed, start_y, trial.motion.mean_step_m, trial.world.contact_steps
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


def study(args: argparse.Namespace) -> int:
    """Run the loss study and write lego_study.json, lego_study.csv and lego_study.png."""
    robot = load_robot(default_robot_path(STUDY_MODULES))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    gaits = [iso_step_gait(robot, math.radians(b), args.step_cm / 100, args.mu) for b in args.betas]
    started = time.perf_counter()
    trials: list[LegoTrial] = []
    flat: dict[str, float] = {}
    options = {
        "mu": args.mu,
        "cycles": args.cycles,
        "rows": args.study_rows,
        "foot_radius_m": args.foot_radius_mm / 1000,
    }
    for gait in gaits:
        flat[gait.name] = run_lego_trial(robot, gait, 0, 0, **options).step_m
        for bricks in args.bricks:
            for k in range(args.trials):
                trials.append(run_lego_trial(robot, gait, bricks, 1000 * bricks + k, **options))
                if not args.json:
                    t = trials[-1]
                    print(
                        f"  {t.gait:<7} bricks {t.bricks:4d} seed {t.seed:6d}: step "
                        f"{t.step_m * 100:6.2f} cm (flat {flat[gait.name] * 100:.2f})",
                        file=sys.stderr,
                    )
    rows = []
    for gait in gaits:
        beta = math.atan2(gait.leg_amp, gait.body_amp)
        for bricks in args.bricks:
            steps = np.array(
                [t.step_m for t in trials if t.gait == gait.name and t.bricks == bricks]
            )
            rho = bricks / (PAPER_ROWS * PAPER_COLS)
            rows.append(
                {
                    "gait": gait.name,
                    "body_deg": math.degrees(gait.body_amp),
                    "leg_deg": math.degrees(gait.leg_amp),
                    "beta_deg": math.degrees(beta),
                    "bricks": bricks,
                    "rho": rho,
                    "n_rho": STUDY_MODULES * rho,
                    "flat_step_m": flat[gait.name],
                    "mean_step_m": float(steps.mean()),
                    "std_step_m": float(steps.std(ddof=1)) if steps.size > 1 else 0.0,
                    "loss": 1.0 - float(steps.mean()) / flat[gait.name],
                    "loss_sem": float(steps.std(ddof=1) / math.sqrt(steps.size)) / flat[gait.name]
                    if steps.size > 1
                    else 0.0,
                    "trials": int(steps.size),
                }
            )
    losses = np.array([r["loss"] for r in rows])
    betas = np.radians([r["beta_deg"] for r in rows])
    n_rho = np.array([r["n_rho"] for r in rows])
    c_ours, pred_ours = fit_eq6(losses, betas, n_rho, printed=False)
    c_printed, pred_printed = fit_eq6(losses, betas, n_rho, printed=True)
    for r, a, b in zip(rows, pred_ours, pred_printed, strict=True):
        r["eq6_loss"] = float(a)
        r["eq6_printed_loss"] = float(b)
        r["eq6_std_rel"] = (
            c_ours
            * math.sin(math.radians(r["beta_deg"]))
            * math.sqrt(r["n_rho"] * (1 - r["n_rho"]))
        )
    result = {
        "robot": robot.name,
        "freq_hz": STUDY_FREQ_HZ,
        "cycles": args.cycles,
        "board_rows": args.study_rows,
        "foot_radius_m": args.foot_radius_mm / 1000,
        "mu": args.mu,
        "iso_step_m": args.step_cm / 100,
        "trials_per_point": args.trials,
        "eq6_c_n_rho": c_ours,
        "eq6_c_printed": c_printed,
        "eq6_rms_n_rho": float(np.sqrt(np.mean((losses - pred_ours) ** 2))),
        "eq6_rms_printed": float(np.sqrt(np.mean((losses - pred_printed) ** 2))),
        "rows": rows,
        "elapsed_s": time.perf_counter() - started,
    }
    (out / "lego_study.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    with open(out / "lego_study.csv", "w", encoding="utf-8") as f:
        keys = list(rows[0])
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k]) for k in keys))
            f.write("\n")
    _plot_study(rows, out / "lego_study.png")
    if args.json:
        print(json.dumps(result))
    else:
        print(_table(result))
    return 0


def _table(result: dict) -> str:
    lines = [
        f"iso-line {result['iso_step_m'] * 100:.0f} cm/cycle, n = {STUDY_MODULES}, "
        f"{result['trials_per_point']} trials per point, {result['cycles']:g} cycles at 1 Hz, "
        f"board {result['board_rows']} cells long, "
        f"foot radius {result['foot_radius_m'] * 1000:g} mm",
        "| gait | Θ_body | Θ_leg | β | ρ | nρ | flat cm | mean cm | std cm | loss | Eq.6 nρ "
        "| Eq.6 printed |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['gait']} | {r['body_deg']:.1f}° | {r['leg_deg']:.1f}° | {r['beta_deg']:.0f}° "
            f"| {r['rho']:.3f} | {r['n_rho']:.2f} | {r['flat_step_m'] * 100:.2f} "
            f"| {r['mean_step_m'] * 100:.2f} | {r['std_step_m'] * 100:.2f} "
            f"| {r['loss'] * 100:+.1f} ± {r['loss_sem'] * 100:.1f} % "
            f"| {r['eq6_loss'] * 100:+.1f} % | {r['eq6_printed_loss'] * 100:+.1f} % |"
        )
    lines.append(
        f"Eq. 6 fit: c = {result['eq6_c_n_rho']:.3f} (nρ, rms {result['eq6_rms_n_rho'] * 100:.1f} "
        f"%), c = {result['eq6_c_printed']:.3f} (printed 1 − nρ, rms "
        f"{result['eq6_rms_printed'] * 100:.1f} %)"
    )
    return "\n".join(lines)


def _plot_study(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for gait in dict.fromkeys(r["gait"] for r in rows):
        sel = [r for r in rows if r["gait"] == gait]
        rho = [r["rho"] for r in sel]
        line = ax.errorbar(
            rho,
            [100 * r["loss"] for r in sel],
            yerr=[100 * r["loss_sem"] for r in sel],
            marker="o",
            capsize=3,
            label=f"sim β = {sel[0]['beta_deg']:.0f}°",
        )
        ax.plot(rho, [100 * r["eq6_loss"] for r in sel], "--", color=line[0].get_color())
        ax.plot(rho, [100 * r["eq6_printed_loss"] for r in sel], ":", color=line[0].get_color())
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set_xlabel("brick density ρ (bricks per cell)")
    ax.set_ylabel("loss of step length (%)")
    ax.set_title("Lego field: sim (points), Eq. 6 with nρ (dashed), as printed (dotted)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Make a board, or (--study) run the loss study."""
    parser = argparse.ArgumentParser(
        prog="python tools/lego_field.py", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--out", default=".", help="output directory (default: here)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the board (0)")
    parser.add_argument("--bricks", type=int, default=PAPER_BRICKS, help="bricks (120)")
    parser.add_argument("--rows", type=int, default=PAPER_ROWS, help="cells along x (100)")
    parser.add_argument("--cols", type=int, default=PAPER_COLS, help="cells along y (60)")
    parser.add_argument("--cell-cm", type=float, default=PAPER_CELL_M * 100, help="cell (1.5)")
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
    parser.add_argument("--json", action="store_true", help="study: print one JSON object")
    args = parser.parse_args(argv)
    try:
        args.betas = [float(b) for b in str(args.betas).split(",")]
        args.bricks_list = [int(b) for b in str(args.study_bricks).split(",")]
    except ValueError:
        parser.error("--betas and --study-bricks take comma-separated numbers")
    if not 0 <= args.bricks <= args.rows * args.cols:
        parser.error(f"--bricks {args.bricks} does not fit {args.rows} × {args.cols} cells")
    if args.study:
        args.bricks = args.bricks_list
        return study(args)
    return make_board(args)


if __name__ == "__main__":
    sys.exit(main())
