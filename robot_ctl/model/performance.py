"""The performance space (paper Fig. 4): quasi-static step length over Θ_body × Θ_leg for several n,
and the optimum per n by the paper's rule (the gaits above the 90th percentile of step length).

Every gait of a grid for one n is solved in a few batched calls (`simulate_cycles`), so a 19 × 13
grid at 64 phases per cycle takes about a second per n.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_ctl.gait import GaitParams
from robot_ctl.hal.units import STALL_TORQUE_NM
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.kinematics import leg_clearance
from robot_ctl.model.quasistatic import DEFAULT_PHASES_PER_CYCLE, simulate_cycles
from robot_ctl.model.slip import gait_slip_summary
from robot_ctl.model.torques import peak_torques

OPTIMUM_PERCENTILE = 90.0
DEFAULT_CHUNK = 64
ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class Optimum:
    """The optimum of one n: the gaits whose step length is at or above the percentile threshold.

    body_deg / leg_deg: centroid of that set (deg), the paper's Fig. 4b point. best_*: the single
    fastest gait. members: (k, 2) array of (Θ_body, Θ_leg) in deg. beta_deg: atan(Θ_leg/Θ_body) of
    the centroid (0 body-dominated, 90 leg-dominated).
    """

    n_modules: int
    body_deg: float
    leg_deg: float
    beta_deg: float
    best_body_deg: float
    best_leg_deg: float
    best_step_length_m: float
    threshold_m: float
    members: np.ndarray
    feasible_only: bool

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON view."""
        return {
            "n_modules": self.n_modules,
            "centroid_body_deg": self.body_deg,
            "centroid_leg_deg": self.leg_deg,
            "centroid_beta_deg": self.beta_deg,
            "best_body_deg": self.best_body_deg,
            "best_leg_deg": self.best_leg_deg,
            "best_step_length_m": self.best_step_length_m,
            "threshold_m": self.threshold_m,
            "members": int(self.members.shape[0]),
            "feasible_only": self.feasible_only,
        }


@dataclass(frozen=True)
class SweepResult:
    """A grid sweep: arrays (N, Nb, Nl) over n_modules × body_deg × leg_deg.

    step_length_m/bl: signed step length per cycle. heading_change_deg: turn per cycle (≈ 0 for
    these symmetric gaits). leg_clearance_m: smallest distance between neighbouring same-side legs
    over the cycle (0 = legs cross, see `kinematics.leg_clearance`). fore_aft_index: slip-weighted
    mean |sin Ψ| (0 sideways … 1 fore–aft). peak_torque_nm: the largest servo torque over the
    cycle and the joints (`robot_ctl.model.torques`) on a floor of friction `mu`, with the
    geometries' masses.
    """

    n_modules: tuple[int, ...]
    body_deg: np.ndarray
    leg_deg: np.ndarray
    geometries: tuple[RobotGeometry, ...]
    phases_per_cycle: int
    freq_hz: float
    step_length_m: np.ndarray
    step_length_bl: np.ndarray
    heading_change_deg: np.ndarray
    leg_clearance_m: np.ndarray
    fore_aft_index: np.ndarray
    peak_torque_nm: np.ndarray
    mu: float

    @property
    def velocity_m_s(self) -> np.ndarray:
        """Mean speed (m/s) at the sweep's gait frequency."""
        return self.step_length_m * self.freq_hz

    def optimum(
        self,
        index: int,
        percentile: float = OPTIMUM_PERCENTILE,
        min_clearance_m: float | None = None,
    ) -> Optimum:
        """The paper's optimum of n_modules[index]: gaits at or above the `percentile`-th
        percentile of step length. With `min_clearance_m`, only gaits whose legs keep at least that
        clearance take part (the paper's performance space is bounded by self-collision)."""
        steps = self.step_length_m[index]
        ok = np.ones(steps.shape, dtype=bool)
        if min_clearance_m is not None:
            ok = self.leg_clearance_m[index] > min_clearance_m
            if not ok.any():
                raise ValueError(f"no gait keeps {min_clearance_m} m leg clearance")
        threshold = float(np.percentile(steps[ok], percentile))
        chosen = ok & (steps >= threshold)
        bi, li = np.nonzero(chosen)
        members = np.column_stack((self.body_deg[bi], self.leg_deg[li]))
        best = np.unravel_index(int(np.argmax(np.where(ok, steps, -np.inf))), steps.shape)
        body_c, leg_c = float(members[:, 0].mean()), float(members[:, 1].mean())
        return Optimum(
            n_modules=self.n_modules[index],
            body_deg=body_c,
            leg_deg=leg_c,
            beta_deg=math.degrees(math.atan2(leg_c, body_c)),
            best_body_deg=float(self.body_deg[best[0]]),
            best_leg_deg=float(self.leg_deg[best[1]]),
            best_step_length_m=float(steps[best]),
            threshold_m=threshold,
            members=members,
            feasible_only=min_clearance_m is not None,
        )


