"""robot_ctl.model: the locomotion physics of the paper, without hardware.

- `geometry.RobotGeometry`: pitch, leg length, mass (defaults as firmware_config/robot_n*.yaml).
- `kinematics`: module poses, feet and stance feet from gait joint targets (DESIGN.md conventions).
- `friction`: the batched Coulomb twist solver (dissipation minimisation, safeguarded Newton).
- `quasistatic.simulate_cycles`: one cycle of many gaits at once → step length, trajectory, slip.
- `slip`: the paper's slip angle Ψ and slip magnitudes per foot.
- `reduced`: Eq. 3–6 and the Methods' 1-D dynamic model.
- `dynamic.simulate_dynamic`: the full model with inertia and regularised friction.
- `performance`: the Θ_body × Θ_leg sweep, the optimum per n, phase-lag and force–velocity scans.
- `plots`: heat maps and optimum figures (matplotlib, Agg; imported on demand).
"""

from __future__ import annotations

from robot_ctl.model.dynamic import DynamicRun, simulate_dynamic
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.performance import (
    Optimum,
    SweepResult,
    force_velocity,
    phase_lag_scan,
    run_sweep,
)
from robot_ctl.model.quasistatic import CycleBatch, simulate_cycles
from robot_ctl.model.slip import FootSlip, foot_slips, gait_slip_summary, slip_angles

__all__ = [
    "CycleBatch",
    "DynamicRun",
    "FootSlip",
    "Optimum",
    "RobotGeometry",
    "SweepResult",
    "foot_slips",
    "force_velocity",
    "gait_slip_summary",
    "phase_lag_scan",
    "run_sweep",
    "simulate_cycles",
    "simulate_dynamic",
    "slip_angles",
]
