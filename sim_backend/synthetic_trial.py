"""Synthetic trials with a known answer, written with the real `TrialRecorder`.

For tests, benchmarks and demos of the analysis: `/cmd` comes from the real `GaitGenerator` and
`JointMap` at `hz` (ramp-in, gait, ramp-out, like `robotctl run`), and `/mocap` at `fps` from a
body motion built here, with one marker per module centre (and optionally per foot):

- motion "model": the body frame follows the quasi-static model's predicted cycle
  (`robot_ctl.analysis.prediction`), so the analysis must give back the model's step length and
  slip; "prescribed": it moves straight along x at `step_length_m` per cycle (plus
  `sideways_m_per_cycle` along y), with the commanded undulation on top.
- `transient` c > 0 slows the start: the body's progress is τ − 2πc(1 − e^(−τ/2πc)), so cycle 1
  covers about (1 − c) of a step and the later ones converge to a full step.
- foot markers: "grip" holds every stance foot where it touched down (no slip), "slide_sideways"
  slides it medially (Ψ = 0) and "slide_fore_aft" forward (Ψ = +π/2), both at
  `foot_slide_bl_per_cycle`; in swing the foot follows the leg; "kinematic" puts them on the leg
  tips throughout (the truth for the feet the analysis computes from the joints).
- servos: the world's joints follow the commands `servo_lag_s` late (a pure delay); with `state`
  `/state` reads them back every command tick (`state_servos` per tick round-robin, default all),
  as integer ticks like the AX-12A (`state_flicker_ticks` k > 0: every other readback k ticks
  higher, as the reading of a shaft at a tick's edge flickers). `swaps` (module a, module b,
  t_from, t_to) exchange two module markers' labels for a while (a Motive label swap); during
  `stale` (t_from, t_to) every frame re-sends the last fresh frame's markers (a stream that lags).
- occlusions (module, t_from, t_to) of module markers, foot_occlusions (module, t_from, t_to) of a
  module's two foot markers, gaps (t_from, t_to) without frames, Gaussian marker noise.
- marker ids "plain" (module i = id i, plus `marker_id_offset`) or "rigid" (rigid body i, id
  i << 16 | member, as the simulated OptiTrack labels them); the trial frame may be placed
  anywhere in Motive's world, with z or y (Motive's default) up.
- `foot_bodies`: with "rigid" ids, foot markers are one-marker bodies n + 1 .. 3n (1L, 1R, 2L,
  ...), as the simulated OptiTrack numbers them, instead of members 2 and 3 of each module body.
- `compact` False writes the JSON with spaces (`json.dumps` defaults), as another producer might.
Times (s) are from the gait start.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot_ctl import messages
from robot_ctl.analysis.markers import rigid_id
from robot_ctl.config import RobotConfig, default_robot_path, load_robot
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.ramps import minimum_jerk
from robot_ctl.gait import GaitGenerator, GaitParams, parse_gait
from robot_ctl.model import se2
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.kinematics import body_shape
from robot_ctl.record import TrialRecorder

TWO_PI = 2.0 * math.pi
T0_NS = 5_000_000_000_000
MARKER_HEIGHT_M = 0.06
FOOT_MODES = (None, "grip", "slide_sideways", "slide_fore_aft", "kinematic")


@dataclass
class SyntheticSpec:
    """What to write; see the module docstring. Times in s from the gait start, lengths in m."""

    gait: str | GaitParams = "body60"
    n_modules: int = 6
    robot: RobotConfig | None = None
    freq_hz: float = 0.5
    hz: float = 200.0
    fps: float = 360.0
    cycles: float = 3.0
    ramp_s: float = 0.5
    lead_s: float = 0.2
    motion: str = "model"
    step_length_m: float = 0.10
    sideways_m_per_cycle: float = 0.0
    transient: float = 0.0
    foot_markers: str | None = None
    foot_slide_bl_per_cycle: float = 0.2
    marker_style: str = "rigid"
    marker_id_offset: int = 0
    foot_bodies: bool = False
    occlusions: tuple[tuple[int, float, float], ...] = ()
    foot_occlusions: tuple[tuple[int, float, float], ...] = ()
    occluded_flag: bool = False
    gaps: tuple[tuple[float, float], ...] = ()
    noise_m: float = 0.0
    seed: int = 0
    up_axis: str = "z"
    world_pose: tuple[float, float, float] = (0.4, -0.2, 0.3)
    surface: str | None = "synthetic"
    mu: float | None = 0.5
    full_payload: bool = True
    compact: bool = True
    raw_mocap: bool = False
    state: bool = False
    state_servos: int | None = None
    state_flicker_ticks: int = 0
    servo_lag_s: float = 0.0
    swaps: tuple[tuple[int, int, float, float], ...] = ()
    stale: tuple[tuple[float, float], ...] = ()
    chunk_size: int = 1 << 20
    metadata: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class SyntheticTruth:
    """What the analysis should find: the path, gait, robot, and the motion's known answers.

    cycle_steps_m (K,): CoG displacement along the body heading per complete cycle, from the
    generated motion itself. body_pose_at(t) gives the generated body-frame pose (trial frame).
    """

    path: Path
    gait: GaitParams
    robot: RobotConfig
    cycle_steps_m: np.ndarray
    frames: int
    commands: int


def write_synthetic_trial(path: Path | str, spec: SyntheticSpec | None = None) -> SyntheticTruth:
    """Write one synthetic trial file to `path` (see the module docstring); returns the truth."""
    spec = spec or SyntheticSpec()
    if spec.foot_markers not in FOOT_MODES:
        raise ValueError(f"foot_markers must be one of {FOOT_MODES}, got {spec.foot_markers!r}")
    path = Path(path)
    robot = spec.robot or load_robot(default_robot_path(spec.n_modules))
    n = robot.n_modules
    gait = spec.gait if isinstance(spec.gait, GaitParams) else parse_gait(spec.gait)
    jm = JointMap(robot)
    generator = GaitGenerator(gait, n)
    omega = TWO_PI * spec.freq_hz
    gait_end = spec.cycles / spec.freq_hz
    start_pose = jm.to_radians(generator.at(0.0))
    end_pose = jm.to_radians(generator.at(omega * gait_end))
    rest = jm.rest_pose()

    # ---- commands ---------------------------------------------------------------------------
    ramp_ticks = max(round(spec.ramp_s * spec.hz), 1)
    gait_ticks = round(gait_end * spec.hz) + 1
    t_gait = np.arange(gait_ticks) / spec.hz
    samples = generator.sample(omega * t_gait)
    gait_rad = jm.to_radians(samples)
    u = (np.arange(ramp_ticks) + 1) / ramp_ticks
    ramp_in = rest + minimum_jerk(u)[:, None] * (start_pose - rest)
    ramp_out = end_pose + minimum_jerk(u)[:, None] * (rest - end_pose)
    t_in = -spec.ramp_s + (np.arange(ramp_ticks)) / spec.hz
    t_out = gait_end + (np.arange(ramp_ticks) + 1) / spec.hz

    # ---- the world: body pose and shape at every mocap frame --------------------------------
    t_frames = (
        np.arange(
            math.ceil((-spec.ramp_s - spec.lead_s) * spec.fps),
            math.floor((gait_end + spec.ramp_s) * spec.fps) + 1,
        )
        / spec.fps
    )
    keep = np.ones(t_frames.size, dtype=bool)
    for a, b in spec.gaps:
        keep &= ~((t_frames >= a) & (t_frames <= b))
    frame_numbers = np.arange(t_frames.size)[keep]
    t_frames = t_frames[keep]
    world = _world_angles(spec, jm, generator, t_frames, start_pose, end_pose, rest)
    body_rad, leg_l = world[:, jm.body_index], world[:, jm.retract_index]
    geometry = RobotGeometry.from_config(robot)
    shape = body_shape(body_rad, leg_l, -leg_l, geometry)
    pose = _body_pose(spec, gait, robot, t_frames, gait_end)
    centres = se2.to_world(shape.centers, pose)
    feet = se2.to_world(shape.feet.reshape(t_frames.size, -1, 2), pose).reshape(shape.feet.shape)
    contacts = generator.sample(omega * np.clip(t_frames, 0.0, gait_end))
    in_gait = (t_frames >= 0) & (t_frames <= gait_end)
    if spec.foot_markers:
        feet = _foot_markers(spec, robot, feet, contacts, in_gait, t_frames)

    # Cycle truth from the generated motion: displacement along the cycle-mean heading.
    k_max = math.floor(spec.cycles + 1e-9)
    bounds = np.arange(k_max + 1) / spec.freq_hz
    pose_b = _body_pose(spec, gait, robot, bounds, gait_end)
    dense_t = np.linspace(0, k_max / spec.freq_hz, 400 * max(k_max, 1) + 1)
    dense = _body_pose(spec, gait, robot, dense_t, gait_end)
    steps = []
    for k in range(k_max):
        inside = (dense_t >= bounds[k]) & (dense_t < bounds[k + 1])
        h = math.atan2(np.sin(dense[inside, 2]).sum(), np.cos(dense[inside, 2]).sum())
        d = pose_b[k + 1, :2] - pose_b[k, :2]
        steps.append(d[0] * math.cos(h) + d[1] * math.sin(h))

    xyz_modules = _to_motive(spec, centres)
    xyz_feet = _to_motive(spec, feet.reshape(t_frames.size, -1, 2)) if spec.foot_markers else None
    rng = np.random.default_rng(spec.seed)
    if spec.noise_m > 0:
        xyz_modules = xyz_modules + rng.normal(0.0, spec.noise_m, xyz_modules.shape)
        if xyz_feet is not None:
            xyz_feet = xyz_feet + rng.normal(0.0, spec.noise_m, xyz_feet.shape)
    for a, b, t_from, t_to in spec.swaps:
        swapped = (t_frames >= t_from) & (t_frames <= t_to)
        xyz_modules[swapped, a - 1], xyz_modules[swapped, b - 1] = (
            xyz_modules[swapped, b - 1].copy(),
            xyz_modules[swapped, a - 1].copy(),
        )
    for t_from, t_to in spec.stale:
        rows = np.flatnonzero((t_frames >= t_from) & (t_frames <= t_to))
        if rows.size and rows[0] > 0:
            xyz_modules[rows] = xyz_modules[rows[0] - 1]
            if xyz_feet is not None:
                xyz_feet[rows] = xyz_feet[rows[0] - 1]
    hidden = np.zeros((t_frames.size, n), dtype=bool)
    for module, a, b in spec.occlusions:
        hidden[(t_frames >= a) & (t_frames <= b), module - 1] = True
    hidden_feet = np.zeros((t_frames.size, n, 2), dtype=bool)
    for module, a, b in spec.foot_occlusions:
        hidden_feet[(t_frames >= a) & (t_frames <= b), module - 1] = True

    # ---- write ------------------------------------------------------------------------------
    ids = [int(i) for i in jm.servo_ids]
    module_ids, foot_ids = _marker_ids(spec, n)
    meta = {
        "gait": gait.name,
        "body_amp_rad": gait.body_amp,
        "leg_amp_rad": gait.leg_amp,
        "xi": gait.xi,
        "duty": gait.duty,
        "direction": gait.direction,
        "contact_lag_rad": gait.contact_lag(n),
        "robot": robot.name,
        "n_modules": n,
        "hz": spec.hz,
        "freq_hz": spec.freq_hz,
        "bus": "synthetic",
        **({"surface": spec.surface} if spec.surface else {}),
        **({"mu": spec.mu} if spec.mu is not None else {}),
        **spec.metadata,
    }
    if spec.marker_style == "plain" and foot_ids is not None:
        meta["marker_ids"] = module_ids
        meta["foot_marker_ids"] = foot_ids
    cmd_items: list[tuple[int, str, bytes]] = []
    for k in range(ramp_ticks):
        cmd_items.append(_cmd(k, "ramp_in", 0.0, ids, ramp_in[k], jm, None, t_in[k], spec.compact))
    for k in range(gait_ticks):
        contact = (samples.contact_l[k], samples.contact_r[k])
        cmd_items.append(
            _cmd(
                ramp_ticks + k,
                "gait",
                omega * t_gait[k],
                ids,
                gait_rad[k],
                jm,
                contact,
                t_gait[k],
                spec.compact,
            )
        )
    for k in range(ramp_ticks):
        cmd_items.append(
            _cmd(
                ramp_ticks + gait_ticks + k,
                "ramp_out",
                0.0,
                ids,
                ramp_out[k],
                jm,
                None,
                t_out[k],
                spec.compact,
            )
        )
    state_ticks = None
    if spec.state:
        t_cmd = (np.array([item[0] for item in cmd_items]) - T0_NS) / 1e9
        state_ticks = jm.to_ticks(
            _world_angles(spec, jm, generator, t_cmd, start_pose, end_pose, rest)
        ).tolist()
    recorder = TrialRecorder(
        path,
        meta,
        {robot.source.name: robot.source.read_bytes()},
        queue_size=1 << 22,
        chunk_size=spec.chunk_size,
        fsync=False,
    )
    recorder.start()
    try:
        _write_all(
            recorder,
            spec,
            cmd_items,
            t_frames,
            frame_numbers,
            xyz_modules,
            xyz_feet,
            hidden,
            hidden_feet.reshape(t_frames.size, -1),
            module_ids,
            foot_ids,
            jm,
            state_ticks,
        )
    finally:
        recorder.close()
    if recorder.error is not None:
        raise recorder.error
    return SyntheticTruth(path, gait, robot, np.asarray(steps), int(t_frames.size), len(cmd_items))


def _world_angles(
    spec: SyntheticSpec,
    jm: JointMap,
    generator: GaitGenerator,
    t: np.ndarray,
    start_pose: np.ndarray,
    end_pose: np.ndarray,
    rest: np.ndarray,
) -> np.ndarray:
    """(T, S) joint angles the world's servos hold at times t: the ramps and the exact gait,
    `servo_lag_s` late."""
    t = np.asarray(t, dtype=float) - spec.servo_lag_s
    gait_end = spec.cycles / spec.freq_hz
    omega = TWO_PI * spec.freq_hz
    pose = np.empty((t.size, jm.size))
    before, after = t < 0, t > gait_end
    during = ~before & ~after
    u_in = np.clip((t[before] + spec.ramp_s) / spec.ramp_s, 0.0, 1.0)
    pose[before] = rest + minimum_jerk(u_in)[:, None] * (start_pose - rest)
    u_out = np.clip((t[after] - gait_end) / spec.ramp_s, 0.0, 1.0)
    pose[after] = end_pose + minimum_jerk(u_out)[:, None] * (rest - end_pose)
    pose[during] = jm.to_radians(generator.sample(omega * t[during]))
    return pose


def _progress(spec: SyntheticSpec, tau: np.ndarray) -> np.ndarray:
    c = spec.transient
    if c <= 0:
        return tau
    return tau - TWO_PI * c * (1.0 - np.exp(-tau / (TWO_PI * c)))


def _body_pose(
    spec: SyntheticSpec, gait: GaitParams, robot: RobotConfig, t: np.ndarray, gait_end: float
) -> np.ndarray:
    """(T, 3) body-frame pose in the trial frame at times t: rest before, frozen after."""
    tau = TWO_PI * spec.freq_hz * np.clip(t, 0.0, gait_end)
    progress = _progress(spec, tau)
    if spec.motion == "model":
        from robot_ctl.analysis.prediction import predict

        return predict(gait, robot, spec.freq_hz).pose_at(progress)
    if spec.motion == "prescribed":
        cyc = progress / TWO_PI
        return np.column_stack(
            (spec.step_length_m * cyc, spec.sideways_m_per_cycle * cyc, np.zeros_like(cyc))
        )
    raise ValueError(f"motion must be 'model' or 'prescribed', got {spec.motion!r}")


def _foot_markers(
    spec: SyntheticSpec,
    robot: RobotConfig,
    feet: np.ndarray,
    contacts: object,
    in_gait: np.ndarray,
    t: np.ndarray,
) -> np.ndarray:
    """Foot marker positions (T, n, 2, 2): stance feet held or slid, swing feet on the leg."""
    out = feet.copy()
    if spec.foot_markers == "kinematic":
        return out
    speed = spec.foot_slide_bl_per_cycle * robot.body_length_m * spec.freq_hz  # m/s
    n = robot.n_modules
    for side, contact in enumerate((contacts.contact_l, contacts.contact_r)):  # type: ignore[attr-defined]
        medial = np.array([0.0, -1.0 if side == 0 else 1.0])
        for i in range(n):
            down = contact[:, i] & in_gait
            edges = np.diff(np.concatenate(([0], down.astype(np.int8), [0])))
            for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
                elapsed = (t[a:b] - t[a])[:, None]
                if spec.foot_markers == "grip":
                    drift = 0.0 * elapsed
                elif spec.foot_markers == "slide_sideways":
                    drift = speed * elapsed * medial
                else:
                    drift = speed * elapsed * np.array([1.0, 0.0])
                out[a:b, i, side] = feet[a, i, side] + drift
    return out


def _to_motive(spec: SyntheticSpec, points: np.ndarray) -> np.ndarray:
    """Trial-frame ground points (T, P, 2) → Motive 3-D points (T, P, 3) (world pose, up axis)."""
    x0, y0, h0 = spec.world_pose
    c, s = math.cos(h0), math.sin(h0)
    wx = x0 + c * points[..., 0] - s * points[..., 1]
    wy = y0 + s * points[..., 0] + c * points[..., 1]
    height = np.full(wx.shape, MARKER_HEIGHT_M)
    if spec.up_axis == "z":
        return np.stack((wx, wy, height), axis=-1)
    if spec.up_axis == "y":
        return np.stack((wx, height, -wy), axis=-1)
    raise ValueError(f"up_axis must be 'z' or 'y', got {spec.up_axis!r}")


def _marker_ids(spec: SyntheticSpec, n: int) -> tuple[list[int], list[list[int]] | None]:
    if spec.marker_style == "rigid":
        modules = [rigid_id(i) for i in range(1, n + 1)]
        if spec.foot_bodies:
            feet = [[rigid_id(n + 2 * i - 1), rigid_id(n + 2 * i)] for i in range(1, n + 1)]
        else:
            feet = [[rigid_id(i, 2), rigid_id(i, 3)] for i in range(1, n + 1)]
    elif spec.marker_style == "plain":
        modules = [spec.marker_id_offset + i for i in range(1, n + 1)]
        feet = [[100 + 2 * i, 101 + 2 * i] for i in range(n)]
    else:
        raise ValueError(f"marker_style must be 'plain' or 'rigid', got {spec.marker_style!r}")
    return modules, (feet if spec.foot_markers else None)


def _encode(kind: str, body: dict[str, object], t_ns: int, compact: bool) -> bytes:
    payload = messages.encode(kind, body, t_ns)
    return payload if compact else json.dumps(json.loads(payload)).encode()


def _cmd(
    tick: int,
    mode: str,
    phase: float,
    ids: list[int],
    pose: np.ndarray,
    jm: JointMap,
    contact: tuple[np.ndarray, np.ndarray] | None,
    t_s: float,
    compact: bool = True,
) -> tuple[int, str, bytes]:
    t_ns = T0_NS + round(t_s * 1e9)
    body: dict[str, object] = {
        "tick": tick,
        "mode": mode,
        "phase": phase,
        "cycle": phase / TWO_PI,
        "ids": ids,
        "goal_rad": [round(v, 6) for v in pose.tolist()],
        "goal_ticks": jm.to_ticks(pose).tolist(),
    }
    if contact is not None:
        body["contact_l"] = contact[0].astype(int).tolist()
        body["contact_r"] = contact[1].astype(int).tolist()
    return t_ns, "cmd", _encode("cmd", body, t_ns, compact)


def _mocap_message(
    frame: int,
    t_s: float,
    t_ns: int,
    markers: list[tuple[int, list[float], bool]],
    full: bool,
) -> dict[str, object]:
    """A `/mocap` body; `full` has every field the recorder writes (`FrameOfData.to_message`
    and the ingest's time fields), in its order, with marker sets like the simulated Motive's."""
    if not full:
        return {
            "frame_number": frame,
            "timestamp": t_s,
            "labeled_markers": [{"id": m, "pos": p} for m, p, _ in markers],
            "t_ns": t_ns,
        }
    labeled = [
        {
            "id": marker_id,
            "model_id": marker_id >> 16,
            "marker_id": marker_id & 0xFFFF,
            "pos": pos,
            "size": 0.014,
            "params": 1 if occluded else 10,
            "occluded": occluded,
            "residual": 0.0002,
        }
        for marker_id, pos, occluded in markers
    ]
    bodies = [
        {
            "id": m >> 16,
            "pos": p,
            "quat": [0.0, 0.0, 0.0, 1.0],
            "error": 0.0,
            "params": 0 if o else 1,
            "tracking_valid": not o,
        }
        for m, p, o in markers
        if m & 0xFFFF == 1
    ]
    sets = [{"name": f"module_{m >> 16}", "positions": [p]} for m, p, _ in markers]
    sets.append({"name": "all", "positions": [p for _, p, _ in markers]})
    return {
        "frame_number": frame,
        "natnet_version": "4.1.0",
        "timestamp": t_s,
        "stamp_camera_mid_exposure": frame * 10_000,
        "stamp_data_received": frame * 10_000 + 40,
        "stamp_transmit": frame * 10_000 + 90,
        "precision_timestamp_secs": 0,
        "precision_timestamp_frac_secs": 0,
        "software_latency": None,
        "timecode": 0,
        "timecode_subframe": 0,
        "params": 0,
        "is_recording": False,
        "tracked_models_changed": False,
        "labeled_markers": labeled,
        "rigid_bodies": bodies,
        "marker_sets": sets,
        "legacy_markers": [],
        "skeletons": [],
        "assets": [],
        "force_plates": [],
        "devices": [],
        "time_method": "clock",
        "receive_ns": t_ns + 400_000,
        "t_ns": t_ns,
    }


def _write_all(
    recorder: TrialRecorder,
    spec: SyntheticSpec,
    cmd_items: list[tuple[int, str, bytes]],
    t_frames: np.ndarray,
    frame_numbers: np.ndarray,
    xyz_modules: np.ndarray,
    xyz_feet: np.ndarray | None,
    hidden: np.ndarray,
    hidden_feet: np.ndarray,
    module_ids: list[int],
    foot_ids: list[list[int]] | None,
    jm: JointMap,
    state_ticks: list[list[int]] | None,
) -> None:
    """Log commands and frames in time order (the way a live run interleaves them)."""
    import time

    frame_ns = T0_NS + np.round(t_frames * 1e9).astype(np.int64)
    flat_feet = [i for pair in foot_ids for i in pair] if foot_ids else []
    # NatNet sends float32 positions: so does the synthetic OptiTrack.
    modules_list = xyz_modules.astype(np.float32).astype(float).tolist()
    feet_list = xyz_feet.astype(np.float32).astype(float).tolist() if xyz_feet is not None else None
    recorder.log(
        "event", messages.encode("event", {"kind": "start", "reason": "synthetic"}, T0_NS), T0_NS
    )
    j = 0
    n_cmd = len(cmd_items)
    for f in range(t_frames.size + 1):
        limit = int(frame_ns[f]) if f < t_frames.size else 1 << 62
        while j < n_cmd and cmd_items[j][0] <= limit:
            t_ns, kind, payload = cmd_items[j]
            recorder.log(kind, payload, t_ns)
            if state_ticks is not None:
                _log_state(recorder, spec, jm, state_ticks[j], j, t_ns)
            j += 1
        if f == t_frames.size:
            break
        markers = []
        for i, marker_id in enumerate(module_ids):
            if hidden[f, i]:
                if spec.occluded_flag:
                    markers.append((marker_id, [0.0, 0.0, 0.0], True))
                continue
            markers.append((marker_id, modules_list[f][i], False))
        if feet_list is not None:
            for k, marker_id in enumerate(flat_feet):
                if not hidden_feet[f, k]:
                    markers.append((marker_id, feet_list[f][k], False))
        t_ns = int(frame_ns[f])
        message = _mocap_message(
            int(frame_numbers[f]), float(t_frames[f]), t_ns, markers, spec.full_payload
        )
        recorder.log_mocap(_encode("mocap", message, t_ns, spec.compact), message, t_ns)
        if spec.raw_mocap:
            recorder.log_raw_mocap(
                bytes(64 + 24 * len(markers)), t_ns + 400_000, ("127.0.0.1", 1511)
            )
        while recorder.queued > 200_000:
            time.sleep(0.005)
    end_ns = int(frame_ns[-1]) + 1 if t_frames.size else T0_NS
    recorder.log(
        "event",
        messages.encode("event", {"kind": "stop", "reason": "end of trial"}, end_ns),
        end_ns,
    )


def state_body(
    tick: int, jm: JointMap, ticks: Sequence[int], chosen: Sequence[int]
) -> dict[str, object]:
    """The `/state` body of command `tick` reading back the servos at indices `chosen` of `jm`'s
    servo order, at goal `ticks` (servo order; angles in the joint's frame, as a run's)."""
    return {
        "tick": tick,
        "servos": [
            {
                "id": int(jm.servo_ids[k]),
                "position_rad": round(float(jm.servo_from_ticks(k, ticks[k])), 6),
                "position_ticks": ticks[k],
                "speed_rad_s": 0.0,
                "load": 0.0,
                "voltage_v": 11.2,
                "temperature_c": 35.0,
                "moving": True,
                "error_byte": 0,
            }
            for k in chosen
        ],
        "failed": [],
    }


def _log_state(
    recorder: TrialRecorder,
    spec: SyntheticSpec,
    jm: JointMap,
    ticks: list[int],
    j: int,
    t_ns: int,
) -> None:
    """One `/state` readback after command j: all servos, or `state_servos` of them in turn."""
    servos = jm.size
    count = servos if spec.state_servos is None else spec.state_servos
    first = (j * count) % servos
    chosen = [(first + k) % servos for k in range(min(count, servos))]
    if spec.state_flicker_ticks and j % 2:
        ticks = [tick + spec.state_flicker_ticks for tick in ticks]
    body = state_body(j, jm, ticks, chosen)
    t_read = t_ns + 300_000  # read back 0.3 ms after the command went out
    recorder.log("state", messages.encode("state", body, t_read), t_read)
