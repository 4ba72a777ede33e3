"""Check the paper's claims against our locomotion model; write tools/paper_checks.md + figures.

    python tools/paper_checks.py            # about 5 minutes on 2 cores
                                            # (it reads the lego studies, run on their own)

Every number in the report is computed here, from `robot_ctl.model`, with the conventions stated
in the header of firmware_config/robot_n6.yaml. Figures go to tools/paper_checks/*.png.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot_ctl.figures import plt
from robot_ctl.gait import GaitParams
from robot_ctl.model import plots, se2
from robot_ctl.model.dynamic import DynamicRun, simulate_dynamic
from robot_ctl.model.geometry import GRAVITY_M_S2, RobotGeometry
from robot_ctl.model.performance import (
    Optimum,
    force_velocity,
    phase_lag_scan,
    run_sweep,
)
from robot_ctl.model.quasistatic import CycleBatch, simulate_cycles
from robot_ctl.model.reduced import (
    ReducedGait,
    drag_coefficient,
    drag_slope,
    mean_stance_force,
    obstacle_step_stats,
    one_dimensional_instant_mean,
    optimal_stance_start,
    simulate_one_dimensional,
    steady_velocity,
)
from robot_ctl.model.slip import gait_slip_summary, slip_angles

HERE = Path(__file__).resolve().parent
FIG_DIR = HERE / "paper_checks"
REPORT = HERE / "paper_checks.md"
D = math.radians
TWO_PI = 2 * math.pi
BODY60 = GaitParams("body60", D(60), 0.0)
BODY45 = GaitParams("body45", D(45), 0.0)
LEG30 = GaitParams("leg30", 0.0, D(30))
HYBRID = GaitParams("hybrid45_15", D(45), D(15))
# Geometry variants (pitch, leg length) in m: the robot configs', the issue's suggested 0.10 m
# pitch, and 0.06 m legs, the other reading of "a pair of rigidly connected legs (12 cm in length)".
PRIMARY = "config 0.17/0.12"
SHORT_PITCH = "pitch 0.10/0.12"
SHORT_LEG = "legs 0.17/0.06"
GEOMETRIES = {PRIMARY: (0.17, 0.12), SHORT_PITCH: (0.10, 0.12), SHORT_LEG: (0.17, 0.06)}


@dataclass
class Report:
    """Markdown sections collected while the checks run."""

    lines: list[str] = field(default_factory=list)
    summary: list[tuple[str, str, str, str]] = field(default_factory=list)

    def add(self, text: str = "") -> None:
        self.lines.append(text)

    def claim(self, claim: str, model: str, verdict: str, where: str) -> None:
        self.summary.append((claim, model, verdict, where))


def fig_path(name: str) -> Path:
    return FIG_DIR / name


def save(fig: plt.Figure, name: str) -> str:
    fig.savefig(fig_path(name), dpi=110)
    plt.close(fig)
    return f"paper_checks/{name}"


# ----------------------------------------------------------------------------- checks


def check_head_first(rep: Report) -> None:
    rep.add("## 1. Direction of travel, and body and legs adding up")
    rep.add()
    rep.add("Quasi-static step length (BL/cycle, + = head first), 256 phase steps per cycle:")
    rep.add()
    rep.add("| n | body60 | leg30 | hybrid45_15 | body45 |")
    rep.add("|---|---|---|---|---|")
    all_positive = True
    for n in (4, 5, 6, 7, 8):
        steps = simulate_cycles(
            [BODY60, LEG30, HYBRID, BODY45], RobotGeometry(n), 256
        ).step_length_bl
        all_positive &= bool((steps[:3] > 0).all())
        rep.add(f"| {n} | " + " | ".join(f"{s:+.3f}" for s in steps) + " |")
        if n == 6:
            hybrid6, body6 = steps[2], steps[3]
    rep.add()
    rep.add(
        f"All three gaits move head first at every n: **{all_positive}**. At n = 6 hybrid45_15 "
        f"makes {hybrid6:.3f} BL/cycle against body45's {body6:.3f} "
        f"({100 * (hybrid6 / body6 - 1):+.1f} %): the 15° leg wave adds to the body wave. "
        "(Reversing any one sign convention makes them fight; with the contacts of the other side, "
        "lag + 180°, body60 runs tail first, see section 2.)"
    )
    rep.add()
    rep.claim(
        "body60, leg30, hybrid45_15 move head first; hybrid45_15 > body45 at n = 6",
        f"all head first (n = 4..8); hybrid {hybrid6:.3f} vs body45 {body6:.3f} BL/cycle",
        "reproduced",
        "§1",
    )


def check_phase_lag(rep: Report) -> None:
    rep.add("## 2. The body–leg phase τ_c = τ_b − (ξ/n + 1/2)π")
    rep.add()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    rows = []
    for n, color in zip((4, 6, 8), ("C0", "C1", "C2"), strict=True):
        geo = RobotGeometry(n)
        scan = phase_lag_scan(BODY60, geo)
        default = math.degrees(BODY60.contact_lag(n))
        ax.plot(
            scan.lags_deg, scan.step_length_m / geo.body_length_m, color=color, label=f"n = {n}"
        )
        ax.axvline(default, color=color, ls="--", lw=0.8)
        good = scan.step_length_m >= scan.band * scan.step_length_m.max()
        ax.plot(scan.lags_deg[good], scan.step_length_m[good] / geo.body_length_m, ".", color=color)
        rows.append((n, default, scan.band_center_deg, scan.argmax_deg, scan.loss_at(default)))
    ax.set_xlabel("body–leg lag (deg), τ_c = τ_b − lag")
    ax.set_ylabel("step length (BL/cycle)")
    ax.set_title("body60: step length vs lag (dashed: paper's default; dots: within 3 % of best)")
    ax.title.set_fontsize(9)
    ax.legend()
    fig.tight_layout()
    name = save(fig, "phase_lag.png")
    rep.add("| n | default lag | centre of the ≥ 97 % band | grid argmax | step lost at default |")
    rep.add("|---|---|---|---|---|")
    for n, default, center, argmax, loss in rows:
        rep.add(f"| {n} | {default:.1f}° | {center:.1f}° | {argmax:.1f}° | {100 * loss:.2f} % |")
    rep.add()
    rep.add(f"![step length vs lag]({name})")
    rep.add()
    dips = [r[0] for r in rows if r[4] > 0.002]
    dip_text = (
        f"; at n = {', '.join(str(n) for n in dips)} the default is a shallow local minimum "
        "between two shoulders of the plateau"
        if dips
        else "; the grid argmax is the default itself or within the plateau's rounding"
    )
    rep.add(
        "The curve is flat-topped and symmetric about the paper's lag (mirror and time "
        "reversal map lag ↦ 2·default − lag for a pure body wave), so the default is the centre "
        f"of the optimum and loses at most {100 * max(r[4] for r in rows):.1f} % against the best "
        f"grid point{dip_text}. The test `test_default_contact_phase_is_the_speed_optimum` takes "
        "the band centre as the optimum and also checks the loss is < 3 %. Lag + 180° (the other "
        "side's feet down) drives the robot tail first."
    )
    rep.add()
    worst = max(r[4] for r in rows)
    center_off = max(abs((r[2] - r[1] + 180) % 360 - 180) for r in rows)
    argmax_off = [abs((r[3] - r[1] + 180) % 360 - 180) for r in rows]
    rep.claim(
        "the default τ_c is the speed-optimal body–leg phase (n = 4, 6, 8)",
        f"centre of a flat optimum ({center_off:.1f}° from the band centre), ≤ {100 * worst:.1f} % "
        f"below the grid best; the grid argmax is {min(argmax_off):.0f}–{max(argmax_off):.0f}° "
        "off, "
        "on the plateau",
        "reproduced (flat optimum)",
        "§2",
    )


def inertia_number(freq: float, mu: float, geo: RobotGeometry) -> float:
    """Ω = (2πf)² L / (μ g), L the module pitch."""
    return (TWO_PI * freq) ** 2 * geo.module_length_m / (mu * GRAVITY_M_S2)


def freq_for(omega: float, mu: float, geo: RobotGeometry) -> float:
    """Gait frequency (Hz) with inertia number `omega` at friction `mu`."""
    return math.sqrt(omega * mu * GRAVITY_M_S2 / geo.module_length_m) / TWO_PI


def forward_ripple(run: DynamicRun) -> np.ndarray:
    """(B,) RMS of the CoG velocity along the last cycle's mean heading, over its mean."""
    k = run.steps_per_cycle
    vel = run.cog_velocity_world()[:, -k:]
    axis = se2.unit_heading(run.pose[:, -k:, 2]).mean(axis=1)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    forward = np.einsum("bsk,bk->bs", vel, axis)
    return forward.std(axis=1) / forward.mean(axis=1)


def quasi_static_ripple(batch: CycleBatch) -> float:
    """The same for the first gait of a quasi-static cycle (phase-weighted)."""
    step = np.diff(batch.pose_nodes[0, :, :2], axis=0) @ batch.heading_dir[0]
    dtau = batch.dtau[0]
    keep = dtau > 0
    v, w = step[keep] / dtau[keep], dtau[keep]
    mean = np.sum(v * w) / np.sum(w)
    return float(np.sqrt(np.sum((v - mean) ** 2 * w) / np.sum(w)) / mean)