def run_sweep(
    n_modules: Sequence[int],
    body_deg: Sequence[float] | np.ndarray,
    leg_deg: Sequence[float] | np.ndarray,
    geometry: RobotGeometry | None = None,
    phases_per_cycle: int = DEFAULT_PHASES_PER_CYCLE,
    freq_hz: float = 1.0,
    xi: float = 1.0,
    chunk: int = DEFAULT_CHUNK,
    progress: ProgressCallback | None = None,
    mu: float = 0.5,
) -> SweepResult:
    """Quasi-static step length of every (n, Θ_body, Θ_leg) of the grid (angles in deg).

    `geometry` gives the module (pitch, leg length, mass per module) and is re-chained for each n;
    default `RobotGeometry` values. `progress(done, total)` is called after each chunk of gaits.
    `mu` (floor friction) scales only the servo torques.
    Raises ValueError for an empty grid, a negative amplitude or n < 2.
    """
    ns = tuple(int(n) for n in n_modules)
    body = np.asarray(body_deg, dtype=float)
    leg = np.asarray(leg_deg, dtype=float)
    if not ns or body.size == 0 or leg.size == 0:
        raise ValueError("the sweep grid is empty")
    if (body < 0).any() or (leg < 0).any():
        raise ValueError("amplitudes must be >= 0 deg")
    base = geometry or RobotGeometry(ns[0])
    grid = [(b, lg) for b in body for lg in leg]
    shape = (len(ns), body.size, leg.size)
    out = {k: np.empty(shape) for k in ("step", "bl", "turn", "clear", "fore", "torque")}
    total = len(ns) * len(grid)
    done = 0
    geometries = []
    for i, n in enumerate(ns):
        geo = base.with_modules(n)
        geometries.append(geo)
        flat: dict[str, list[np.ndarray]] = {k: [] for k in out}
        for start in range(0, len(grid), chunk):
            part = grid[start : start + chunk]
            gaits = [
                GaitParams(f"b{b:g}_l{lg:g}", math.radians(b), math.radians(lg), xi=xi)
                for b, lg in part
            ]
            batch = simulate_cycles(gaits, geo, phases_per_cycle)
            flat["step"].append(batch.step_length_m)
            flat["bl"].append(batch.step_length_bl)
            flat["turn"].append(np.degrees(batch.heading_change_rad))
            flat["clear"].append(leg_clearance(batch.samples.shape).min(axis=1))
            flat["fore"].append(gait_slip_summary(batch)["fore_aft_index"])
            flat["torque"].append(peak_torques(batch, mu))
            done += len(part)
            if progress is not None:
                progress(done, total)
        for k in out:
            out[k][i] = np.concatenate(flat[k]).reshape(body.size, leg.size)
    return SweepResult(
        ns,
        body,
        leg,
        tuple(geometries),
        phases_per_cycle,
        freq_hz,
        out["step"],
        out["bl"],
        out["turn"],
        out["clear"],
        out["fore"],
        out["torque"],
        mu,
    )


CSV_COLUMNS = (
    "n_modules",
    "body_deg",
    "leg_deg",
    "step_length_m",
    "step_length_bl",
    "velocity_m_s",
    "heading_change_deg",
    "leg_clearance_m",
    "fore_aft_index",
    "peak_torque_nm",
    "peak_torque_of_stall",
    "above_p90",
)


