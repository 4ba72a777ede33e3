"""Trial files of the simulated world with its truth, for the analysis tests:
`sim_backend.world.simulate_trial` drives the AX-12A models and the world as `run --sim` does,
and the trial file is written from it as `run --sim --record` writes one (a command per tick,
360 FPS module markers, the `/state` readback at the rate asked), so the world's own history
is the truth (stance windows at the lift's ±1° crossings, slip over them)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_ctl import messages
from robot_ctl.analysis.markers import rigid_id
from robot_ctl.analysis.timeseries import runs
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.safety import SlewLimiter
from robot_ctl.control.trial import ticks_for_cycles
from robot_ctl.gait import GaitGenerator, GaitParams, parse_gait
from robot_ctl.model import se2
from robot_ctl.model.kinematics import BodyShape
from robot_ctl.model.slip import angle_statistics
from robot_ctl.record import TrialRecorder
from sim_backend.synthetic_trial import _cmd, _mocap_message, state_body
from sim_backend.world import SimWorld, simulate_trial

T0_NS = 5_000_000_000_000
FPS = 360.0
SAMPLES = 48  # sub-intervals per stance, as the analysis
STICK_BL_PER_CYCLE = 0.02
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class WorldTrial:
    """A trial file of the simulated world and its truth: the world's samples (t s from the
    gait start, pose (N, 3), joints (N, J) rad) and the true stance runs (module 1..n, side,
    touchdown s, lift-off s) at the lift's ±1° crossings."""

    path: Path
    t: np.ndarray
    pose: np.ndarray
    joints: np.ndarray
    stances: list[tuple[int, int, float, float]]
    freq_hz: float
    shape: Callable[[np.ndarray], BodyShape]
    body_length_m: float


def write_world_trial(
    path: Path,
    gait: GaitParams | str,
    hz: float,
    state_every_s: float | None,
    cycles: float = 3.0,
    freq: float = 1.0,
) -> WorldTrial:
    """Simulate `gait` on 6 modules at `freq` Hz and `hz` set points per second and write its
    trial file. `state_every_s`: one servo read back (round robin) that often, as `run` reads
    at 1000 Hz; None: every servo after every tick, as at 200 Hz."""
    robot = load_robot(default_robot_path(6))
    gait = parse_gait(gait) if isinstance(gait, str) else gait
    offline = simulate_trial(robot, gait, freq, cycles, hz=hz)
    history = offline.world.history()
    jm = JointMap(robot)
    generator = GaitGenerator(gait, robot.n_modules)
    slew = SlewLimiter.for_robot(robot)
    ids = [int(i) for i in jm.servo_ids]
    items: list[tuple[int, str, bytes]] = []
    commanded = jm.to_radians(generator.at(0.0))
    for k in range(ticks_for_cycles(cycles, hz, freq) + 1):  # as simulate_trial writes them
        t_k = k / hz
        targets = generator.at(TWO_PI * freq * t_k)
        commanded = slew.limit(commanded, jm.to_radians(targets), 1.0 / hz)
        contact = (targets.contact_l, targets.contact_r)
        items.append(_cmd(k, "gait", TWO_PI * freq * t_k, ids, commanded, jm, contact, t_k))
    end = cycles / freq

    def at(times: np.ndarray, values: np.ndarray) -> np.ndarray:
        return np.stack(
            [np.interp(times, history.t, values[:, j]) for j in range(values.shape[1])], -1
        )

    t_frames = np.arange(0.0, end + 0.05, 1.0 / FPS)
    centres = se2.to_world(
        offline.world.shape(at(t_frames, history.joints)).centers, at(t_frames, history.pose)
    )
    marker_ids = [rigid_id(i) for i in range(1, robot.n_modules + 1)]
    frames: dict[int, dict[str, object]] = {}
    for f, t_f in enumerate(t_frames.tolist()):
        t_ns = T0_NS + round(t_f * 1e9)
        markers = [
            (marker_ids[i], [float(x), float(y), 0.06], False)
            for i, (x, y) in enumerate(centres[f])
        ]
        message = _mocap_message(f, t_f, t_ns, markers, True)
        frames[t_ns] = message
        items.append((t_ns, "mocap", messages.encode("mocap", message, t_ns)))
    if state_every_s is None:
        reads = [(k / hz + 3e-4, list(range(len(ids)))) for k in range(round(end * hz) + 1)]
    else:
        count = math.floor(end / state_every_s) + 1
        reads = [(j * state_every_s + 3e-4, [j % len(ids)]) for j in range(count)]
    for j, (t_r, servos) in enumerate(reads):
        ticks = jm.to_ticks(at(np.array([t_r]), history.joints)[0]).tolist()
        body = state_body(j, jm, ticks, servos)
        t_ns = T0_NS + round(t_r * 1e9)
        items.append((t_ns, "state", messages.encode("state", body, t_ns)))
    meta = {
        "gait": gait.name,
        "body_amp_rad": gait.body_amp,
        "leg_amp_rad": gait.leg_amp,
        "xi": gait.xi,
        "duty": gait.duty,
        "direction": gait.direction,
        "contact_lag_rad": gait.contact_lag(robot.n_modules),
        "robot": robot.name,
        "n_modules": robot.n_modules,
        "hz": hz,
        "freq_hz": freq,
        "bus": "sim",
        "mu": 0.5,
    }
    recorder = TrialRecorder(
        path, meta, {robot.source.name: robot.source.read_bytes()}, queue_size=1 << 22, fsync=False
    )
    recorder.start()
    try:
        for t_ns, kind, payload in sorted(items, key=lambda item: item[0]):
            if kind == "mocap":
                recorder.log_mocap(payload, frames[t_ns], t_ns)
            else:
                recorder.log(kind, payload, t_ns)
    finally:
        recorder.close()
    assert recorder.error is None
    stances = true_stances(offline.world, history.t, history.joints)
    return WorldTrial(
        path,
        history.t,
        history.pose,
        history.joints,
        stances,
        freq,
        offline.world.shape,
        robot.body_length_m,
    )