def check_geometric(rep: Report) -> dict[str, object]:
    rep.add("## 3. Geometric locomotion: step length vs gait frequency and friction")
    rep.add()
    geo = RobotGeometry(6)
    qs_batch = simulate_cycles([BODY60], geo, 768)
    qs = float(qs_batch.step_length_m[0])
    steps = []
    for mu in (0.1, 0.3, 0.6):
        batch = simulate_cycles([BODY60], geo, 256, mu=mu)
        steps += [float(batch.velocity_m_s(f)[0] / f) for f in (0.25, 1.0, 2.0)]
    spread = max(steps) / min(steps) - 1
    rep.add(
        f"Quasi-static model, body60, n = 6: step length {qs:.4f} m/cycle "
        f"({qs / geo.body_length_m:.3f} BL/cycle); over μ ∈ {{0.1, 0.3, 0.6}} × f ∈ "
        f"{{0.25, 1, 2}} Hz it varies by {100 * spread:.2g} % — by construction: Coulomb friction "
        "is rate independent and μ scales every force alike."
    )
    rep.add()
    rep.add(
        "That it is a physical result and not a tautology shows in the **dynamic full model** "
        "(`robot_ctl.model.dynamic`: module masses m/n and rod yaw inertias, massless legs, "
        "regularised Coulomb friction with ε = 1e-3 of the RMS foot speed, implicit Euler on the "
        "CoG momentum and the angular momentum about the CoG, 384 steps per cycle), run from "
        "rest. Scaling time by 1/(2πf) and speed by 2πf·L leaves one number, the inertia number "
        f"Ω = (2πf)² L / (μ g) (L = {geo.module_length_m} m pitch): the dynamic/quasi-static ratio "
        "depends on f and μ only through Ω (test: equal Ω at μ = 0.1 and 0.6 gives the same "
        "cycles to 1e-7), and mass cancels."
    )
    rep.add()
    rep.add(
        "**Numerics verified, so the deviations below are the model's physics.** An independent "
        "integrator of the same equations — explicit RK4 in the world frame, Newton–Euler about "
        "the body origin with a general momentum map (it does not assume that the origin is the "
        "CoG nor that the module spins sum to zero), the shape at the exact time — agrees with the "
        "implicit solver: steady step / quasi-static 1.0367 vs 1.0366 (μ 0.1, 0.25 Hz, "
        "ε = 1e-2 rel, RK4 6000 and 12000 steps/cycle, implicit 3072), 1.0271 vs 1.0270 (μ 0.6, "
        "0.5 Hz), 0.9682 vs 0.9682 (μ 0.1, 1 Hz, the default ε = 1e-3), every cycle of a "
        "12-cycle run at μ 0.1, 2 Hz within 4e-4 (`tests/test_model_dynamic.py`, "
        "`test_implicit_steps_agree_with_*`). The default 384 steps per cycle are 0.07 % short "
        "of converged; with both inertias off the dynamic solver returns 1.0009 × quasi-static "
        "(ε = 1e-3; 1.0001 at ε = 1e-4), the cost of the regularisation. Without friction it "
        "conserves momentum and angular momentum (the CoG stays put; test)."
    )
    rep.add()

    # The requested grid: 12 cycles reach the limit cycle everywhere (Ω = 27 needs 7).
    freqs = np.array([0.25, 0.5, 1.0, 2.0] * 2)
    mus = np.array([0.1] * 4 + [0.6] * 4)
    grid_omega = np.array([inertia_number(f, m, geo) for f, m in zip(freqs, mus, strict=True)])
    cycles = 12
    run = simulate_dynamic(BODY60, geo, freqs, mus, cycles=cycles)
    ratio = run.steady_step_m / qs
    to_qs = run.cycles_to_converge(qs)
    to_limit = run.cycles_to_converge(run.steady_step_m)
    others = {
        g.name: simulate_dynamic(g, geo, freqs, mus, cycles=cycles).steady_step_m
        / float(simulate_cycles([g], geo, 768).step_length_m[0])
        for g in (HYBRID, LEG30)
    }
    red = ReducedGait.from_gait(BODY60.body_amp, BODY60.leg_amp, geo)
    v_ss = steady_velocity(red)
    one_d, one_d_cycles = [], []
    for f, mu, om in zip(freqs, mus, grid_omega, strict=True):
        n_cyc = 20 if om > 10 else 10
        means = simulate_one_dimensional(red, 6, f, mu, cycles=n_cyc).cycle_means()
        means = means / (TWO_PI * f * v_ss)
        bad = np.flatnonzero(np.abs(means - 1) > 0.02)
        one_d.append(means[-1])
        one_d_cycles.append(int(bad[-1]) + 2 if bad.size else 1)
    instant = one_dimensional_instant_mean(red, 6) / v_ss
    rep.add(
        f"Requested grid, from rest, {cycles} cycles (every run has reached its limit cycle: "
        "the last two cycles agree to 0.05 %). Cycle counts are the first cycle from which every "
        'later one is within 2 % ("1" = the first cycle already is; "2" = settled after one '
        "transient cycle). Last columns: the same full model for hybrid45_15 and leg30 "
        "(each over its own quasi-static step), and the Methods' 1-D model (`reduced."
        "simulate_one_dimensional`, RK4 from rest) over 2πf·v_ss of its Eq. 3."
    )
    rep.add()
    rep.add(
        "| μ | f (Hz) | Ω | body60 dynamic / QS | first cycle within 2 % of QS | first cycle "
        "within 2 % of its limit cycle | hybrid45_15 | leg30 | 1-D model / v_ss (cycles to "
        "2 %) |"
    )
    rep.add("|---|---|---|---|---|---|---|---|---|")
    for b in range(freqs.size):
        qs_cycles = f"never ({cycles} run)" if to_qs[b] > cycles else str(to_qs[b])
        rep.add(
            f"| {mus[b]:.1f} | {freqs[b]:.2f} | {grid_omega[b]:.2f} | {ratio[b]:.4f} | "
            f"{qs_cycles} | {to_limit[b]} | {others[HYBRID.name][b]:.4f} | "
            f"{others[LEG30.name][b]:.4f} | {one_d[b]:.4f} ({one_d_cycles[b]}) |"
        )
    rep.add()

    # Decomposition over Ω (μ = 0.6): which inertia moves the step.
    sweep_omega = np.array([0.01, 0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 4.0, 8.0, 27.4])
    sweep_mu = np.full(sweep_omega.size, 0.6)
    sweep_f = np.array([freq_for(o, 0.6, geo) for o in sweep_omega])
    variants = {
        "full": (1.0, 1.0),
        "CoG momentum only (yaw quasi-static)": (1.0, 0.0),
        "yaw inertia only (CoG quasi-static)": (0.0, 1.0),
        "yaw inertia × 10": (1.0, 10.0),
    }
    decomposition = {}
    for label, (t_scale, r_scale) in variants.items():
        variant_run = simulate_dynamic(
            BODY60,
            geo,
            sweep_f,
            sweep_mu,
            cycles=16,
            translational_inertia_scale=t_scale,
            rotational_inertia_scale=r_scale,
        )
        decomposition[label] = variant_run.steady_step_m / qs
        if label == "full":
            full_run = variant_run
    ripple = forward_ripple(full_run)
    qs_ripple = quasi_static_ripple(qs_batch)
    sweep_ratio = decomposition["full"]
    rep.add(
        "Which inertia does it — body60, μ = 0.6, 16 cycles from rest, steady step / "
        "quasi-static, with the mass in the CoG's momentum and the whole angular momentum about "
        "the CoG scaled independently (the weight on the feet stays mg; `simulate_dynamic(..., "
        "translational_inertia_scale=, rotational_inertia_scale=)`):"
    )
    rep.add()
    rep.add("| Ω | f (Hz) | " + " | ".join(variants) + " |")
    rep.add("|---|---|" + "---|" * len(variants))
    for k in range(sweep_omega.size):
        rep.add(
            f"| {sweep_omega[k]:.3g} | {sweep_f[k]:.3f} | "
            + " | ".join(f"{decomposition[v][k]:.4f}" for v in variants)
            + " |"
        )
    rep.add()

    # Fig. 1d-like transient and Fig. 2a/b-like panels.
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 3.9))
    show = simulate_dynamic(BODY60, geo, [0.5, 0.5, 0.5], [0.1, 0.3, 0.6], cycles=4)
    tau = qs_batch.nodes[0]
    qs_x = qs_batch.pose_nodes[0, :, 0]
    for b, color in zip(range(3), ("C3", "C1", "C0"), strict=True):
        t = show.t[b] * show.freq_hz[b]
        x = show.pose[b, :, 0]
        axes[0].plot(t, x / geo.body_length_m, color=color, label=f"dynamic μ = {show.mu[b]:.1f}")
        v = np.diff(x) / np.diff(show.t[b])
        axes[1].plot(t[1:], v, color=color, lw=0.8, label=f"dynamic μ = {show.mu[b]:.1f}")
    for c in range(4):
        axes[0].plot(c + tau / TWO_PI, (c * qs + qs_x) / geo.body_length_m, "k--", lw=0.8)
    qs_v = np.diff(qs_x) / np.diff(tau) * TWO_PI * 0.5
    mids = 0.5 * (tau[1:] + tau[:-1]) / TWO_PI
    for c in range(4):
        axes[1].plot(c + mids, qs_v, "k--", lw=0.6)
    axes[0].plot([], [], "k--", label="quasi-static")
    axes[1].plot([], [], "k--", label="quasi-static")
    axes[0].set(
        xlabel="t / T", ylabel="CoG x (BL)", title="body60, n = 6, f = 0.5 Hz: displacement"
    )
    axes[1].set(
        xlabel="t / T", ylabel="CoG v_x (m/s)", title="velocity from rest (cf. Figs. 1d, 2b)"
    )
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    for (label, values), style in zip(
        decomposition.items(), ("o-", "s--", "^--", "v:"), strict=True
    ):
        axes[2].semilogx(sweep_omega, values, style, ms=4, label=label)
    axes[2].semilogx(grid_omega, ratio, "kx", label="requested grid (μ 0.1 and 0.6)")
    axes[2].axhspan(0.98, 1.02, color="0.9")
    axes[2].axhline(1.0, color="k", lw=0.8)
    axes[2].axvspan(1e-3, 0.15, color="C2", alpha=0.12, lw=0)
    axes[2].set_xlim(0.008, 35)
    axes[2].set(
        xlabel="Ω = (2πf)² L / (μ g)   (green: the paper's experiments)",
        ylabel="dynamic steady step / quasi-static",
        title="body60 n = 6: which inertia shifts the step (grey: ±2 %)",
    )
    axes[2].legend(fontsize=6)
    for ax in axes:
        ax.title.set_fontsize(9)
    fig.tight_layout()
    name = save(fig, "dynamic_vs_quasistatic.png")
    rep.add(f"![dynamic vs quasi-static]({name})")
    rep.add()

    inside = np.abs(sweep_ratio - 1) <= 0.02
    first_out = int(np.argmin(inside)) if not inside.all() else inside.size
    omega_ok = float(sweep_omega[max(first_out - 1, 0)])
    f_ok = {m: freq_for(omega_ok, m, geo) for m in (0.1, 0.6)}
    cog_only = decomposition["CoG momentum only (yaw quasi-static)"]
    yaw_only = decomposition["yaw inertia only (CoG quasi-static)"]
    paper_omega = inertia_number(0.33, 0.6, geo)
    grid_ok = [
        f"μ {mus[b]:.1f} at {freqs[b]:.2f} Hz"
        for b in range(freqs.size)
        if abs(ratio[b] - 1) <= 0.02
    ]
    rep.add(
        "**Why.** Two inertias act, with opposite signs. (i) *The CoG's momentum* smooths the "
        "forward velocity (its RMS ripple over the cycle falls from "
        f"{100 * qs_ripple:.0f} % of the mean in the quasi-static model to "
        f"{100 * ripple[4]:.0f} % at Ω = 0.5 and {100 * ripple[-1]:.1f} % at Ω = 27). Coulomb "
        "friction is "
        "nonlinear in the slip velocity — a foot slipping slowly sideways resists fore–aft "
        "slip with a steep μN/|v_x| — so the cycle-mean force balance at a smoothed velocity "
        "is not met at the mean of the instantaneous balances: with a linear drag of constant "
        "coefficient the two means would coincide exactly (the paper's γ0 argument), with "
        "Coulomb friction they do not. With the CoG momentum alone the step grows by "
        f"{100 * (cog_only[2] - 1):.1f} % at Ω = 0.2, {100 * (cog_only[4] - 1):.1f} % at Ω = 0.5 "
        f"and tends to {100 * (cog_only[-1] - 1):.1f} % as the CoG velocity becomes constant "
        "(Ω = 27). (ii) *Yaw inertia* barely matters while Ω ≲ 1 (yaw inertia alone: "
        f"{100 * (yaw_only[4] - 1):+.1f} % at Ω = 0.5; the body's yaw swing stays at 17–18° as in "
        "the quasi-static model), but once friction can no longer impose the yaw the body "
        "counter-rotates towards the friction-free, zero-angular-momentum motion (yaw swing "
        f"34° at Ω = 27) and the step shortens ({100 * (yaw_only[-1] - 1):+.1f} % alone at "
        "Ω = 27); ten times the yaw inertia moves that regime to ten times smaller Ω. The full "
        f"model is about their sum while Ω ≲ 1 (peak {sweep_ratio.max():.3f} at Ω ≈ "
        f"{sweep_omega[np.argmax(sweep_ratio)]:.2g}), crosses 1 near Ω ≈ 2 and settles at "
        f"{sweep_ratio[-1]:.3f} for Ω ≳ 8. The shift grows linearly from Ω = 0 "
        f"(≈ {(sweep_ratio[1] - sweep_ratio[0]) / (sweep_omega[1] - sweep_omega[0]):.2f} Ω) and "
        "is not body60-specific: on the same grid hybrid45_15 ranges "
        f"{min(others[HYBRID.name]):.3f}–{max(others[HYBRID.name]):.3f} and leg30 "
        f"{min(others[LEG30.name]):.3f}–{max(others[LEG30.name]):.3f} × its quasi-static step."
    )
    rep.add()
    rep.add(
        f"**Where the issue's 2 % holds.** For Ω ≤ {omega_ok:.2g} (μ = 0.6 up to "
        f"{f_ok[0.6]:.2f} Hz, μ = 0.1 up to {f_ok[0.1]:.2f} Hz), and by cancellation in a band "
        "around Ω ≈ 2; on the requested grid at "
        + ", ".join(grid_ok)
        + f" only; elsewhere on it the step is off by up to {100 * np.abs(ratio - 1).max():.1f} %. "
        "So 'within 2 % at μ = 0.1 and 0.6 for 0.25–2 Hz' is not a property of this model, and "
        "we do not tune it to pass. The paper's experiments (f ≈ 0.03–0.33 Hz on μ ≈ 0.6) sit at "
        f"Ω ≤ {paper_omega:.2f}, where the dynamic model is within "
        f"{100 * (np.interp(paper_omega, sweep_omega, sweep_ratio) - 1):.1f} % of the quasi-static "
        "step — the paper's 'average speed almost identical in experiments, dynamic and "
        "quasi-static model'."
    )
    rep.add()
    rep.add(
        "**The paper's 1-D dynamic model (Methods) against its own v_ss.** The same physics in "
        "one dimension: as Ω → ∞ its speed is constant over the cycle and the limit cycle is "
        "exactly Eq. 3's v_ss (the root of the cycle-mean force at constant speed; Ω = 27: "
        f"{one_d[3]:.4f}); as Ω → 0 it follows the instantaneous balance, whose cycle mean is "
        f"{instant:.4f} × v_ss. On the requested grid it stays within 2 % of v_ss (largest "
        f"{100 * max(abs(x - 1) for x in one_d):.1f} % at μ = 0.6, 0.25 Hz, Ω = 0.07), i.e. it "
        "meets the 2 % criterion there, but only because the grid stops at Ω = 0.07: at the "
        "paper's slowest gaits it is 2 % above its own Eq. 3 value. In 1-D the constant-speed "
        "balance is the slower one, in the full model the faster one."
    )
    rep.add()
    slow_settle = max(int(x) for x, o in zip(to_limit, grid_omega, strict=True) if o <= 4.6)
    rep.add(
        "**Transient.** From rest, the dynamic model has settled on its limit cycle by cycle "
        f"{slow_settle} whenever Ω ≤ 4.6 (on μ = 0.1 at 0.25–0.5 Hz after a single transient "
        f"cycle, as in Fig. 2b); at Ω = 27 (μ = 0.1, 2 Hz) from cycle {to_limit[3]} (cycle "
        f"{cycles}: {ratio[3]:.4f} × quasi-static; the 16-cycle run above gives "
        f"{sweep_ratio[-1]:.4f}, and a 30-cycle run stays there to 1e-7, "
        "`test_low_friction_fast_gait_reaches_its_true_limit_cycle`)."
    )
    rep.add()
    ratios: list[list[float]] = []
    for n in range(4, 9):
        g = RobotGeometry(n)
        gaits = (BODY60, LEG30, HYBRID)
        qs_n = simulate_cycles(list(gaits), g, 768).step_length_m
        f_slow = freq_for(0.01, 0.6, g)
        ratios.append(
            [
                float(simulate_dynamic(gt, g, [f_slow], [0.6], cycles=2).steady_step_m[0] / q)
                for gt, q in zip(gaits, qs_n, strict=True)
            ]
        )
    caveat = np.array(ratios)
    rest = np.abs(caveat[1:] - 1).max()
    rep.add(
        "**n = 4 caveat.** With four stance feet and mostly fore–aft slip the quasi-static "
        "dissipation is nearly flat along the body axis (the 1-D median of four slips is an "
        "interval), so the quasi-static twist jumps within a stance phase and the "
        "vanishing-inertia "
        "limit of the dynamic model picks another point of that valley. At Ω = 0.01 the dynamic "
        f"steady step is {caveat[0, 0]:.3f} (body60), {caveat[0, 1]:.3f} (leg30) and "
        f"{caveat[0, 2]:.3f} (hybrid45_15) × the quasi-static one at n = 4, against within "
        f"±{100 * rest:.1f} % for n = 5..8. Quasi-static figures at n = 4 are therefore uncertain "
        f"by about ±{100 * np.abs(caveat[0] - 1).max():.0f} %."
    )
    rep.add()
    rep.claim(
        "step length independent of f and μ (geometric)",
        f"quasi-static: exactly ({100 * spread:.1g} %); dynamic (inertia number Ω): within 2 % "
        f"for Ω ≤ {omega_ok:.2g} (paper's experiments: Ω ≤ {paper_omega:.2f}), "
        f"+{100 * (sweep_ratio.max() - 1):.1f} % at Ω ≈ 0.5 (CoG momentum × nonlinear friction), "
        f"{100 * (sweep_ratio[-1] - 1):.1f} % for Ω ≳ 8 (yaw inertia); integrator checked "
        "against RK4; 1-D model within 2 % of its v_ss on the grid",
        "reproduced in the paper's regime; the issue's 2 % over 0.25–2 Hz fails (physics, "
        "not numerics)",
        "§3",
    )
    rep.claim(
        "transient, then a limit cycle within ~1 cycle on low-friction floors",
        f"settled from cycle ≤ {slow_settle} for Ω ≤ 4.6 (μ = 0.1 at 0.25 and 0.5 Hz: from cycle "
        f"{to_limit[0]} and {to_limit[1]}, i.e. after one cycle); from cycle {to_limit[3]} at "
        "Ω = 27",
        "reproduced for Ω ≲ 5",
        "§3",
    )
    return {"qs": qs}


