"""The quasi-static Coulomb model of a gait cycle: body twist at each phase, then the motion.

At every phase each stance foot carries an equal share of the weight, N = mg / #stance, and feels
Coulomb friction −μN v/|v|. Inertia is neglected, so the body moves with the twist that balances
force and torque (`robot_ctl.model.friction`). Because friction does not depend on speed, the twist
per radian of phase depends only on the shape and its phase derivative: the motion is geometric —
the step length does not depend on the gait frequency f or on μ, and velocity = step length × f.

A cycle is cut at the uniform phases 2πk/K and at every contact switch of the gait, so no interval
straddles a touchdown or lift-off; each interval uses the twist at its midpoint and the exact SE(2)
exponential (second order in the interval length between switches).

Units: twists in the body frame per rad of phase (m/rad, rad/rad); poses (x, y, heading) in m, rad
in a world frame equal to the body frame at τ_b = 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robot_ctl.gait import GaitGenerator, GaitParams
from robot_ctl.model import se2
from robot_ctl.model.friction import TwistProblem, solve_twists
from robot_ctl.model.geometry import GRAVITY_M_S2, RobotGeometry
from robot_ctl.model.kinematics import ShapeSamples, sample_shapes

TWO_PI = 2.0 * math.pi
DEFAULT_PHASES_PER_CYCLE = 256  # every figure of robotctl uses this unless told otherwise
_EVENT_MERGE_TOL = 1e-9


@dataclass(frozen=True)
class CycleBatch:
    """Quasi-static motion of G gaits over one cycle, on M phase intervals each (padded with
    zero-length intervals where gaits have fewer).

    nodes (G, M + 1), mid (G, M), dtau (G, M): interval ends, midpoints, lengths (rad).
    samples: `ShapeSamples` at the midpoints, leading axes (G, M).
    twist (G, M, 3): body twist at the midpoints (m/rad, rad/rad), body frame.
    pose_nodes (G, M + 1, 3), pose_mid (G, M, 3): body-frame pose in the world (m, m, rad).
    feet_world (G, M, n, 2, 2): foot positions at midpoints; slip_world (G, M, n, 2, 2): foot
    velocities in the world per rad of phase (zero meaning nothing for swing feet, see `stance`).
    """

    gaits: tuple[GaitParams, ...]
    geometry: RobotGeometry
    nodes: np.ndarray
    mid: np.ndarray
    dtau: np.ndarray
    samples: ShapeSamples
    twist: np.ndarray
    pose_nodes: np.ndarray
    pose_mid: np.ndarray
    feet_world: np.ndarray
    slip_world: np.ndarray

    @property
    def stance(self) -> np.ndarray:
        """(G, M, n, 2) bool: stance feet at the interval midpoints."""
        return self.samples.stance

    @property
    def displacement_m(self) -> np.ndarray:
        """(G, 2) CoG displacement over the cycle in the world frame (m)."""
        return self.pose_nodes[:, -1, :2] - self.pose_nodes[:, 0, :2]

    @property
    def heading_change_rad(self) -> np.ndarray:
        """(G,) change of body heading over one cycle (rad; non-zero means the gait turns)."""
        return self.pose_nodes[:, -1, 2] - self.pose_nodes[:, 0, 2]

    @property
    def heading_dir(self) -> np.ndarray:
        """(G, 2) unit vector of the cycle-mean body x axis (toward the head) in the world."""
        axis = se2.unit_heading(self.pose_mid[..., 2])
        mean = (axis * self.dtau[..., None]).sum(axis=1)
        return mean / np.linalg.norm(mean, axis=-1, keepdims=True)

    @property
    def step_length_m(self) -> np.ndarray:
        """(G,) signed step length (m/cycle): CoG displacement along the mean heading, + head "
        "first."""
        return np.einsum("gk,gk->g", self.displacement_m, self.heading_dir)

    @property
    def step_length_bl(self) -> np.ndarray:
        """(G,) signed step length in body lengths per cycle."""
        return self.step_length_m / self.geometry.body_length_m

    @property
    def travel_dir(self) -> np.ndarray:
        """(G, 2) unit direction of travel (the cycle's CoG displacement; the heading if none)."""
        d = self.displacement_m
        norm = np.linalg.norm(d, axis=-1, keepdims=True)
        tiny = norm[..., 0] <= 1e-12 * self.geometry.body_length_m
        return np.where(tiny[:, None], self.heading_dir, d / np.where(norm > 0, norm, 1.0))

    def velocity_m_s(self, freq_hz: float) -> np.ndarray:
        """(G,) signed mean speed at gait frequency `freq_hz` (m/s): step length × f."""
        return self.step_length_m * freq_hz


def contact_events(generator: GaitGenerator) -> np.ndarray:
    """Body phases in [0, 2π) where some foot touches down or lifts off (rad), sorted.

    The generator's contact law: left foot of module i down while mod(τ_b − lag − φ_i, 2π) < 2πD,
    the right foot the same half a cycle later.
    """
    d = TWO_PI * generator.params.duty
    base = generator.lag + generator.module_offsets
    events = np.sort(
        np.mod(np.concatenate((base, base + d, base - math.pi, base - math.pi + d)), TWO_PI)
    )
    keep = np.concatenate(([True], np.diff(events) > _EVENT_MERGE_TOL))
    events = events[keep]
    if events.size > 1 and events[-1] > TWO_PI - _EVENT_MERGE_TOL:
        events = events[:-1] if events[0] < _EVENT_MERGE_TOL else events
    return events