def true_stances(
    world: SimWorld, t: np.ndarray, q: np.ndarray
) -> list[tuple[int, int, float, float]]:
    """Every foot's stance runs in the world: touchdown and lift-off at the ±1° crossings of
    its lift angle (linear between the world's 1 ms samples)."""
    jm = world.jointmap
    threshold = world.config.lift_threshold_rad
    out = []
    for i, column in enumerate(jm.lift_index.tolist()):
        lift = q[:, column]
        for side, g in enumerate((lift + threshold, threshold - lift)):  # down while g >= 0
            starts, ends = runs(g >= 0)
            for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
                if a == 0 or b == t.size:
                    continue
                on = t[a - 1] + g[a - 1] / (g[a - 1] - g[a]) * (t[a] - t[a - 1])
                off = t[b - 1] + g[b - 1] / (g[b - 1] - g[b]) * (t[b] - t[b - 1])
                out.append((i + 1, side, float(on), float(off)))
    return out


def true_slip(trial: WorldTrial, cycles: set[int]) -> tuple[float, float]:
    """The true fore–aft index and lateral fraction (paper Fig. 3, as `robot_ctl.analysis.slip`
    defines them) over the world's stance windows in `cycles` (0-based): each stance sampled at
    SAMPLES sub-intervals, Ψ against the medial direction in the frame of the cycle's travel."""

    def at(times: np.ndarray, values: np.ndarray) -> np.ndarray:
        return np.stack(
            [np.interp(times, trial.t, values[:, j]) for j in range(values.shape[1])], -1
        )

    psi, weight = [], []
    for module, side, on, off in trial.stances:
        cycle = math.floor(0.5 * (on + off) * trial.freq_hz)
        if cycle not in cycles:
            continue
        ends = at(np.array([cycle, cycle + 1]) / trial.freq_hz, trial.pose)
        travel = ends[1, :2] - ends[0, :2]
        travel /= np.hypot(*travel)
        left = np.array([-travel[1], travel[0]])
        medial = -(1.0 if side == 0 else -1.0) * left  # head first
        ts = np.linspace(on, off, SAMPLES + 1)
        feet = trial.shape(at(ts, trial.joints)).feet[:, module - 1, side]
        world = se2.to_world(feet[:, None, :], at(ts, trial.pose))[:, 0]
        d = np.diff(world, axis=0)
        w = np.hypot(d[:, 0], d[:, 1])
        speed = w / (np.diff(ts) * trial.freq_hz * trial.body_length_m)  # BL per cycle
        angle = np.arctan2(d @ travel, d @ medial)
        psi.append(np.where(speed >= STICK_BL_PER_CYCLE, angle, np.nan))
        weight.append(w)
    _, fai, lat, _ = angle_statistics(np.concatenate(psi), np.concatenate(weight))
    return fai, lat


def stance_errors(result: object, trial: WorldTrial) -> tuple[np.ndarray, np.ndarray]:
    """Touchdown and lift-off errors (s, analysis − world) of the analysis' complete stance
    intervals, each against the world's stance of the same foot it overlaps most."""
    stance = result.stance  # type: ignore[attr-defined]
    on, off = [], []
    for r in np.flatnonzero(stance.complete):
        m, s, a, b = int(stance.module[r]), int(stance.side[r]), stance.t_on[r], stance.t_off[r]
        same = [x for x in trial.stances if x[0] == m and x[1] == s and x[2] < b and x[3] > a]
        true = max(same, key=lambda x: min(x[3], b) - max(x[2], a))
        on.append(a - true[2])
        off.append(b - true[3])
    return np.array(on), np.array(off)