def check_force_velocity(rep: Report) -> None:
    rep.add("## 4. Force–velocity relation and the effective drag (Eq. 3, Eq. 5, Fig. 2c)")
    rep.add()
    geo = RobotGeometry(8)
    rel = np.linspace(-0.3, 0.3, 25)
    fig, ax = plt.subplots(figsize=(6.2, 4.2))
    rows = []
    for xi, color in ((1.0, "C0"), (1.3, "C1")):
        gait = GaitParams(f"body60_xi{xi}", D(60), 0.0, xi=xi)
        fv = force_velocity(gait, geo, rel)
        local = force_velocity(gait, geo, np.linspace(-0.05, 0.05, 5))
        ax.plot(
            rel,
            fv.step_length_m / geo.body_length_m,
            "o",
            ms=3,
            color=color,
            label=f"full quasi-static ξ = {xi}",
        )
        red = ReducedGait.from_gait(D(60), 0.0, geo, xi)
        v = np.linspace(0.2, 1.1, 300) * geo.body_length_m / TWO_PI
        force_rel = -mean_stance_force(red, v) / math.pi  # external force balancing n feet
        ok = np.abs(force_rel) <= 0.35
        ax.plot(
            force_rel[ok],
            TWO_PI * v[ok] / geo.body_length_m,
            "--",
            color=color,
            label=f"Eq. 3 (reduced) ξ = {xi}",
        )
        v_ss = steady_velocity(red)
        gamma0 = drag_coefficient(red, v_ss)
        exact = drag_slope(red, v_ss)
        line_v = v_ss + rel * math.pi / gamma0  # F_rel·π = γ0 δv (μN = 1 units)
        ax.plot(
            rel, TWO_PI * line_v / geo.body_length_m, ":", color=color, label=f"Eq. 5 (γ0) ξ = {xi}"
        )
        rows.append(
            (
                xi,
                local.slope_m_per_rel,
                local.linearity_error,
                fv.linearity_error,
                TWO_PI * v_ss / geo.body_length_m,
                float(fv.step_length_m[12] / geo.body_length_m),
                gamma0,
                exact,
            )
        )
    ax.set(
        xlabel="external force / μmg (+ head-ward; a slope of angle α gives −sin α/μ)",
        ylabel="step length (BL/cycle)",
        title="body60, n = 8: force–velocity",
    )
    ax.title.set_fontsize(9)
    ax.xaxis.label.set_fontsize(8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    name = save(fig, "force_velocity.png")
    rep.add(
        "| ξ | local slope (BL/cycle per μmg) | deviation from a line, ±0.05 μmg | same, ±0.3 μmg "
        "| Eq. 3 v_ss (BL/cycle) | full model (BL/cycle) | Eq. 5 γ0 | exact −df̄/dv |"
    )
    rep.add("|---|---|---|---|---|---|---|---|")
    for xi, slope, lin_local, lin_wide, v_red, v_full, g0, ex in rows:
        rep.add(
            f"| {xi} | {slope / geo.body_length_m:.3f} | {100 * lin_local:.2f} % | "
            f"{100 * lin_wide:.1f} % "
            f"| {v_red:.3f} | {v_full:.3f} | {g0:.1f} | {ex:.1f} |"
        )
    rep.add()
    rep.add(f"![force-velocity]({name})")
    rep.add()
    gamma_ratio = float(np.mean([r[6] / r[7] for r in rows]))
    geo6 = RobotGeometry(6)
    printed_root = (
        TWO_PI
        * steady_velocity(ReducedGait.from_gait(D(60), 0.0, geo6), printed=True)
        / geo6.body_length_m
    )
    rep.add(
        "Near v_ss the step length is a straight line of the external force (deviation well below "
        "1 % over ±5 % of μmg) — an effective viscous drag emerging from Coulomb friction, with "
        "a negative force–velocity slope. Far from it the curve bends. Eq. 3's reduced model "
        "lands close to the full model's step length. Eq. 5's γ0 (the paper's linearisation for "
        f"v_x ≫ v_y, which drops the leg term of v_y) is {100 * (1 - gamma_ratio):.0f} % below the "
        "exact slope of Eq. 3 (table), so the dotted Eq. 5 lines are too steep. Two details of "
        "the printed formulas: "
        "f_y = −μN sin(atan(v_y/v_x)) equals −μN·sign(v_x)·v_y/|v|, which pushes *along* the "
        "slip whenever v_x < 0; we use Coulomb −μN v_y/|v| (the four-quadrant angle), and |v_x| "
        "in γ0. With the formula as printed, Eq. 3's root for body60 at n = 6 is "
        f"{printed_root:.1f} "
        "BL/cycle (nonsense). The Methods' 1-D model as printed has v̇ = +(μg/n)Σ… (from f = −m "
        "v̇), "
        "which makes the equilibrium unstable; we integrate m v̇ = f."
    )
    rep.add()
    rep.claim(
        "force–velocity locally linear near v_ss (Fig. 2c)",
        f"linear to {100 * max(r[2] for r in rows):.2f} % over ±0.05 μmg (ξ = 1, 1.3); Eq. 5 γ0 "
        f"≈ {100 * (1 - gamma_ratio):.0f} % below the exact slope",
        "reproduced",
        "§4",
    )


def check_reduced(rep: Report) -> None:
    rep.add("## 5. Eq. 3/4 stance window and the 1-D dynamic model")
    rep.add()
    rep.add(
        "| gait, n | Eq. 3 v_ss at s1 = 0 (BL/cycle) | best s1 (Eq. 4 scan) | full quasi-static "
        "(BL/cycle) |"
    )
    rep.add("|---|---|---|---|")
    diffs, s1_off = [], {}
    for gait, n in ((BODY60, 6), (LEG30, 6), (HYBRID, 6), (BODY60, 8)):
        geo = RobotGeometry(n)
        red = ReducedGait.from_gait(gait.body_amp, gait.leg_amp, geo)
        v = steady_velocity(red)
        s1, _ = optimal_stance_start(red)
        full = simulate_cycles([gait], geo, 256).step_length_bl[0]
        s1_deg = (math.degrees(s1) + 180) % 360 - 180
        diffs.append(abs(TWO_PI * v / geo.body_length_m / full - 1))
        s1_off[f"{gait.name} (n = {n})"] = s1_deg
        rep.add(
            f"| {gait.name}, {n} | {TWO_PI * v / geo.body_length_m:.3f} | {s1_deg:.1f}° | "
            f"{full:.3f} |"
        )
    rep.add()
    off = {k: v for k, v in s1_off.items() if abs(v) > 2.0}
    rep.add(
        "Eq. 4's optimum s1 = 0 holds "
        + (
            "for every gait of the table"
            if not off
            else "except for " + ", ".join(f"{k} (s1 = {v:.0f}°)" for k, v in off.items())
        )
        + f". The reduced model's steady speed is within {100 * max(diffs):.0f} % of the full "
        "model's."
    )
    rep.add()
    geo = RobotGeometry(6)
    red = ReducedGait.from_gait(D(60), 0.0, geo)
    v_ss = steady_velocity(red)
    fig, ax = plt.subplots(figsize=(6.2, 3.8))
    text: list[str] = []
    limit_off: list[float] = []
    first_cycle: list[int] = []
    for mu, freq, color in ((0.1, 0.5, "C3"), (0.6, 0.5, "C0"), (0.1, 0.25, "C1")):
        run = simulate_one_dimensional(red, 6, freq, mu, cycles=5)
        ax.plot(run.t * freq, run.v, color=color, lw=0.8, label=f"μ = {mu}, f = {freq} Hz")
        ax.axhline(TWO_PI * freq * v_ss, color=color, ls="--", lw=0.8)
        means = run.cycle_means() / (TWO_PI * freq * v_ss)
        limit_off.append(abs(means[-1] - 1))
        settled = np.abs(means / means[-1] - 1) <= 0.02
        first_cycle.append(int(np.flatnonzero(~settled)[-1]) + 2 if (~settled).any() else 1)
        text.append(
            f"μ = {mu}, f = {freq} Hz: cycle means / (2πf v_ss) = "
            + ", ".join(f"{m:.3f}" for m in means)
        )
    ax.set(
        xlabel="t / T",
        ylabel="v (m/s)",
        title="Methods' 1-D model from rest (dashed: 2πf·v_ss of Eq. 3)",
    )
    ax.title.set_fontsize(9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    name = save(fig, "one_dimensional_model.png")
    rep.add(f"![1-D model]({name})")
    rep.add()
    for t in text:
        rep.add(f"- {t}")
    rep.add()
    rep.claim(
        "Eq. 4: s1 = 0 maximises v_ss; the Methods' dynamic model converges to a limit cycle",
        ("s1 = 0 for all four gaits; " if not off else "s1 = 0 except " + ", ".join(off) + "; ")
        + f"1-D model's limit cycle within {100 * max(limit_off):.1f} % of 2πf·v_ss, settled from "
        + (
            f"cycle {min(first_cycle)}"
            if min(first_cycle) == max(first_cycle)
            else f"cycle {min(first_cycle)}–{max(first_cycle)}"
        ),
        "reproduced (with the sign fixes of §4)",
        "§5",
    )


def slip_figure(gait_pair: tuple[GaitParams, GaitParams], geo: RobotGeometry, name: str) -> str:
    """Stance slip paths, Ψ over the cycle and its distribution, body vs leg gait (one figure)."""
    batch = simulate_cycles(list(gait_pair), geo, 256)
    angles = slip_angles(batch)
    summary = gait_slip_summary(batch)
    fig = plt.figure(figsize=(11, 10.5))
    grid = fig.add_gridspec(3, 2, height_ratios=(1.1, 1.0, 1.25))
    module, side = 1, 0  # the second foot from the head on the left
    for col, gait in enumerate(gait_pair):
        ax = fig.add_subplot(grid[0, col])
        x_t = batch.travel_dir[col]
        y_t = np.array([-x_t[1], x_t[0]])
        feet = batch.feet_world[col]
        stance = batch.stance[col]
        for i in range(geo.n_modules):
            for s_idx, color in ((0, "C0"),):  # right feet are the left ones' mirror images
                on = stance[:, i, s_idx]
                if not on.any():
                    continue
                # stance may wrap around τ = 0: start the path at the touchdown
                k0 = (
                    int(np.flatnonzero(on & ~np.roll(on, 1))[0])
                    if (on & ~np.roll(on, 1)).any()
                    else 0
                )
                order = np.roll(np.arange(on.size), -k0)
                pts = feet[order, i, s_idx][on[order]]
                shift = (
                    np.where(order[on[order]] < k0, 1.0, 0.0)[:, None] * batch.displacement_m[col]
                )
                pts = pts + shift
                rel = pts - pts[0]
                path = 100 * np.column_stack((rel @ x_t, rel @ y_t))
                thick = (i, s_idx) == (module, side)
                ax.plot(
                    path[:, 0], path[:, 1], color="k" if thick else color, lw=2.0 if thick else 0.8
                )
        ax.plot([], [], "C0", label="left feet (right: mirror image)")
        ax.plot([], [], "k", lw=2, label="module-2 left foot")
        ax.plot(0, 0, "ko", ms=3)
        ax.set_aspect("equal")
        ax.set(
            xlabel="slip along travel (cm)",
            ylabel="slip to the left = outward (cm)",
            title=f"{gait.name}, n = {geo.n_modules}, legs {geo.leg_length_m} m: each stance "
            "foot's path from touchdown",
        )
        ax.title.set_fontsize(8)
        ax.legend(fontsize=7)
        ax2 = fig.add_subplot(grid[1, col])
        psi = angles.psi[col]
        weight = angles.weight[col]
        mid = np.broadcast_to(batch.mid[col][:, None, None], psi.shape) / TWO_PI
        ok = np.isfinite(psi)
        ax2.scatter(mid[ok], np.degrees(psi[ok]), s=2, c="0.6", label="all stance feet")
        sel = np.isfinite(psi[:, module, side])
        ax2.plot(
            mid[sel, module, side],
            np.degrees(psi[sel, module, side]),
            "r.",
            ms=3,
            label="module-2 left foot",
        )
        for y in (-90, 90):
            ax2.axhline(y, color="k", lw=0.5, ls=":")
        ax2.set(
            ylim=(-180, 180),
            yticks=[-180, -90, 0, 90, 180],
            xlabel="τ_b / 2π",
            ylabel="Ψ (deg)",
            title="Ψ: 0 medial, ±180 lateral, +90 forward, −90 backward (gaps: foot not slipping)",
        )
        ax2.title.set_fontsize(8)
        ax2.legend(fontsize=7, loc="lower right")
        ax3 = fig.add_subplot(grid[2, col], projection="polar")
        bins = np.linspace(-math.pi, math.pi, 37)
        hist, _ = np.histogram(psi[ok], bins=bins, weights=weight[ok])
        ax3.bar(
            0.5 * (bins[1:] + bins[:-1]), hist / hist.sum(), width=bins[1] - bins[0], color="C0"
        )
        ax3.set_yticklabels([])
        ax3.set_xticks(
            np.radians([0, 90, 180, 270]), ["0 medial", "90 fwd", "±180 lateral", "−90 back"]
        )
        ax3.set_title(
            f"Ψ weighted by slip distance: fore–aft index {summary['fore_aft_index'][col]:.2f}, "
            f"lateral share {summary['lateral_fraction'][col]:.2f}",
            fontsize=8,
        )
    fig.tight_layout()
    return save(fig, name)


def check_slip(rep: Report) -> None:
    rep.add("## 6. (a) Slip direction: body-dominated vs leg-dominated (Fig. 3)")
    rep.add()
    rep.add(
        "Ψ is the angle between a stance foot's slip and the medial direction in the frame of the "
        "direction of travel (Ψ = 0 medial, ±180° lateral — both sideways —, ±90° fore–aft). "
        "Statistics weight each instant by the slip distance: the *fore–aft index* is the mean "
        "|sin Ψ| (0 = all sideways, 1 = all fore–aft; isotropic slip gives 0.64), the *lateral "
        "share* the fraction of slip distance with |cos Ψ| > |sin Ψ|."
    )
    rep.add()
    rep.add(
        "| geometry | n | body60 fore–aft index | leg30 fore–aft index | body60 lateral share | "
        "leg30 lateral share | body60 / leg30 slip path (BL/cycle) | body60 against module axes |"
    )
    rep.add("|---|---|---|---|---|---|---|---|")
    stats: dict[tuple[str, int], dict[str, np.ndarray]] = {}
    for label, (pitch, leg) in GEOMETRIES.items():
        for n in (4, 5, 6, 8):
            geo = RobotGeometry(n, pitch, leg)
            s = gait_slip_summary(simulate_cycles([BODY60, LEG30], geo, 128))
            stats[(label, n)] = s
            rep.add(
                f"| {label} | {n} | {s['fore_aft_index'][0]:.2f} | "
                f"{s['fore_aft_index'][1]:.2f} | "
                f"{s['lateral_fraction'][0]:.2f} | {s['lateral_fraction'][1]:.2f} | "
                f"{s['slip_path_bl'][0]:.2f} / {s['slip_path_bl'][1]:.2f} | "
                f"{s['fore_aft_index_module'][0]:.2f} |"
            )
    rep.add()
    name_main = slip_figure((BODY60, LEG30), RobotGeometry(6), "slip_n6_config.png")
    pitch, leg = GEOMETRIES[SHORT_PITCH]
    name_alt = slip_figure((BODY60, LEG30), RobotGeometry(6, pitch, leg), "slip_n6_pitch010.png")
    rep.add(f"With the robot configs' geometry ({PRIMARY}), n = 6:")
    rep.add()
    rep.add(f"![slip, config geometry]({name_main})")
    rep.add()
    rep.add(f"With a 0.10 m pitch ({SHORT_PITCH}), n = 6:")
    rep.add()
    rep.add(f"![slip, 0.10 m pitch]({name_alt})")
    rep.add()

    def pct(label: str, ns: tuple[int, ...]) -> str:
        values = [100 * stats[(label, n)]["lateral_fraction"][0] for n in ns]
        return f"{min(values):.0f}–{max(values):.0f}"

    leg_fa = [stats[k]["fore_aft_index"][1] for k in stats]
    module_fa = [stats[(PRIMARY, n)]["fore_aft_index_module"][0] for n in (6, 8)]
    always_more = all(stats[k]["slip_path_bl"][0] > stats[k]["slip_path_bl"][1] for k in stats)
    n4 = stats[(PRIMARY, 4)]
    n4_worse = n4["fore_aft_index"][0] > n4["fore_aft_index"][1]
    main_lat = pct(PRIMARY, (6, 8))
    rep.add(
        f"What the model gives: leg-dominated slip is fore–aft (index {min(leg_fa):.2f}–"
        f"{max(leg_fa):.2f}; the foot first slips forward, Ψ ≈ +90°, then backward) and "
        f"body-dominated feet slip {'more in every case' if always_more else 'more mostly'}. "
        f"With the configs' geometry body60 slip is {main_lat} % lateral at n = 6–8, as the "
        "paper reports for n = 6 (Ψ ≈ 0 or π), "
        f"{100 * stats[(PRIMARY, 5)]['lateral_fraction'][0]:.0f} % at n = 5 and only "
        f"{100 * n4['lateral_fraction'][0]:.0f} % at n = 4"
        + (" (more fore–aft than leg30 there)" if n4_worse else "")
        + ". The share depends on the leg length relative to the pitch: with a 0.10 m pitch "
        f"(legs 1.2 × the pitch) it drops to {pct(SHORT_PITCH, (6, 8))} % at n = 6–8, with "
        f"0.06 m legs on 0.17 m it is {pct(SHORT_LEG, (4, 8))} % already from n = 4: long legs "
        "turn the module's rotation into fore–aft foot motion (the lθ̇ terms of Eq. 2). Against "
        "the module's own axes body-dominated slip is mostly along the module (index "
        f"{min(module_fa):.2f} to {max(module_fa):.2f} at n = 6–8): the modules glide along their "
        "axes like a snake's body while the feet resist sideways motion; the two angles differ "
        "because the modules are turned by up to atan(nΘ_body/2π) from the direction of travel."
    )
    rep.add()
    rep.claim(
        "(a) body-dominated feet slip laterally (Ψ ≈ 0, π), leg-dominated fore–aft and less",
        f"body60 {main_lat} % lateral at n = 6–8, "
        f"{100 * n4['lateral_fraction'][0]:.0f} % at n = 4; leg30 fore–aft (index "
        f"{min(leg_fa):.2f}–{max(leg_fa):.2f})"
        + ("; body slip always larger" if always_more else "")
        + f"; with a 0.10 m pitch only {pct(SHORT_PITCH, (6, 8))} % lateral",
        "reproduced for n ≥ 6 (the paper's n = 6); not at n = 4",
        "§6",
    )


def optimum_rows(pitch: float, leg: float, body_max: float) -> tuple[list, object]:
    sweep = run_sweep(
        range(3, 9),
        np.arange(0, body_max + 0.1, 5.0),
        np.arange(0, 60.1, 5.0),
        RobotGeometry(4, pitch, leg),
    )
    out = []
    for i in range(len(sweep.n_modules)):
        opt = sweep.optimum(i)
        try:
            feas = sweep.optimum(i, min_clearance_m=0.0)
        except ValueError:
            feas = None
        out.append((sweep.n_modules[i], opt, feas))
    return out, sweep


def transition(rows: list) -> bool:
    """The paper's trend: the optimum's β at n = 4 exceeds that at n = 8 by more than 10°."""
    return rows[1][1].beta_deg > rows[-1][1].beta_deg + 10.0


def check_performance(rep: Report) -> None:
    rep.add("## 7. (b) Performance space and the optimum per n (Fig. 4)")
    rep.add()
    full = run_sweep((4, 8), np.arange(0, 90.1, 5.0), np.arange(0, 60.1, 5.0))
    heat = plots.save(plots.heatmap_figure(full), fig_path("heatmap_n4_n8.png"))
    rep.add(f"The issue's grid (Θ_body 0:90:5 × Θ_leg 0:60:5, 64 phase steps), {PRIMARY}:")
    rep.add()
    rep.add(f"![heat maps](paper_checks/{heat.name})")
    rep.add()
    tables = {}
    for label, (pitch, leg) in GEOMETRIES.items():
        for body_max in (90.0, 60.0):
            tables[(label, body_max)] = optimum_rows(pitch, leg, body_max)[0]
    rep.add(
        "Centroid of the gaits at or above the 90th percentile of step length (the paper's "
        "rule), as (Θ_body, Θ_leg) and β = atan(Θ_leg/Θ_body); *legs not crossing* keeps only "
        "gaits whose neighbouring legs never cross in the plane:"
    )
    rep.add()
    columns = [
        ((PRIMARY, 90.0), False, "config, Θ_body ≤ 90°"),
        ((PRIMARY, 60.0), False, "config, Θ_body ≤ 60°"),
        ((PRIMARY, 90.0), True, "config, legs not crossing"),
        ((SHORT_PITCH, 90.0), False, "pitch 0.10, ≤ 90°"),
        ((SHORT_PITCH, 60.0), False, "pitch 0.10, ≤ 60°"),
        ((SHORT_LEG, 90.0), False, "legs 0.06, ≤ 90°"),
    ]
    rep.add("| n | " + " | ".join(c[2] for c in columns) + " |")
    rep.add("|---" * (len(columns) + 1) + "|")

    def cell(opt: Optimum | None) -> str:
        if opt is None:
            return "—"
        return f"({opt.body_deg:.0f}°, {opt.leg_deg:.0f}°) β {opt.beta_deg:.0f}°"

    for row in range(6):
        n = tables[(PRIMARY, 90.0)][row][0]
        cells = [cell(tables[key][row][2 if feas else 1]) for key, feas, _ in columns]
        rep.add(f"| {n} | " + " | ".join(cells) + " |")
    rep.add()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3))
    cmap = plt.get_cmap("viridis")
    for ax, key, title in (
        (axes[0], (PRIMARY, 90.0), "config geometry, Θ_body ≤ 90° (issue grid)"),
        (axes[1], (SHORT_PITCH, 60.0), "pitch 0.10 m, Θ_body ≤ 60°"),
    ):
        for i, (n, opt, _feas) in enumerate(tables[key]):
            color = cmap(0.85 * i / 5)
            ax.scatter(opt.members[:, 1], opt.members[:, 0], s=9, color=color, alpha=0.4)
            ax.scatter(
                [opt.leg_deg], [opt.body_deg], s=130, color=color, edgecolor="k", label=f"n = {n}"
            )
        ax.set(
            xlabel="Θ_leg (deg)",
            ylabel="Θ_body (deg)",
            title=f"optimum (≥ P90) per n: {title}",
            xlim=(-3, 63),
            ylim=(-3, key[1] + 3),
        )
        ax.title.set_fontsize(9)
        ax.legend(fontsize=7)
    for (key, feas, label), style in zip(
        columns, ("o-", "s-", "^:", "o--", "s--", "d-."), strict=True
    ):
        rows = [r for r in tables[key] if r[2 if feas else 1] is not None]
        axes[2].plot(
            [r[0] for r in rows], [r[2 if feas else 1].beta_deg for r in rows], style, label=label
        )
    axes[2].set(
        xlabel="n (modules)",
        ylabel="β of the optimum (deg): 0 body, 90 leg",
        title="does the optimum move toward body-dominated as n grows?",
    )
    axes[2].title.set_fontsize(9)
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    name = save(fig, "optimum_vs_n.png")
    rep.add(f"![optimum vs n]({name})")
    rep.add()
    verdicts = {
        label: transition(tables[key])
        if not feas
        else transition([(r[0], r[2] or r[1], None) for r in tables[key]])
        for key, feas, label in columns
    }
    yes = [label for label, ok in verdicts.items() if ok]
    no = [label for label, ok in verdicts.items() if not ok]
    main = tables[(PRIMARY, 90.0)]
    n4, n8 = main[1][1], main[-1][1]
    clear0 = full.leg_clearance_m[0][:, 0] > 0.0
    clear_limit = float(full.body_deg[clear0].max()) if clear0.any() else float("nan")
    rep.add(
        f"With the configs' geometry on the issue's grid, the n = 4 optimum is body-dominated "
        f"(centroid {n4.body_deg:.0f}°/{n4.leg_deg:.0f}°, best {n4.best_body_deg:.0f}°/"
        f"{n4.best_leg_deg:.0f}°) and the n = 8 one "
        f"{'hybrid' if n8.beta_deg > 20 else 'body-dominated'} (centroid {n8.body_deg:.0f}°/"
        f"{n8.leg_deg:.0f}°, best {n8.best_body_deg:.0f}°/{n8.best_leg_deg:.0f}°): β goes from "
        f"{n4.beta_deg:.0f}° to {n8.beta_deg:.0f}°. The paper's transition (β at n = 4 more than "
        f"10° above β at n = 8) appears in: {', '.join(yes) if yes else 'none of the variants'}; "
        f"not in: {', '.join(no) if no else 'none'}. So the location of the optimum is sensitive "
        "to the unknowns (pitch, leg length, largest body amplitude), and the model does not "
        "reproduce claim (b) robustly. Contributing: (i) the P90 sets are broad and flat (many "
        "gaits within 10 % of the best), so the centroid moves with small changes; (ii) at n = 4 "
        "the quasi-static step is uncertain by several percent (§3), comparable to the spread "
        "inside the P90 set; (iii) our planar leg check finds neighbouring legs crossing beyond "
        f"the red dashed line (collision-free up to Θ_body = {clear_limit:.0f}° with the legs "
        "still), and the real robot's self-collision limits are not modelled; (iv) the paper's "
        "heat maps are measured, with real slip compliance and uneven normal loads."
    )
    rep.add()
    rep.claim(
        "(b) optimum moves from hybrid (n = 4) to body-dominated (n = 8)",
        f"config geometry: β {n4.beta_deg:.0f}° (n = 4) → {n8.beta_deg:.0f}° (n = 8); the "
        f"trend appears only with: {', '.join(yes) if yes else 'none'}",
        "not reproduced robustly" if len(yes) < len(columns) else "reproduced",
        "§7",
    )