def cycle_nodes(generator: GaitGenerator, phases_per_cycle: int, split: bool = True) -> np.ndarray:
    """Interval ends over one cycle: the K uniform phases and (if `split`) the contact events."""
    uniform = np.linspace(0.0, TWO_PI, phases_per_cycle + 1)
    if not split:
        return uniform
    events = contact_events(generator)
    gap = np.min(np.abs(events[:, None] - uniform[None, :]), axis=1)
    nodes = np.concatenate((uniform, events[gap > _EVENT_MERGE_TOL]))
    return np.sort(nodes)


def simulate_cycles(
    gaits: Sequence[GaitParams],
    geometry: RobotGeometry,
    phases_per_cycle: int = DEFAULT_PHASES_PER_CYCLE,
    *,
    mu: float = 0.5,
    external_force_n: float | np.ndarray = 0.0,
    split_at_contacts: bool = True,
) -> CycleBatch:
    """Quasi-static motion over one cycle of every gait in `gaits` on `geometry`, solved at once.

    mu only scales the forces (the motion does not depend on it unless an external force acts).
    external_force_n: a constant force (N) on the body along its x axis (− pulls tail-ward, like a
    slope), per gait or for all; used for the force–velocity relation.
    Raises ValueError for fewer than 4 phases per cycle or a non-positive μ.
    """
    if phases_per_cycle < 4:
        raise ValueError(f"phases_per_cycle must be >= 4, got {phases_per_cycle}")
    if not mu > 0 or not math.isfinite(mu):
        raise ValueError(f"mu must be a positive finite number, got {mu}")
    gaits = tuple(gaits)
    if not gaits:
        raise ValueError("no gaits given")
    generators = [GaitGenerator(g, geometry.n_modules) for g in gaits]
    node_list = [cycle_nodes(gen, phases_per_cycle, split_at_contacts) for gen in generators]
    m = max(len(nd) for nd in node_list) - 1
    nodes = np.full((len(gaits), m + 1), TWO_PI)
    for g, nd in enumerate(node_list):
        nodes[g, : nd.size] = nd
    dtau = np.diff(nodes, axis=1)
    mid = nodes[:, :-1] + 0.5 * dtau
    samples = sample_shapes(generators, mid, geometry)
    twist = solve_phase_twists(samples, geometry, mu, external_force_n)
    pose_nodes, pose_mid = integrate_twists(twist, dtau)
    feet_world = se2.to_world(samples.shape.feet.reshape(*mid.shape, -1, 2), pose_mid).reshape(
        samples.shape.feet.shape
    )
    slip_body = body_foot_velocities(samples, twist)
    slip_world = se2.rotate_vectors(slip_body.reshape(*mid.shape, -1, 2), pose_mid[..., 2]).reshape(
        slip_body.shape
    )
    return CycleBatch(
        gaits,
        geometry,
        nodes,
        mid,
        dtau,
        samples,
        twist,
        pose_nodes,
        pose_mid,
        feet_world,
        slip_world,
    )


def stance_weights(stance: np.ndarray, geometry: RobotGeometry, mu: float) -> np.ndarray:
    """μN per foot (..., n, 2) in N: the weight shared equally by the stance feet, 0 in swing."""
    count = stance.sum(axis=(-1, -2), keepdims=True)
    share = geometry.mass_kg * GRAVITY_M_S2 / np.where(count > 0, count, 1)
    return np.where(stance, mu * share, 0.0)


def solve_phase_twists(
    samples: ShapeSamples,
    geometry: RobotGeometry,
    mu: float,
    external_force_n: float | np.ndarray = 0.0,
) -> np.ndarray:
    """Quasi-static body twists (..., 3) per rad at every sampled phase (leading axes of "
    "samples)."""
    lead = samples.stance.shape[:-2]
    count = int(np.prod(lead))
    feet = samples.shape.feet.reshape(count, -1, 2)
    vel = samples.feet_vel.reshape(count, -1, 2)
    weights = stance_weights(samples.stance, geometry, mu).reshape(count, -1)
    force = np.asarray(external_force_n, dtype=float)
    if force.ndim:  # one value per gait: broadcast over the phase axes
        force = force.reshape(-1, *([1] * (len(lead) - 1)))
    external = np.zeros((*lead, 3))
    external[..., 0] = np.broadcast_to(force, lead)
    solution = solve_twists(TwistProblem(feet, vel, weights), external=external.reshape(count, 3))
    return solution.twist.reshape(*lead, 3)


def integrate_twists(twist: np.ndarray, dtau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses at the interval ends (G, M + 1, 3) and midpoints (G, M, 3) from piecewise
    constant body twists (G, M, 3) held over intervals dtau (G, M), starting at the origin."""
    g_count, m = dtau.shape
    pose = np.zeros((g_count, 3))
    nodes = np.empty((g_count, m + 1, 3))
    mids = np.empty((g_count, m, 3))
    nodes[:, 0] = pose
    half = se2.exp_twist(twist * (0.5 * dtau)[..., None])
    for k in range(m):
        mids[:, k] = se2.compose(pose, half[:, k])
        pose = se2.compose(mids[:, k], half[:, k])
        nodes[:, k + 1] = pose
    return nodes, mids


def body_foot_velocities(samples: ShapeSamples, twist: np.ndarray) -> np.ndarray:
    """Foot velocities (..., n, 2, 2) in the body frame per rad: shape velocity plus the twist."""
    feet = samples.shape.feet
    t = twist[..., None, None, :]
    vx = samples.feet_vel[..., 0] + t[..., 0] - t[..., 2] * feet[..., 1]
    vy = samples.feet_vel[..., 1] + t[..., 1] + t[..., 2] * feet[..., 0]
    return np.stack((vx, vy), axis=-1)
