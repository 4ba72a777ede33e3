"""The model's prediction for a trial's gait and robot, from `robot_ctl.model` (never re-done here).

The quasi-static Coulomb model gives one cycle of the body's motion (poses at phase nodes), every
foot's slip and the slip statistics. This module only repackages them for comparison with a trial:
the same keys as the measured report (`step_length_m`, `step_length_bl`, `velocity_m_s`, `slip`),
the pose at any phase over many cycles (for the displacement and velocity curves), Ψ per foot
over the cycle (for Fig. 3) and the slip profile binned like the measured one.

Geometry: module pitch, leg length and mass from the trial's robot config. Units: m, rad, s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from robot_ctl.analysis.slip import binned_slip, phase_cell
from robot_ctl.config import RobotConfig
from robot_ctl.gait import GaitParams
from robot_ctl.model.quasistatic import DEFAULT_PHASES_PER_CYCLE

TWO_PI = 2.0 * math.pi
DEFAULT_PHASES = DEFAULT_PHASES_PER_CYCLE
MODEL_NAME = "quasi-static Coulomb (robot_ctl.model)"


@dataclass(frozen=True)
class ModelPrediction:
    """The model's cycle for one gait on one robot.

    tau_nodes (M + 1,), pose_nodes (M + 1, 3): body-frame pose (x, y, heading) over one cycle,
    world = body frame at τ_b = 0 (the trial frame). tau_mid, dtau (M,). psi, psi_module,
    speed_bl (M, n, 2): per foot, NaN in swing (speed) or when gripping (angles). weight (M, n, 2):
    slip distance (m). stance (M, n, 2). feet_world (M, n, 2, 2): foot positions at the
    midpoints; slip_world (M, n, 2, 2): foot velocities per rad there. travel (2,): direction.
    summary: the JSON-ready figures (step length, velocity, slip).
    """

    gait: GaitParams
    n_modules: int
    body_length_m: float
    freq_hz: float
    step_length_m: float
    step_length_bl: float
    velocity_m_s: float
    tau_nodes: np.ndarray
    pose_nodes: np.ndarray
    tau_mid: np.ndarray
    dtau: np.ndarray
    psi: np.ndarray
    psi_module: np.ndarray
    speed_bl: np.ndarray
    weight: np.ndarray
    stance: np.ndarray
    feet_world: np.ndarray
    slip_world: np.ndarray
    travel: np.ndarray
    summary: dict[str, object]

    def pose_at(self, tau: np.ndarray) -> np.ndarray:
        """(…, 3) model pose at body phases `tau` (rad, ≥ 0), repeating the cycle's motion."""
        from robot_ctl.model import se2

        tau = np.asarray(tau, dtype=float)
        k = np.floor(tau / TWO_PI).astype(int)
        r = tau - k * TWO_PI
        within = np.stack(
            [np.interp(r, self.tau_nodes, self.pose_nodes[:, j]) for j in range(3)], -1
        )
        k_max = int(max(k.max(initial=0), 0))
        step = self.pose_nodes[-1] - self.pose_nodes[0]
        starts = np.zeros((k_max + 1, 3))
        for i in range(1, k_max + 1):
            starts[i] = se2.compose(starts[i - 1], step)
        return se2.compose(starts[np.clip(k, 0, k_max)], within)

    def foot_stance_path(self, module: int, side: int) -> np.ndarray:
        """(S, 2) foot path of one stance of foot (module 1..n, side 0/1) relative to touchdown,
        in the travel frame (x along travel, y to its left), m. Empty if the foot never stands."""
        down = self.stance[:, module - 1, side]
        if not down.any():
            return np.empty((0, 2))
        onsets = np.flatnonzero(down & ~np.roll(down, 1))
        start = int(onsets[0]) if onsets.size else 0
        order = (start + np.arange(down.size)) % down.size
        order = order[: int(np.argmin(down[order])) or down.size]
        mid = self.feet_world[order, module - 1, side]
        half = 0.5 * self.slip_world[order, module - 1, side] * self.dtau[order, None]
        # Interval ends: touchdown, then the end of every stance interval.
        points = np.concatenate((mid[:1] - half[:1], mid + half))
        wrapped = np.concatenate(([order[0] < start], order < start))
        if wrapped.any():
            from robot_ctl.model import se2

            end = self.pose_nodes[-1] - self.pose_nodes[0]
            points[wrapped] = se2.to_world(points[wrapped][None], end)[0]
        rel = points - points[0]
        x = self.travel
        y = np.array([-x[1], x[0]])
        return np.column_stack((rel @ x, rel @ y))

    def profile(self, bins: int, delay_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Ψ (weighted circular mean, rad) and slip speed (BL/cycle) per foot in `bins` phase
        bins of the commanded phase, binned like `robot_ctl.analysis.slip.slip_profile`: arrays
        (n, 2, bins); with the model `delay_rad` (rad of gait phase) behind the commands, as the
        feet are."""
        n = self.n_modules
        feet = np.arange(2 * n)
        cell = phase_cell(self.tau_mid + delay_rad, bins)
        index = (feet[None, :] * bins + cell[:, None]).reshape(-1)
        psi, speed = binned_slip(
            index,
            2 * n * bins,
            self.psi.reshape(-1),
            self.weight.reshape(-1),
            self.speed_bl.reshape(-1),
        )
        return psi.reshape(n, 2, bins), speed.reshape(n, 2, bins)


def predict(
    gait: GaitParams, robot: RobotConfig, freq_hz: float, phases: int = DEFAULT_PHASES
) -> ModelPrediction:
    """The model's prediction for `gait` on `robot` at `freq_hz` (cached per arguments).

    Raises ImportError if `robot_ctl.model` is not available and ValueError for a gait the model
    refuses; the caller reports either as "no model prediction".
    """
    g = robot.geometry
    return _predict(
        gait,
        robot.n_modules,
        g.module_length_m,
        g.leg_length_m,
        g.mass_kg,
        g.leg_mount_x_m,
        float(freq_hz),
        int(phases),
    )


@lru_cache(maxsize=64)
def _predict(
    gait: GaitParams,
    n: int,
    pitch_m: float,
    leg_m: float,
    mass_kg: float,
    leg_mount_x_m: float,
    freq_hz: float,
    phases: int,
) -> ModelPrediction:
    from robot_ctl.model import (
        RobotGeometry,
        foot_slips,
        gait_slip_summary,
        simulate_cycles,
        slip_angles,
    )

    geometry = RobotGeometry(n, pitch_m, leg_m, mass_kg, leg_mount_x_m)
    batch = simulate_cycles([gait], geometry, phases)
    angles = slip_angles(batch)
    summary = gait_slip_summary(batch)
    step = float(batch.step_length_m[0])
    bl = geometry.body_length_m
    slip = {
        "fore_aft_index": float(summary["fore_aft_index"][0]),
        "lateral_fraction": float(summary["lateral_fraction"][0]),
        "fore_aft_index_module": float(summary["fore_aft_index_module"][0]),
        "lateral_fraction_module": float(summary["lateral_fraction_module"][0]),
        "path_bl_per_cycle": float(summary["slip_path_bl"][0]),
        "feet": [foot.to_dict() for foot in foot_slips(batch, 0)],
    }
    summary_out: dict[str, object] = {
        "model": MODEL_NAME,
        "phases_per_cycle": phases,
        "geometry": {
            "n_modules": n,
            "module_length_m": pitch_m,
            "leg_length_m": leg_m,
            "mass_kg": mass_kg,
            "body_length_m": bl,
        },
        "step_length_m": step,
        "step_length_cm": 100.0 * step,
        "step_length_bl": float(batch.step_length_bl[0]),
        "velocity_m_s": float(batch.velocity_m_s(freq_hz)[0]),
        "heading_change_deg": float(math.degrees(batch.heading_change_rad[0])),
        "slip": slip,
    }
    length = np.where(batch.stance[0], angles.speed_bl_per_cycle[0], np.nan)
    return ModelPrediction(
        gait=gait,
        n_modules=n,
        body_length_m=bl,
        freq_hz=freq_hz,
        step_length_m=step,
        step_length_bl=float(batch.step_length_bl[0]),
        velocity_m_s=float(batch.velocity_m_s(freq_hz)[0]),
        tau_nodes=batch.nodes[0].copy(),
        pose_nodes=batch.pose_nodes[0].copy(),
        tau_mid=batch.mid[0].copy(),
        dtau=batch.dtau[0].copy(),
        psi=angles.psi[0].copy(),
        psi_module=angles.psi_module[0].copy(),
        speed_bl=length,
        weight=angles.weight[0].copy(),
        stance=batch.stance[0].copy(),
        feet_world=batch.feet_world[0].copy(),
        slip_world=batch.slip_world[0].copy(),
        travel=batch.travel_dir[0].copy(),
        summary=summary_out,
    )