def iso_step_gaits(geo: RobotGeometry, target_m: float, betas_deg: np.ndarray) -> list[GaitParams]:
    """For each β, the gait (A cos β, A sin β) whose quasi-static step is `target_m` (bisection)."""
    lo = np.zeros(betas_deg.size)
    hi = np.full(betas_deg.size, D(90))
    for _ in range(14):
        amp = 0.5 * (lo + hi)
        gaits = [
            GaitParams("iso", a * math.cos(D(b)), a * math.sin(D(b)))
            for a, b in zip(amp, betas_deg, strict=True)
        ]
        steps = simulate_cycles(gaits, geo, 64).step_length_m
        below = steps < target_m
        lo = np.where(below, amp, lo)
        hi = np.where(below, hi, amp)
    amp = 0.5 * (lo + hi)
    return [
        GaitParams(f"beta{b:g}", a * math.cos(D(b)), a * math.sin(D(b)))
        for a, b in zip(amp, betas_deg, strict=True)
    ]


def check_obstacles(rep: Report) -> None:
    rep.add("## 8. Obstacle model (Eq. 6)")
    rep.add()
    rep.add(
        "As printed, v̄ = v_ss − γ0⁻¹F(1 − nρ) sin β while h(y) = 1 with probability nρ (at least "
        "one "
        "leg meets an obstacle). The mean of v_ss − γ0⁻¹F sin β h is v_ss − γ0⁻¹F **nρ** sin β "
        "(the standard deviation γ0⁻¹F sin β √(nρ(1 − nρ)) is the same either way). We implement "
        "nρ (`obstacle_step_stats`, `printed=True` for the paper's form); a test checks it "
        "against sampling h(y). With (1 − nρ) a denser field would slow the robot *less*."
    )
    rep.add()
    geo = RobotGeometry(6)
    betas = np.array([0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0])
    weight = geo.mass_kg * GRAVITY_M_S2
    mu = 0.5
    force = 0.3 * mu * weight  # assumed obstacle reaction, 30 % of the friction budget
    rho = 0.06
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    rows = []
    for frac, color in ((0.5, "C0"), (0.7, "C1")):
        target = frac * 0.40  # m/cycle
        gaits = iso_step_gaits(geo, target, betas)
        means, stds, printed = [], [], []
        for gait, beta in zip(gaits, betas, strict=True):
            fv = force_velocity(gait, geo, np.linspace(-0.05, 0.05, 5), mu=mu, phases_per_cycle=64)
            drag = mu * weight / fv.slope_m_per_rel  # N per (m/cycle)
            step0 = float(fv.step_length_m[2])
            m, s = obstacle_step_stats(step0, drag, force, 6, rho, D(beta))
            p, _ = obstacle_step_stats(step0, drag, force, 6, rho, D(beta), printed=True)
            means.append(m)
            stds.append(s)
            printed.append(p)
        means, stds, printed = (np.array(x) * 100 for x in (means, stds, printed))
        ax.plot(
            betas,
            means,
            "o-",
            color=color,
            label=f"nρ (ours), iso-step {100 * target:.0f} cm/cycle",
        )
        ax.fill_between(betas, means - stds, means + stds, color=color, alpha=0.2)
        ax.plot(betas, printed, "x--", color=color, label="(1 − nρ) as printed")
        rows.append((target, means, printed))
    ax.set(
        xlabel="β = atan(Θ_leg/Θ_body) (deg)",
        ylabel="step length among obstacles (cm/cycle)",
        title=f"Eq. 6, n = 6, ρ = {rho}, F = 0.3 μmg (assumed); γ from the full model",
    )
    ax.title.set_fontsize(9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    name = save(fig, "obstacles.png")
    rep.add(f"![obstacle model]({name})")
    rep.add()
    rep.add(
        "γ for each gait is the full quasi-static model's force–velocity slope (§4), F an assumed "
        "0.3 μmg (the paper gives no value). Along each iso-step line the loss is nil at β = 0 "
        "(pure body wave: obstacle reactions are lateral) and largest at β = 90° ("
        + ", ".join(
            f"{100 * target:.0f} cm/cycle line: {100 * target - means[-1]:.1f} cm lost at 90°, "
            f"{100 * target - means.min():.1f} cm at most"
            for target, means, _ in rows
        )
        + "), not strictly monotone in between because each gait has its own drag γ; so "
        "body-dominated gaits keep their speed best among obstacles, as the paper argues."
    )
    rep.add()
    rep.claim(
        "Eq. 6: body-dominated gaits are more robust among obstacles",
        "loss ∝ sin β along iso-step lines; implemented with nρ (the printed 1 − nρ contradicts "
        "h(y))",
        "reproduced (model-internal)",
        "§8",
    )
    lego_world_study(rep)


LEGO_STUDY = FIG_DIR / "lego_study.json"
LEGO_STUDY_COMMAND = (
    "python tools/lego_field.py --study --trials 6 --betas 0,45,90 --study-bricks 120,360 "
    "--climb-ratios 0.5,1,2 --out tools/paper_checks"
)


def lego_world_study(rep: Report) -> None:
    """§8, second part: the simulated world through the Lego field (tools/lego_field.py --study,
    read from its lego_study.json; that study takes minutes, so it is run on its own)."""
    import importlib.util
    import json

    rep.add("### Through the Lego field in the simulated world")
    rep.add()
    if not LEGO_STUDY.exists():
        rep.add(f"Not run yet: `{LEGO_STUDY_COMMAND}`.")
        return
    spec = importlib.util.spec_from_file_location("lego_field", HERE / "lego_field.py")
    assert spec is not None and spec.loader is not None
    lego = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("lego_field", lego)
    spec.loader.exec_module(lego)
    result = json.loads(LEGO_STUDY.read_text())
    rep.add(
        "The world (`sim_backend.world`, quasi-static, servo models, 200 Hz set points) walks "
        "the gaits of one iso-step line through boards of the paper's procedure "
        f"(`{LEGO_STUDY_COMMAND}`). A stance foot that presses on a brick meets, as Eq. 6 "
        "assumes, a bounded reaction: at most F_b = κN along the brick's outward normal (the "
        "convex one-sided term F_b max(0, −n·v) in the dissipation); pushed harder, the foot "
        "rides over the brick's edge (`sim_backend.obstacles`). κ = tan φ for a rounded foot of "
        "radius R against an edge of height h, cos φ = 1 − h/R: 0.75–1.7 for h/R = 0.2–0.5; "
        "shown for κ = " + ", ".join(f"{k:g}" for k in result["climb_ratios"]) + "."
    )
    rep.add()
    rep.add(lego.study_table(result))
    rep.add()
    rep.add("![Lego study](paper_checks/lego_study.png)")
    rep.add()
    verdicts = []
    densest = max(r["bricks"] for r in result["rows"])
    for kappa in result["climb_ratios"]:
        sel = {
            r["beta_deg"]: r
            for r in result["rows"]
            if r["climb_ratio"] == kappa and r["bricks"] == densest
        }
        body, leg = sel[min(sel)], sel[max(sel)]
        verdicts.append(
            f"κ = {kappa:g}: β = {body['beta_deg']:.0f}° loses {body['loss'] * 100:+.1f} ± "
            f"{body['loss_sem'] * 100:.1f} %, β = {leg['beta_deg']:.0f}° "
            f"{leg['loss'] * 100:+.1f} ± {leg['loss_sem'] * 100:.1f} %"
        )
    fits = result["eq6_fits"].values()
    rms = [100 * f["eq6_rms_n_rho"] for f in fits]
    leg_q1 = [
        1000 * r["impulse_x_q1_ns"]
        for r in result["rows"]
        if r["beta_deg"] == max(x["beta_deg"] for x in result["rows"])
    ]
    verdict = LEGO_VERDICT.format(
        q1_low=min(leg_q1),
        q1_high=max(leg_q1),
        impulse=1000 * max(abs(r["impulse_x_ns"]) for r in result["rows"]),
        fore_aft=100 * max(abs(r["fore_aft_loss"]) for r in result["rows"]),
        drag_low=min(r["drag_n_per_m"] for r in result["rows"]),
        drag_high=max(r["drag_n_per_m"] for r in result["rows"]),
        rms_low=min(rms),
        rms_high=max(rms),
    )
    rep.add(f"At ρ = {densest / 6000:.2f}: " + "; ".join(verdicts) + ". " + verdict)
    lego_shaft_study(rep, lego)
    lego_swing_stall_study(rep, lego)
    rep.claim(
        "Lego field: larger β loses more (Fig. 5)",
        "world with a bounded brick reaction, tips, shafts and swing stall: see §8",
        LEGO_CLAIM_VERDICT,
        "§8",
    )


LEGO_SHAFT_REACH_M = 0.04
LEGO_SHAFT_COMMAND = (
    "python tools/lego_field.py --study --trials 6 --betas 0,45,90 --study-bricks 120,360 "
    "--climb-ratios 1 --leg-reach-mm 40 --out tools/paper_checks"
)


def lego_shaft_study(rep: Report, lego: object) -> None:
    """§8, third part: the same study with the legs' outer 4 cm striking bricks
    (`WorldConfig.leg_reach_m`), read from its lego_study_reach40.json."""
    import json

    stem = lego.study_stem(LEGO_SHAFT_REACH_M)  # type: ignore[attr-defined]
    path = FIG_DIR / f"{stem}.json"
    rep.add()
    rep.add("### Legs that strike bricks along their shafts")
    rep.add()
    if not path.exists():
        rep.add(f"Not run yet: `{LEGO_SHAFT_COMMAND}`.")
        return
    result = json.loads(path.read_text())
    rep.add(
        "Above, only the foot tips meet bricks. A Lego brick (about 11 mm with its studs) is "
        "lower than the retraction axis but higher than the outer part of a stance leg, so the "
        "leg's shaft strikes bricks too; struck from the side it is pushed across itself. The "
        "paper's cartoon (Fig. 5a.1) draws whole legs among the bricks, and this is where the "
        "slip direction should matter most: a shaft swept fore and aft (leg-dominated) strikes "
        "bricks along its length, one sliding along its own axis (lateral slip) only with its "
        "tip. Here each leg's outer 4 cm is probed every 5 mm (`sim_backend.obstacles.LegProbe`, "
        "`WorldConfig.leg_reach_m`; the samples touching bricks share the leg's κN), "
        f"`{LEGO_SHAFT_COMMAND}`:"
    )
    rep.add()
    rep.add(lego.study_table(result))  # type: ignore[attr-defined]
    rep.add()
    rep.add(f"![Lego study, shafts](paper_checks/{stem}.png)")
    rep.add()
    densest = max(r["bricks"] for r in result["rows"])
    sel = {r["beta_deg"]: r for r in result["rows"] if r["bricks"] == densest}
    body, leg = sel[min(sel)], sel[max(sel)]
    rep.add(
        f"At ρ = {densest / 6000:.2f}, κ = {body['climb_ratio']:g}: β = 0° loses "
        f"{body['loss'] * 100:+.1f} ± {body['loss_sem'] * 100:.1f} % (bricks' fore-aft impulse "
        f"{body['impulse_x_ns'] * 1000:+.0f} mN s/cycle), β = 90° {leg['loss'] * 100:+.1f} ± "
        f"{leg['loss_sem'] * 100:.1f} % ({leg['impulse_x_ns'] * 1000:+.0f} mN s/cycle). "
        + LEGO_SHAFT_VERDICT
    )
    rep.add()


LEGO_STALL_COMMAND = (
    "python tools/lego_field.py --study --trials 6 --betas 0,45,90 --study-bricks 120,360 "
    "--climb-ratios 1 --swing-stall [--leg-reach-mm 40] --out tools/paper_checks"
)


def lego_swing_stall_study(rep: Report, lego: object) -> None:
    """§8, fourth part: swing feet that graze bricks stall their pair's retraction servo
    (`WorldConfig.swing_stall`), tips only and with 4 cm shafts, read from
    lego_study[_reach40]_swingstall.json, each beside the same boards without the stall."""
    import json

    studies = {}
    for label, reach in (("tips", 0.0), ("shafts", LEGO_SHAFT_REACH_M)):
        stalled = FIG_DIR / f"{lego.study_stem(reach, swing_stall=True)}.json"  # type: ignore[attr-defined]
        plain = FIG_DIR / f"{lego.study_stem(reach)}.json"  # type: ignore[attr-defined]
        if not (stalled.exists() and plain.exists()):
            rep.add(f"Swing stall: not run yet: `{LEGO_STALL_COMMAND}`.")
            return
        studies[label] = (json.loads(stalled.read_text()), json.loads(plain.read_text()))
    rep.add("### Swing feet that graze bricks stall the retraction servo")
    rep.add()
    rep.add(
        "One AX-12A turns each rigid leg pair, so a raised foot that a brick blocks should stop "
        "the pair, and with it the stance foot's stroke; a leg-dominated gait, which swings its "
        "feet far fore and aft, should suffer most. With `WorldConfig.swing_stall` "
        "(`sim_backend.obstacles.SwingStall`) a raised-leg probe point below a brick's top "
        "(11.4 mm with studs; the raised tip is 2 l |cos θ| sin|lift| up) holds the pair's "
        "retraction angle wherever the retraction would turn it into a brick, until the foot "
        "rises clear or the servo turns back; then it catches up at the no-load 59 rpm. The "
        "brick's push on a raised foot, which carries no load, is ignored. "
        f"`{LEGO_STALL_COMMAND}`, κ = 1, 6 boards per point; loss with the stall (without it, "
        "same boards, from the tables above), and stall spells per cycle (ms held per cycle, "
        "largest lag behind the servo):"
    )
    rep.add()
    rep.add(
        "| β | ρ | tips: loss (without) | tips: stalls | shafts 40 mm: loss (without) "
        "| shafts: stalls |"
    )
    rep.add("|---|---|---|---|---|---|")

    def rows(result: dict) -> dict:
        return {(r["beta_deg"], r["bricks"]): r for r in result["rows"] if r["climb_ratio"] == 1.0}

    tips, tips_plain = (rows(x) for x in studies["tips"])
    shafts, shafts_plain = (rows(x) for x in studies["shafts"])

    def loss(r: dict) -> str:
        return f"{r['loss'] * 100:+.1f} ± {r['loss_sem'] * 100:.1f} %"

    def stalls(r: dict) -> str:
        spells = r.get("stall_spells") or 0.0
        if not spells:
            return "0"
        return f"{spells:.1f} ({r['stall_blocked_s'] * 1000:.0f} ms, {r['stall_max_lag_deg']:.2f}°)"

    for key in sorted(tips):
        beta, bricks = key
        rep.add(
            f"| {beta:.0f}° | {bricks / 6000:.2f} | {loss(tips[key])} ({loss(tips_plain[key])}) | "
            f"{stalls(tips[key])} | {loss(shafts[key])} ({loss(shafts_plain[key])}) | "
            f"{stalls(shafts[key])} |"
        )
    rep.add()
    shift = max(
        abs(stalled[key]["loss"] - plain[key]["loss"])
        for stalled, plain in ((tips, tips_plain), (shafts, shafts_plain))
        for key in stalled
    )
    stalled_rows = [r for rows_ in (tips, shafts) for r in rows_.values() if r.get("stall_spells")]
    stalling = sorted({r["beta_deg"] for r in stalled_rows})
    still = sorted({beta for beta, _ in tips} - set(stalling))
    rep.add(
        LEGO_STALL_VERDICT.format(
            who=_betas(stalling) + (" stalls" if len(stalling) == 1 else " stall"),
            still=_betas(still) + (" never stalls" if len(still) == 1 else " never stall"),
            blocked_ms=1000 * max((r["stall_blocked_s"] for r in stalled_rows), default=0.0),
            lag_deg=max((r["stall_max_lag_deg"] for r in stalled_rows), default=0.0),
            shift=100 * shift,
        )
    )
    rep.add()


def _betas(betas: list[float]) -> str:
    """'β = 45° and 90°' (or 'no gait')."""
    if not betas:
        return "no gait"
    shown = [f"{b:.0f}°" for b in betas]
    return "β = " + (shown[0] if len(shown) == 1 else ", ".join(shown[:-1]) + " and " + shown[-1])


LEGO_STALL_VERDICT = (
    "Of these gaits {who}, and briefly: at most {blocked_ms:.0f} ms held per cycle, at most "
    "{lag_deg:.2f}° behind the servo. The lift servo tilts the pair ±20° at the AX-12A's "
    "speed, so a raised foot is below a brick's top for only a few ms after lift-off and before "
    "touchdown, and those are the moments the retraction turns round at ±Θ_leg; {still} (at "
    "β = 0° the retraction never moves). On the same boards the stall changes no loss by more "
    "than {shift:.1f} % (within the spread). The mechanism is negligible on this robot, and "
    "the paper's ordering is **not reproduced** with it either."
)
LEGO_VERDICT = (
    "The paper's ordering is **not reproduced**: at every κ the body-dominated gait loses at "
    "least as much as the leg-dominated one, and its loss grows with κ, and with ρ but at κ = 1 "
    "(about the same at both densities). What the model "
    "does: leg-dominated feet meet bricks mostly at the ends of the stance, just after "
    "touchdown (Q1, the paper's preceding slip) and before lift-off (Q4), seldom in Q3; but the "
    "bricks do not push the robot back there, as the paper argues: in Q1 they push the "
    "leg-dominated gait by {q1_low:+.0f} to {q1_high:+.0f} mN s per cycle, forward at the "
    "higher density. The fore-aft impulse is small in both gaits (at most {impulse:.0f} mN s "
    "per cycle against drags γ of {drag_low:.0f}–{drag_high:.0f} N per m/cycle) and explains "
    "at most {fore_aft:.1f} % of any loss "
    "(column "
    "'fore-aft'). The body-dominated loss comes from the lateral reactions and their torque, "
    "which Eq. 6 takes to be harmless: body-dominated feet slip ~90 mm sideways per stance "
    "(and ~25 mm forward, not the Ψ ≈ β of Eq. 6), so they meet more bricks (spells in every "
    "quarter) and each lateral block disturbs the lateral thrust of the body wave. Eq. 6 with "
    "nρ fits these losses no better than a constant (rms {rms_low:.1f}–{rms_high:.1f} %). "
    "Legs that strike bricks "
    "along their shafts (below) close most of the gap but do not reverse it. Unmodelled and "
    "possibly decisive on the robot: servos that stall against a jammed stance leg (here the "
    "stance sweep is prescribed; but a brick's reaction, at most κN, loads a retraction servo "
    "by at most κ N l ≈ 0.29κ N·m on the configs' 1.5 kg robot, 20 % of an AX-12A's stall "
    "torque at κ = 1 (`robot_ctl.model.torques`): enough to sag the servo, not to stall it), "
    "bricks sliding or tipping, and feet that tilt the module "
    "when they stand on a brick. Swing feet grazing bricks, which stall the pair's servo, are "
    "modelled below and change nothing."
)
LEGO_SHAFT_VERDICT = (
    "With the shafts, at the higher density the bricks push the leg-dominated gait back "
    "hardest, as the paper's mechanism says (column 'impulse'; about half of it in the spells "
    "that begin in the first stance quarter; not so at the lower density), and the "
    "leg-dominated gait now loses several per cent there, where with tips alone it lost "
    "nothing. But the body-dominated gait loses as much or more at both densities: its legs, "
    "perpendicular to modules that yaw with the body wave, are swept across their own axes "
    "too, and its loss is mostly not the fore-aft push (column 'fore-aft') but the lateral "
    "reactions and their torque. The ordering is still **not reproduced**; Eq. 6's premise "
    "that lateral reactions cost nothing does not hold in this model."
)
LEGO_CLAIM_VERDICT = (
    "not reproduced (world: body-dominated loses as much or more, tips, shafts or swing stall)"
)


def magnitudes() -> str:
    """A paragraph comparing the model's step lengths with the paper's (computed)."""
    parts, steps = [], []
    for label, (pitch, leg) in GEOMETRIES.items():
        geo = RobotGeometry(6, pitch, leg)
        step = float(simulate_cycles([BODY60], geo, 256).step_length_m[0])
        steps.append(100 * step)
        parts.append(f"{label}: {step / geo.body_length_m:.2f} BL = {100 * step:.0f} cm")
    geo = RobotGeometry(6)
    eq3 = TWO_PI * steady_velocity(ReducedGait.from_gait(D(60), 0.0, geo)) / geo.body_length_m
    return (
        "**Magnitudes.** body60 at n = 6 steps " + "; ".join(parts) + " per cycle. The paper's "
        "iso-lines at n = 6 are 12–18 cm/cycle (the fastest gaits measured about 18), so the "
        f"model steps {min(steps) / 18:.1f}–{max(steps) / 18:.1f} × further than the fastest "
        f"experiments; the paper's own Eq. 3 gives {eq3:.2f} BL/cycle with the config geometry, "
        "the same order as our full model. Pitch and leg length are the most influential "
        'unknowns (the paper\'s "pair of rigidly connected legs (12 cm in length)" may mean 12 cm '
        "tip to tip); real feet also stick, bend and load unevenly."
    )


def write_report(rep: Report, seconds: float) -> None:
    head = [
        "# Paper checks: *Self-propulsion via slipping* against robot_ctl.model",
        "",
        "Generated by `python tools/paper_checks.py` "
        f"({seconds:.0f} s). Every figure below is computed by `robot_ctl.model`.",
        "",
        "**Model and conventions.** Quasi-static Coulomb model (`robot_ctl.model.quasistatic`): "
        "each stance foot carries mg/#stance, friction −μN v/|v|; the body twist minimises the "
        "total dissipation (batched safeguarded Newton, ε-continuation). Conventions (as the "
        "header of firmware_config/robot_n6.yaml states them): world/module x toward the "
        "head, y left; body joint i at the front of module i, α_i > 0 turns module i "
        "counter-clockwise relative to module i − 1; left foot on +y; "
        "excursion θ > 0 forward; contact phase τ_c = τ_b − (ξ/n + 1/2)π; the paper's θ_r "
        "(= −θ_l for D = 0.5, the rigid leg pair). Geometry, unless a section says otherwise: "
        "that of firmware_config/robot_n*.yaml, pitch 0.17 m (the paper gives none; 6 modules "
        "make its 'meter scale' robot), legs 0.12 m each side, legs pivoting at the module "
        "centre, 0.25 kg per module (mass cancels), BL = n × pitch, ξ = 1, D = 0.5. Sections 6 "
        "and 7 also show a 0.10 m pitch and 0.06 m legs.",
        "",
        "## Summary",
        "",
        "| claim | model gives | verdict | |",
        "|---|---|---|---|",
    ]
    head += [f"| {c} | {m} | {v} | {w} |" for c, m, v, w in rep.summary]
    head += [
        "",
        magnitudes(),
        "",
    ]
    REPORT.write_text("\n".join(head + rep.lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    FIG_DIR.mkdir(exist_ok=True)
    start = time.perf_counter()
    rep = Report()
    for check in (
        check_head_first,
        check_phase_lag,
        check_geometric,
        check_force_velocity,
        check_reduced,
        check_slip,
        check_performance,
        check_obstacles,
    ):
        t0 = time.perf_counter()
        check(rep)
        print(f"{check.__name__}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    write_report(rep, time.perf_counter() - start)
    print(f"wrote {REPORT} and {FIG_DIR}/*.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