def write_csv(result: SweepResult, path: Path) -> None:
    """One row per (n, Θ_body, Θ_leg) with the columns of `CSV_COLUMNS` (SI units, angles in deg);
    `peak_torque_of_stall` is the peak servo torque over the AX-12A's stall torque; `above_p90`
    marks the gaits of the paper's optimum (all gaits taking part)."""
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for i, n in enumerate(result.n_modules):
            threshold = result.optimum(i).threshold_m
            for bi, b in enumerate(result.body_deg):
                for li, lg in enumerate(result.leg_deg):
                    step = result.step_length_m[i, bi, li]
                    writer.writerow(
                        (
                            n,
                            f"{b:g}",
                            f"{lg:g}",
                            f"{step:.6f}",
                            f"{result.step_length_bl[i, bi, li]:.6f}",
                            f"{step * result.freq_hz:.6f}",
                            f"{result.heading_change_deg[i, bi, li]:.4f}",
                            f"{result.leg_clearance_m[i, bi, li]:.5f}",
                            f"{result.fore_aft_index[i, bi, li]:.4f}",
                            f"{result.peak_torque_nm[i, bi, li]:.4f}",
                            f"{result.peak_torque_nm[i, bi, li] / STALL_TORQUE_NM:.4f}",
                            int(step >= threshold),
                        )
                    )


@dataclass(frozen=True)
class PhaseLagScan:
    """Step length over body–leg lags for one gait (lags in deg, step in m/cycle).

    band_center_deg: centre (circular) of the lags whose step is within `band` of the best, the
    speed-optimal lag of a flat-topped curve; argmax_deg: the single best lag on the grid.
    """

    lags_deg: np.ndarray
    step_length_m: np.ndarray
    band: float
    band_center_deg: float
    argmax_deg: float

    def loss_at(self, lag_deg: float) -> float:
        """Fraction of the best step lost at `lag_deg` (nearest grid lag)."""
        diff = np.abs((self.lags_deg - lag_deg + 180.0) % 360.0 - 180.0)
        k = int(np.argmin(diff))
        return float(1.0 - self.step_length_m[k] / self.step_length_m.max())


def phase_lag_scan(
    gait: GaitParams,
    geometry: RobotGeometry,
    lags_deg: Sequence[float] | None = None,
    phases_per_cycle: int = 128,
    band: float = 0.97,
) -> PhaseLagScan:
    """Quasi-static step length of `gait` for every body–leg lag (τ_c = τ_b − lag), in one batch.

    The default lags are 0..357.5 deg in 2.5 deg steps. The band centre is the circular mean of the
    lags reaching `band` × the best step (all such lags must form one arc, else the argmax is used).
    """
    lags = np.arange(0.0, 360.0, 2.5) if lags_deg is None else np.asarray(lags_deg, dtype=float)
    gaits = [
        GaitParams(
            gait.name,
            gait.body_amp,
            gait.leg_amp,
            gait.xi,
            gait.duty,
            gait.direction,
            math.radians(lag),
        )
        for lag in lags
    ]
    steps = simulate_cycles(gaits, geometry, phases_per_cycle).step_length_m
    best = int(np.argmax(steps))
    good = steps >= band * steps[best]
    rad = np.radians(lags[good])
    center = math.degrees(math.atan2(float(np.sin(rad).sum()), float(np.cos(rad).sum()))) % 360.0
    return PhaseLagScan(lags, steps, band, center, float(lags[best]))


@dataclass(frozen=True)
class ForceVelocity:
    """Quasi-static step length (m/cycle) under a constant external force along the body axis.

    force_rel: the force as a fraction of μmg (positive pushes head-ward; a slope pulls with
    −sin α/μ). slope_m_per_rel: d(step)/d(force_rel) from a straight-line fit.
    linearity_error: largest deviation of the points from that line, relative to the step at zero
    force.
    """

    force_rel: np.ndarray
    step_length_m: np.ndarray
    slope_m_per_rel: float
    linearity_error: float


def force_velocity(
    gait: GaitParams,
    geometry: RobotGeometry,
    force_rel: Sequence[float] | np.ndarray,
    mu: float = 0.5,
    phases_per_cycle: int = 256,
) -> ForceVelocity:
    """Step length of `gait` under external forces `force_rel` × μmg along the body x axis."""
    rel = np.asarray(force_rel, dtype=float)
    weight = mu * geometry.mass_kg * 9.81
    steps = simulate_cycles(
        [gait] * rel.size, geometry, phases_per_cycle, mu=mu, external_force_n=rel * weight
    ).step_length_m
    slope, intercept = np.polyfit(rel, steps, 1)
    fit = slope * rel + intercept
    zero = float(np.interp(0.0, rel, steps)) if rel.min() <= 0 <= rel.max() else float(steps.mean())
    error = float(np.abs(steps - fit).max() / abs(zero)) if zero else math.inf
    return ForceVelocity(rel, steps, float(slope), error)
