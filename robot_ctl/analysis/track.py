"""The body's motion from the markers: pose fit, CoG, heading and foot tips, per mocap frame.

Frames (DESIGN.md): the analysis works in the *trial frame* — the ground plane with its origin at
the CoG at the gait start (τ_b = 0) and its x axis along the body heading there, y to the left,
which is also the world frame of the quasi-static model. Motive's vertical axis is found as the
marker coordinate that varies least over the trial (or given: `up_axis` "x", "y" or "z"); the
ground plane is then (x, y) for z up, (x, −z) for y up (Motive's default), (y, z) for x up.

Pose fit: at each frame the shape — module centres and headings along the backbone from the body
angles (measured or commanded, `robot_ctl.analysis.joints`),
`robot_ctl.model.kinematics.module_chain` — is fitted to the visible
module markers by the least-squares rotation and translation (2-D Kabsch). With two or more
markers visible this gives the module headings, and the position of any occluded marker. The CoG
is the mean of the n module centres (measured where visible, fitted where not) and the heading the
mean module heading, the model's body frame. A marker more than `OUTLIER_M` and `OUTLIER_RATIO`
times the frame's median distance from the fitted shape (a label swap or ghost marker, while the
other markers fit) is left out and the frame fitted again.

Foot tips: from foot markers when the marker map has them, else from the module centre and
heading, the retraction angle θ and the geometry: left foot = centre +
R(heading)(mount_x + l sin θ, l cos θ), right foot = centre + R(heading)(mount_x − l sin θ,
−l cos θ) (one rigid leg pair; `robot_ctl.control.jointmap`). Planar: the lift tilt is ignored.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robot_ctl.analysis import joints as joints_mod
from robot_ctl.analysis.joints import Joints, commanded_joints
from robot_ctl.analysis.timeseries import interp_valid, runs, unwrap_columns
from robot_ctl.analysis.trial import Trial
from robot_ctl.config.robot import Geometry
from robot_ctl.errors import DataError, UsageError
from robot_ctl.hal.units import RAD_PER_TICK
from robot_ctl.model.kinematics import feet_in_module, module_chain

UP_AXES = ("auto", "x", "y", "z")
MIN_MARKERS = 2
# A marker this far from the fitted shape is an outlier (a label swap, a ghost): left out, refit.
OUTLIER_M = 0.02
OUTLIER_RATIO = 3.0  # ... and this many times the frame's median marker distance
# Two coordinates whose 5–95 % spreads are both below this are ambiguous as the vertical.
AMBIGUOUS_SPREAD_M = 0.03
AMBIGUOUS_RATIO = 3.0  # ... and within this factor of the least varying one
LARGE_RESIDUAL_M = 0.02
NOISY_RESIDUAL_M = 0.001  # above this the marker noise shows in the slip paths


CHUNK_FRAMES = 8192
"""Mocap frames fitted at a time: the per-frame temporaries (module chain, fits, feet) then take
a few MB whatever the trial's length, instead of tens of frame-sized arrays at once (21 MB
each for 10 minutes at 360 FPS, n = 6); every frame's result is the same either way."""

LAG_FRAMES = 1500
"""Mocap frames of the gait (evenly spread, three or more module markers) that `marker_lag`
fits at each trial delay."""

COMMANDED_STILL_RAD = 2 * RAD_PER_TICK
"""With commanded joints, `frozen_frames` counts a joint as moved only past this: a standing
AX-12A does not start for a goal change within its compliance margin (1 tick), so the robot
stands still, its markers repeating bit for bit, while its commands creep (the ramps' starts)."""

MEASURED_STILL_RAD = 1.5 * RAD_PER_TICK
"""With measured joints, `frozen_frames` counts a joint as moved only past this: the readback of
a standing AX-12A flickers between two adjacent ticks (a shaft at a tick's edge, or creeping
within one), and interpolated between sparse readbacks the angle of a still joint changes by up
to one tick while its markers repeat bit for bit (`run --sim --hz 33`: up to 0.9 tick at the
gait start and the ramps' ends). Past 1.5 ticks two readbacks differ by two ticks or more."""

MAX_BODY_SPEED_M_S = 3.0
"""A CoG faster than this between two mocap frames is no walk of the robot (it walks under
1 m/s; marker noise of 0.5 mm at 360 FPS is about 0.1 m/s of CoG): the frames are bad."""


@dataclass(frozen=True, eq=False)
class TrackInputs:
    """What a `BodyTrack` computes its markers and feet from when asked (the arrays themselves,
    not copies): Motive's module markers (F, n, 3) and foot markers (F, n, 2, 3; None without),
    m; the joint angles and the servo indices of the retraction joints; the robot's geometry."""

    modules: np.ndarray
    feet: np.ndarray | None
    joints: Joints
    retract_index: np.ndarray
    geometry: Geometry


@dataclass(frozen=True)
class BodyTrack:
    """Body motion per mocap frame (F frames, n modules), trial frame, SI units.

    t (F,): s from the gait start. centres (F, n, 2): measured, else fitted. filled (F, n):
    centre taken from the fit. valid (F,): the frame has a pose (≥ 2 module markers). cog
    (F, 2), heading (F,) (unwrapped), module_heading (F, n) (unwrapped): rad. residual (F,): RMS
    distance of the markers from the fitted shape (m). rejected: marker samples left out as
    outliers (more than `OUTLIER_M` from the first fit), `outliers` (F, n) which; stale (F,):
    frames left out as stale repeats (`frozen_frames`), `frozen` their count. up_axis: Motive's
    vertical. origin / rotation: the trial frame is R(−rotation)(ground − origin).
    `markers` (F, n, 2) and the foot tips (`module_feet`, `feet`) are computed from `inputs`
    when asked, not kept (for 10 minutes at 360 FPS and n = 6, 21 and 41 MB).
    """

    t: np.ndarray
    centres: np.ndarray
    filled: np.ndarray
    valid: np.ndarray
    cog: np.ndarray
    heading: np.ndarray
    module_heading: np.ndarray
    feet_from_markers: bool
    residual: np.ndarray
    rejected: int
    outliers: np.ndarray
    stale: np.ndarray
    up_axis: str
    origin: np.ndarray
    rotation: float
    notes: tuple[str, ...]
    inputs: TrackInputs = field(repr=False, compare=False)

    @property
    def frozen(self) -> int:
        """Number of frames left out as stale repeats."""
        return int(self.stale.sum())

    @property
    def no_markers(self) -> int:
        """Frames without a pose for lack of markers (fewer than two module markers seen), not
        counting the stale frames, which are left out for another reason."""
        return int((~self.valid & ~self.stale).sum())

    def pose_at(self, t_query: np.ndarray, max_gap_s: float) -> np.ndarray:
        """(…, 3) CoG x, y and heading at `t_query` (s), NaN across gaps longer than max_gap_s."""
        values = np.column_stack((self.cog, self.heading))
        return interp_valid(t_query, self.t, values, self.valid, max_gap_s)

    @property
    def markers(self) -> np.ndarray:
        """(F, n, 2) measured module markers (m, trial frame), NaN where missing or left out
        (stale frames, outliers); computed on each call."""
        raw = self.inputs.modules
        out = np.empty((*raw.shape[:-1], 2))
        for sl in _frame_slices(raw.shape[0], CHUNK_FRAMES):
            ground = ground_plane(raw[sl], self.up_axis)
            ground[self.stale[sl, None] | self.outliers[sl]] = np.nan
            out[sl] = _to_trial(ground, self.origin, self.rotation)
        return out

    def module_feet(self, module: int) -> np.ndarray:
        """(F, 2, 2) foot tips of module `module` (0-based), [side (0 left), xy], m, trial
        frame: from the foot markers when `feet_from_markers`, else from the module's centre,
        heading and retraction angle (the module docstring). Computed on each call."""
        inputs = self.inputs
        out = np.empty((self.t.size, 2, 2))
        column = slice(module, module + 1)
        for sl in _frame_slices(self.t.size, CHUNK_FRAMES):
            if self.feet_from_markers:
                assert inputs.feet is not None
                ground = ground_plane(inputs.feet[sl, module], self.up_axis)
                out[sl] = _to_trial(ground, self.origin, self.rotation)
                continue
            # Contiguous, as the whole track's columns were: numpy's SIMD sin and cos differ
            # from its strided loops in the last bit.
            out[sl] = _kinematic_feet(
                np.ascontiguousarray(self.centres[sl, column]),
                np.ascontiguousarray(self.module_heading[sl, column]),
                inputs.joints.at(self.t[sl], inputs.retract_index[column]),
                inputs.geometry,
            )[:, 0]
        return out

    @property
    def feet(self) -> np.ndarray:
        """(F, n, 2, 2) every foot tip, [module, side (0 left), xy] (`module_feet`), m, trial
        frame; computed on each call: take `module_feet` for a module's alone."""
        return np.stack([self.module_feet(i) for i in range(self.centres.shape[1])], axis=1)


def ground_plane(points: np.ndarray, up_axis: str) -> np.ndarray:
    """(…, 2) ground-plane coordinates (float64) of (…, 3) Motive points (float32 as NatNet sends
    them, or float64) for the given vertical axis. Float64 out: the fits that use them would
    otherwise run in float32 (numpy's promotion rules keep a float32 array's type)."""
    if up_axis == "z":
        return points[..., :2].astype(np.float64)
    if up_axis == "y":
        return np.stack((points[..., 0], -points[..., 2]), axis=-1).astype(np.float64)
    if up_axis == "x":
        return points[..., 1:3].astype(np.float64)
    raise ValueError(f"up axis must be x, y or z, got {up_axis!r}")


_HORIZONTAL = {"z": slice(0, 2), "y": slice(0, 3, 2), "x": slice(1, 3)}
"""Motive's coordinates that `ground_plane` takes for each vertical axis, as a view's slice."""


def horizontal(points: np.ndarray, up_axis: str) -> np.ndarray:
    """A view of the two coordinates of (…, 3) Motive points that `ground_plane` maps onto the
    ground plane (as sent, without its float64 copy and sign): equal where the ground-plane
    points are equal, and NaN where they are."""
    return points[..., _HORIZONTAL[up_axis]]


def _to_trial(points: np.ndarray, origin: np.ndarray, rotation: float) -> np.ndarray:
    """(…, 2) ground-plane points (m) in the trial frame: R(−rotation)(points − origin)."""
    c, s = math.cos(-rotation), math.sin(-rotation)
    shifted = points - origin
    return np.stack(
        (c * shifted[..., 0] - s * shifted[..., 1], s * shifted[..., 0] + c * shifted[..., 1]),
        axis=-1,
    )


def detect_up_axis(points: np.ndarray) -> tuple[str, str | None]:
    """The vertical axis of (…, 3) marker points (NaN allowed): the least varying coordinate.

    Returns (axis, note). Two coordinates that both spread under AMBIGUOUS_SPREAD_M and within a
    factor AMBIGUOUS_RATIO of each other are ambiguous: then z is preferred (a tilted floor or
    markers at uneven heights make a z-up vertical vary more than a narrow walk's sideways
    sway) and the note says so. Without the ratio test a straight leg gait in Motive's Y-up
    frame (sideways 2 cm, vertical 1.6 mm) was taken as z up (audit18_analysis 2).
    """
    flat = _finite_points(points, 200_000)
    if flat.shape[0] < 2:
        return "z", "too few marker samples to find the vertical axis: assumed z up"
    spread = np.percentile(flat, 95, axis=0) - np.percentile(flat, 5, axis=0)
    order = np.argsort(spread)
    axis = "xyz"[order[0]]
    least, next_least = spread[order[0]], spread[order[1]]
    if next_least < AMBIGUOUS_SPREAD_M and next_least < AMBIGUOUS_RATIO * least:
        pair = {"xyz"[order[0]], "xyz"[order[1]]}
        chosen = "z" if "z" in pair else axis
        return chosen, (
            f"the vertical axis is ambiguous (markers spread under {AMBIGUOUS_SPREAD_M * 100:g} cm "
            f"along both {' and '.join(sorted(pair))}, alike): assumed {chosen} up; pass --up-axis"
        )
    return axis, None


def _frame_slices(frames: int, chunk: int | None) -> list[slice]:
    """Consecutive slices of `chunk` frames covering `frames` (one slice for None)."""
    step = max(int(chunk), 1) if chunk else max(frames, 1)
    return [slice(start, min(start + step, frames)) for start in range(0, frames, step)]


def _finite_points(points: np.ndarray, most: int) -> np.ndarray:
    """The finite rows of `points` (…, 3) flattened in order, every k-th of them (k = count //
    `most` + 1) when there are more than `most`: a few frames at a time, no copy of them all."""
    if points.ndim < 2 or points.size == 0:
        return points.reshape(-1, 3)[:0]
    blocks = points.reshape(points.shape[0], -1, 3)
    slices = _frame_slices(blocks.shape[0], CHUNK_FRAMES)

    def finite(sl: slice) -> np.ndarray:
        block = blocks[sl].reshape(-1, 3)
        return block[np.isfinite(block).all(axis=1)]

    count = sum(int(np.isfinite(blocks[sl]).all(axis=-1).sum()) for sl in slices)
    step = count // most + 1 if count > most else 1
    kept, seen = [], 0
    for sl in slices:
        rows = finite(sl)
        kept.append(rows[(-seen) % step :: step])  # global ranks 0, step, 2 step, …
        seen += rows.shape[0]
    return np.concatenate(kept) if kept else np.empty((0, 3))


def joint_angles_at(
    trial: Trial, joints: Joints, t_query: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Body angles (Q, n − 1) and retraction angles (Q, n) at times `t_query` (s), rad."""
    jm = trial.jointmap
    return joints.at(t_query, jm.body_index), joints.at(t_query, jm.retract_index)


def repeated_frames(points: np.ndarray) -> np.ndarray:
    """(F,) True for frames whose markers `points` (F, n, d; m, NaN missing) equal the previous
    frame's bit for bit (NaN where it was NaN); the first frame is never a repeat."""
    frames = points.shape[0]
    out = np.zeros(frames, dtype=bool)
    for sl in _frame_slices(max(frames - 1, 0), CHUNK_FRAMES):  # bool temporaries only
        now, before = points[sl.start + 1 : sl.stop + 1], points[sl]
        both_nan = np.isnan(now) & np.isnan(before)
        out[sl.start + 1 : sl.stop + 1] = np.all((now == before) | both_nan, axis=(1, 2))
    return out


def frozen_frames(
    ground: np.ndarray,
    angles_at: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    walking: np.ndarray,
    min_change_rad: float = MEASURED_STILL_RAD,
) -> np.ndarray:
    """(F,) True for frames whose module markers `ground` (F, n, 2; or `horizontal`'s view)
    equal the previous frame's bit for bit although, since the last frame that differed, the
    body angles changed by more than `min_change_rad` (rad), or the retraction angles did
    while the robot walked (`walking` (F,): inside the gait; counted from the first walking
    frame, since the ramps turn the legs with every foot down, which need not move the body):
    real markers would have moved, and camera noise alone makes two frames differ. Measured
    from the last distinct frame, so that a slow gait's repeats are caught too. A gait that
    moves no joint (body0 with still legs) stands still: its markers may repeat.
    `angles_at(rows)`: the body (R, n − 1) and retraction (R, n) angles (rad) at frames `rows`
    (R,), asked only of the repeats and the frames they are compared with. `min_change_rad`:
    `COMMANDED_STILL_RAD` or `MEASURED_STILL_RAD` for the joints' source."""
    frames = ground.shape[0]
    out = np.zeros(frames, dtype=bool)
    if frames < 2:
        return out
    same = repeated_frames(ground)
    # The first frame of each run of repeats: where each frame's markers were last new.
    index = np.arange(frames)
    last_new = np.maximum.accumulate(np.where(same, 0, index))
    walking = np.asarray(walking, dtype=bool)
    # ... and for the retraction the first walking frame of a run that began before the gait.
    walk_start = np.maximum.accumulate(np.where(walking & ~np.r_[False, walking[:-1]], index, 0))
    for sl in _frame_slices(frames, CHUNK_FRAMES):  # a repeat of no marker at all says nothing
        same[sl] &= np.isfinite(ground[sl]).any(axis=(1, 2))
    rows = np.flatnonzero(same)
    for sl in _frame_slices(rows.size, CHUNK_FRAMES):
        later = rows[sl]
        new = last_new[later]
        since = np.maximum(new, walk_start[later])
        body, retract = angles_at(np.concatenate((later, new, since)))
        count = later.size
        moving = np.zeros(count, dtype=bool)
        if body.shape[1]:
            change = body[:count] - body[count : 2 * count]
            moving |= np.abs(change).max(axis=1) > min_change_rad
        if retract.shape[1]:
            change = retract[:count] - retract[2 * count :]
            moving |= (np.abs(change).max(axis=1) > min_change_rad) & walking[later]
        out[later] = moving
    return out


def fit_poses(
    shape: np.ndarray, measured: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares 2-D rigid fits of `shape` (F, n, 2) onto `measured` (F, n, 2, NaN missing).

    Returns rotation φ (F,) rad, translation (F, 2), visible-marker count (F,) and RMS residual
    (F,) m; frames with fewer than two markers get NaN.
    """
    visible = np.isfinite(measured).all(axis=-1)
    count = visible.sum(axis=1)
    w = visible.astype(float)
    safe = np.where(count > 0, count, 1)[:, None]
    m = np.where(visible[..., None], measured, 0.0)
    s_mean = (shape * w[..., None]).sum(axis=1) / safe
    m_mean = m.sum(axis=1) / safe
    a = shape - s_mean[:, None, :]
    b = m - m_mean[:, None, :]
    dot = (w * (a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1])).sum(axis=1)
    cross = (w * (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])).sum(axis=1)
    phi = np.arctan2(cross, dot)
    c, s = np.cos(phi), np.sin(phi)
    translation = m_mean - np.stack(
        (c * s_mean[:, 0] - s * s_mean[:, 1], s * s_mean[:, 0] + c * s_mean[:, 1]), axis=-1
    )
    fitted = _apply(shape, phi, translation)
    sq = np.where(visible, ((fitted - m) ** 2).sum(axis=-1), 0.0)
    residual = np.sqrt(sq.sum(axis=1) / safe[:, 0])
    bad = count < MIN_MARKERS
    phi[bad] = np.nan
    translation[bad] = np.nan
    residual[bad] = np.nan
    return phi, translation, count, residual


def _apply(points: np.ndarray, phi: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Rotate (F, P, 2) points by φ (F,) and add translation (F, 2)."""
    c = np.cos(phi)[:, None]
    s = np.sin(phi)[:, None]
    x, y = points[..., 0], points[..., 1]
    return np.stack(
        (c * x - s * y + translation[:, None, 0], s * x + c * y + translation[:, None, 1]), axis=-1
    )


def _lag_rows(trial: Trial, visible: np.ndarray) -> np.ndarray:
    """Up to `LAG_FRAMES` gait frames (evenly spread) where `visible` (F,) holds, each with module
    markers other than the frame before's: a repeat is a stale frame (`track_body` leaves them
    out), an earlier shape that would fit a longer delay (review23b: 35.2 ms for 30 with 30 ms
    of every 100 ms stale), or the same markers again, which tell nothing new."""
    t = trial.t_mocap_s
    gait_t = trial.t_cmd_s[trial.gait_mask]
    fresh = ~repeated_frames(trial.markers.modules)
    rows = np.flatnonzero(visible & fresh & (t >= gait_t[0]) & (t <= gait_t[-1]))
    return rows[:: max(1, math.ceil(rows.size / LAG_FRAMES))]


def _commanded_body(trial: Trial, times: np.ndarray, lag_s: float) -> np.ndarray:
    """(Q, n − 1) commanded body angles (rad) `lag_s` (s) late at `times` (s)."""
    goal = trial.cmd.goal_rad
    columns = [
        np.interp(times - lag_s, trial.t_cmd_s, goal[:, k]) for k in trial.jointmap.body_index
    ]
    return np.column_stack(columns) if columns else np.zeros((times.size, 0))


def _shape_cost(trial: Trial, ground: np.ndarray, times: np.ndarray, lag_s: float) -> float:
    """Mean squared residual (m², each clipped at `OUTLIER_M` so that a mislabelled marker does
    not pull it) of the commanded shape `lag_s` late fitted to ground-plane markers (Q, n, 2)."""
    shape, _ = module_chain(
        _commanded_body(trial, times, lag_s), trial.robot.geometry.module_length_m
    )
    _, _, _, residual = fit_poses(shape, ground)
    return float(np.nanmean(np.minimum(residual, OUTLIER_M) ** 2))


def marker_lag(trial: Trial) -> tuple[float, int, str]:
    """The delay (s) of the body joints behind their commands that best fits the module markers:
    the one that minimises the residual of the commanded shape, that late, fitted to up to
    `LAG_FRAMES` gait frames with three or more markers; the frames used; and the vertical axis
    whose ground plane the shape fits best (the fit needs it before `track_body` is told one).
    NaN when too few frames, no body joint, or no minimum within `joints.LAG_SEARCH_S`."""
    raw = trial.markers.modules
    rows = _lag_rows(trial, np.isfinite(raw).all(axis=-1).sum(axis=1) >= 3)
    if rows.size < 10 or trial.jointmap.body_index.size == 0:
        return math.nan, int(rows.size), detect_up_axis(raw)[0]
    times = trial.t_mocap_s[rows]
    planes = {axis: ground_plane(raw[rows], axis) for axis in ("z", "y", "x")}
    typical = joints_mod.COMPLIANCE_SLOPE_RAD / joints_mod.NO_LOAD_RAD_S  # the model's 27 ms
    up_axis = min(planes, key=lambda axis: _shape_cost(trial, planes[axis], times, typical))
    lags = joints_mod.lag_grid()
    cost = np.array([_shape_cost(trial, planes[up_axis], times, lag) for lag in lags.tolist()])
    return joints_mod.best_lag(lags, cost), int(rows.size), up_axis


def foot_marker_lag(trial: Trial, body_lag_s: float, up_axis: str | None) -> tuple[float, int]:
    """The delay (s) of the retraction joints behind their commands that best fits the foot
    markers while the feet swing (in the air a foot is where its leg puts it; in stance it may
    slip): the kinematic feet of the module poses (fitted with the body `body_lag_s` late) and
    the commanded retraction that late, against the foot markers, over the frames from 0.1 s
    after each commanded lift-off to the next commanded touchdown; and the foot samples used.
    NaN without foot markers or minimum."""
    feet = trial.markers.feet
    if feet is None:
        return math.nan, 0
    raw = trial.markers.modules
    axis = up_axis or detect_up_axis(raw)[0]
    t = trial.t_mocap_s
    gait = trial.gait_mask
    t_gait = trial.t_cmd_s[gait]
    n = trial.n_modules
    swinging = np.zeros((t.size, n, 2), dtype=bool)
    for side, contact in enumerate((trial.cmd.contact_l[gait], trial.cmd.contact_r[gait])):
        if contact.ndim != 2 or contact.shape[1] != n:
            return math.nan, 0
        for i in range(n):
            starts, ends = runs(contact[:, i] == 0)
            for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
                if a > 0 and b < t_gait.size:
                    swinging[:, i, side] |= (t >= t_gait[a] + 0.1) & (t <= t_gait[b])
    seen = np.isfinite(feet).all(axis=-1) & swinging
    rows = _lag_rows(
        trial, (np.isfinite(raw).all(axis=-1).sum(axis=1) >= 2) & seen.any(axis=(1, 2))
    )
    used = int(seen[rows].sum())
    if used < 10:
        return math.nan, used
    times = t[rows]
    ground = ground_plane(raw[rows], axis)
    foot_ground = ground_plane(feet[rows], axis)
    geometry = trial.robot.geometry
    shape, shape_heading = module_chain(
        _commanded_body(trial, times, body_lag_s), geometry.module_length_m
    )
    phi, translation, _, _ = fit_poses(shape, ground)
    centres = _apply(shape, phi, translation)
    heading = phi[:, None] + shape_heading
    mask = seen[rows]
    lags = joints_mod.lag_grid()
    cost = np.empty(lags.size)
    goal = trial.cmd.goal_rad
    retract_index = trial.jointmap.retract_index
    for j, lag in enumerate(lags.tolist()):
        theta = np.column_stack(
            [np.interp(times - lag, trial.t_cmd_s, goal[:, k]) for k in retract_index]
        )
        kinematic = _kinematic_feet(centres, heading, theta, geometry)
        distance = np.linalg.norm(kinematic - foot_ground, axis=-1)[mask]
        cost[j] = float(np.nanmean(np.minimum(distance, OUTLIER_M) ** 2))
    return joints_mod.best_lag(lags, cost), used


def _lag_notes(joints: Joints) -> list[str]:
    """What the report says of the servo lag the commanded `joints` were made late by."""
    lag = joints.lag
    if joints.source != "commanded" or lag is None:
        return []
    moving = [k for k in joints_mod.KINDS if lag.source.get(k) not in ("still", "unknown")]
    modelled = [joints_mod.KIND_NAMES[k] for k in moving if lag.through_model(k)]
    shifted = [joints_mod.KIND_NAMES[k] for k in moving if not lag.through_model(k)]
    how = ""
    if modelled:
        how += (
            f"; the {' and '.join(modelled)} commands passed through the AX-12A servo model, "
            "which lags and at speed falls short as the servos do, then delayed by the lag "
            "beyond the model's own"
        )
    if shifted:
        how += f"; the {' and '.join(shifted)} commands shifted by their lag"
    notes = [
        f"joint angles from the commands, made as late as the servos' estimated lag behind them"
        f"{how}: {lag.describe()}"
    ]
    assumed = [joints_mod.KIND_NAMES[k] for k in lag.assumed]
    if assumed:
        notes.append(
            f"{joints_mod.ASSUMED_LAG_NOTE} for the {' and '.join(assumed)} joints (no /state "
            "readback while they move tells it, nor the module markers): the AX-12A model's is "
            "assumed, and the stance windows and feet, hence every slip figure, rest on it; read "
            "them as estimates, not as measurements to set against the model (record with "
            "`run --hz 200` or less for the measured joints)"
        )
    return notes


def track_body(
    trial: Trial,
    up_axis: str = "auto",
    max_gap_s: float = 0.05,
    joints: Joints | None = None,
    feet: str = "auto",
    chunk_frames: int | None = CHUNK_FRAMES,
) -> BodyTrack:
    """Fit the shape of the joint angles to every mocap frame and express everything in the
    trial frame. `joints`: measured or commanded angles (default: commanded). `feet`: "auto"
    (foot markers when the marker map has them), "markers" or "kinematic" (from the joints even
    when there are foot markers; "markers" on a trial without them is a UsageError).
    `max_gap_s` bridges missing frames at the gait start. `chunk_frames`: frames fitted at a
    time (None: all at once; the same track either way).
    """
    joints = joints or commanded_joints(trial)
    notes: list[str] = []
    raw = trial.markers.modules
    if up_axis not in UP_AXES:
        raise ValueError(f"up_axis must be one of {UP_AXES}, got {up_axis!r}")
    if feet not in ("auto", "markers", "kinematic"):
        raise ValueError(f"feet must be auto, markers or kinematic, got {feet!r}")
    if feet == "markers" and trial.markers.feet is None:
        raise UsageError(
            f"--feet markers: {trial.path} has no foot markers in its marker map "
            f"({trial.marker_map.source})",
            "pass --feet kinematic (or --feet auto) to take the feet from the module markers "
            "and the joint angles; or name the foot markers in the trial metadata "
            "(foot_marker_ids)",
        )
    if up_axis == "auto":
        up_axis, note = detect_up_axis(raw)
        if note:
            notes.append(note)
    frames = raw.shape[0]
    slices = _frame_slices(frames, chunk_frames)
    t = trial.t_mocap_s
    commanded = joints.source == "commanded"
    notes.extend(_lag_notes(joints))
    gait_t = trial.t_cmd_s[trial.gait_mask]
    walking = (t > gait_t[0]) & (t <= gait_t[-1])
    still = COMMANDED_STILL_RAD if commanded else MEASURED_STILL_RAD
    # The ground-plane markers and the joint angles are made a chunk of frames at a time where
    # they are used (for 10 minutes, 21 and 19 MB as whole arrays); the same values.
    frozen = frozen_frames(
        horizontal(raw, up_axis),
        lambda rows: joint_angles_at(trial, joints, t[rows]),
        walking,
        still,
    )
    if frozen.any():
        cause = (
            "the joint angles are the commands, which the servos follow late: most likely the "
            "robot stood still while its commands moved; else the mocap stream re-sent old "
            "positions"
            if commanded
            else "the mocap stream re-sent old positions"
        )
        notes.append(
            f"{int(frozen.sum())} of {t.size} mocap frames repeat the previous frame's markers "
            f"exactly while the robot walks or bends: left out as stale ({cause})"
        )
    geometry = trial.robot.geometry
    n = raw.shape[1]
    centres = np.empty((frames, n, 2))
    module_heading = np.empty((frames, n))
    heading = np.empty(frames)
    cog = np.empty((frames, 2))
    residual = np.empty(frames)
    valid = np.empty(frames, dtype=bool)
    filled = np.empty((frames, n), dtype=bool)
    outliers = np.empty((frames, n), dtype=bool)
    for sl in slices:
        ground = ground_plane(raw[sl], up_axis)
        ground[frozen[sl]] = np.nan
        _fit_frames(
            joints.at(t[sl], trial.jointmap.body_index),
            ground,
            geometry.module_length_m,
            (centres[sl], module_heading[sl], heading[sl], cog[sl], residual[sl], valid[sl]),
            (filled[sl], outliers[sl]),
        )
    rejected = int(outliers.sum())
    if rejected:
        notes.append(
            f"{rejected} module marker samples more than {100 * OUTLIER_M:g} cm from "
            "the fitted shape left out (label swaps, ghost markers, or joints not where assumed)"
        )

    # Trial frame: origin at the CoG at τ_b = 0, x along the heading there.
    start = interp_valid(np.array([0.0]), t, np.column_stack((cog, heading)), valid, max_gap_s)[0]
    if not np.isfinite(start).all():
        later = np.flatnonzero(valid & (t >= 0))
        first = later[0] if later.size else (np.flatnonzero(valid)[0] if valid.any() else None)
        if first is None:
            raise_no_pose(trial)
        start = np.array([*cog[first], heading[first]])
        notes.append(
            f"no mocap pose at the gait start: the trial frame is set at t = {t[first]:.3f} s"
        )
    origin, rotation = start[:2], float(start[2])
    for sl in slices:  # in place: the measured-else-fitted centres are not needed any more
        centres[sl] = _to_trial(centres[sl], origin, rotation)
    module_heading -= rotation
    module_heading = unwrap_columns(module_heading, np.broadcast_to(valid[:, None], (frames, n)))
    heading_t = unwrap_columns(heading - rotation, valid)
    marker_feet = trial.markers.feet
    from_markers = marker_feet is not None and feet != "kinematic"
    jumps, fastest = _body_jumps(t, cog, valid)
    if jumps:
        notes.append(
            f"{jumps} mocap frame(s) put the body more than {MAX_BODY_SPEED_M_S:g} m/s from the "
            f"frame before (up to {fastest:.1f} m/s; the robot walks under 1 m/s): mocap data "
            "there are unreliable (stale or mislabelled frames, a stalled OptiTrack), and so are "
            "slip figures near them"
        )
    med = float(np.nanmedian(residual)) if valid.any() else math.nan
    if math.isfinite(med) and med > LARGE_RESIDUAL_M:
        notes.append(
            f"the markers sit {100 * med:.1f} cm (median) from the commanded shape: check the "
            "marker map (--markers), the robot config (--robot) and the vertical (--up-axis)"
        )
    elif math.isfinite(med) and med > NOISY_RESIDUAL_M:
        cause = (
            "the joint angles are the commands, which the servos follow late and, at speed, "
            "short: most likely the shape's error; else marker noise, or markers off the module "
            "centres"
            if commanded
            else "marker noise, or markers off the module centres"
        )
        notes.append(
            f"the markers sit {1000 * med:.1f} mm (median) from the fitted shape ({cause}): if "
            "it is noise, slip paths, which add up small motions, read long (1 mm of noise: "
            "about +13 % on leg30); step lengths do not"
        )
    return BodyTrack(
        t=t,
        centres=centres,
        filled=filled,
        valid=valid,
        cog=_to_trial(cog, origin, rotation),
        heading=heading_t,
        module_heading=module_heading,
        feet_from_markers=from_markers,
        residual=residual,
        rejected=rejected,
        outliers=outliers,
        stale=frozen,
        up_axis=up_axis,
        origin=origin,
        rotation=rotation,
        notes=tuple(notes),
        inputs=TrackInputs(raw, marker_feet, joints, trial.jointmap.retract_index, geometry),
    )


def _fit_frames(
    body: np.ndarray,
    ground: np.ndarray,
    module_length_m: float,
    out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    masks: tuple[np.ndarray, np.ndarray],
) -> None:
    """Pose fit of a run of frames (see `track_body`): body angles (f, n − 1) rad, ground-plane
    module markers (f, n, 2) m, NaN missing, whose outliers are set to NaN in place. Writes the
    centres (f, n, 2), module headings (f, n), heading (f,), CoG (f, 2), RMS residual (f,) and
    valid (f,) into `out`, and into `masks` which centres were filled from the fit and which
    markers were left out as outliers (f, n)."""
    centres, module_heading, heading, cog, residual, valid = out
    filled, left_out = masks
    shape, shape_heading = module_chain(body, module_length_m)
    phi, translation, _count, res = fit_poses(shape, ground)
    # One robust pass: a marker far from the fitted shape while the others of its frame fit (a
    # label swap, a ghost) is dropped and the frame refitted; a frame whose markers are all off
    # together (the joints not where assumed) keeps them, as does one left with < 2 markers.
    fitted = _apply(shape, np.nan_to_num(phi), np.nan_to_num(translation))
    distance = np.linalg.norm(fitted - ground, axis=-1)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # frames without markers: all-NaN rows
        typical = np.nanmedian(distance, axis=1)
    outliers = (
        np.isfinite(distance)
        & (distance > OUTLIER_M)
        & (distance > OUTLIER_RATIO * np.nan_to_num(typical, nan=np.inf)[:, None])
        & np.isfinite(phi)[:, None]
    )
    left = np.isfinite(ground).all(axis=-1) & ~outliers
    outliers &= (left.sum(axis=1) >= MIN_MARKERS)[:, None]
    if outliers.any():
        ground[outliers] = np.nan
        phi, translation, _count, res = fit_poses(shape, ground)
    swapped = _swapped_labels(shape, ground, res)
    if swapped.any():
        ground[swapped] = np.nan
        outliers |= swapped
        phi, translation, _count, res = fit_poses(shape, ground)
    ok = np.isfinite(phi)
    fitted = _apply(shape, np.nan_to_num(phi), np.nan_to_num(translation))
    visible = np.isfinite(ground).all(axis=-1)
    points = np.where(visible[..., None], ground, fitted)
    points[~ok] = np.nan
    centres[...] = points
    module_heading[...] = phi[:, None] + shape_heading
    heading[...] = phi + shape_heading.mean(axis=1)
    cog[...] = points.mean(axis=1)
    residual[...] = res
    valid[...] = ok
    filled[...] = ok[:, None] & ~visible
    left_out[...] = outliers


SWAP_SEARCH_MAX_MODULES = 4
"""`_swapped_labels` looks for label swaps only on robots of this many modules or fewer, and only
in frames that show every marker (fewer markers fit other bends of the chain as well)."""


def _swapped_labels(shape: np.ndarray, ground: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """(f, n) the two module markers of each frame whose labels Motive exchanged, on a robot of
    three or four modules: frames showing every marker that fit `shape` (f, n, 2) badly (RMS
    `residual` (f,) over OUTLIER_M) but under OUTLIER_M, and OUTLIER_RATIO times better, once
    two of their markers `ground` (f, n, 2) trade places. There two swapped markers are half of
    them, and the median rule cannot tell them from the rest (n = 3: a 0.5 s swap raised the
    slip path by 60 %, unsaid)."""
    out = np.zeros(ground.shape[:2], dtype=bool)
    n = ground.shape[1]
    if n > SWAP_SEARCH_MAX_MODULES:
        return out  # the median rule finds two swapped markers among five or more
    visible = np.isfinite(ground).all(axis=-1)
    bad = np.flatnonzero(np.isfinite(residual) & (residual > OUTLIER_M) & visible.all(axis=1))
    if bad.size == 0:
        return out
    markers, shapes = ground[bad], shape[bad]
    best = residual[bad].copy()
    pair = np.full((bad.size, 2), -1)
    for i in range(n):
        for j in range(i + 1, n):
            if n == 3 and (i, j) == (0, 2):
                continue  # three markers end for end are the chain bent the other way: no swap
            exchanged = markers.copy()
            exchanged[:, [i, j]] = markers[:, [j, i]]
            fit = fit_poses(shapes, exchanged)[3]
            better = visible[bad, i] & visible[bad, j] & np.isfinite(fit) & (fit < best)
            best[better] = fit[better]
            pair[better] = (i, j)
    found = (pair[:, 0] >= 0) & (best < OUTLIER_M) & (OUTLIER_RATIO * best < residual[bad])
    rows = bad[found]
    out[rows, pair[found, 0]] = True
    out[rows, pair[found, 1]] = True
    return out


def _kinematic_feet(
    centres: np.ndarray, module_heading: np.ndarray, retract: np.ndarray, geometry: Geometry
) -> np.ndarray:
    """Foot tips (f, n, 2, 2) m from trial-frame module centres (f, n, 2), module headings
    (f, n) and retraction angles (f, n) rad (see the module docstring)."""
    offsets = feet_in_module(retract, -retract, geometry.leg_length_m)
    offsets[..., 0] += geometry.leg_mount_x_m
    h = module_heading[..., None]
    ch, sh = np.cos(h), np.sin(h)
    ox, oy = offsets[..., 0], offsets[..., 1]
    return centres[:, :, None, :] + np.stack((ch * ox - sh * oy, sh * ox + ch * oy), -1)


def _body_jumps(t: np.ndarray, cog: np.ndarray, valid: np.ndarray) -> tuple[int, float]:
    """Frames whose CoG is more than MAX_BODY_SPEED_M_S from the previous valid frame's, and the
    fastest such speed (m/s)."""
    rows = np.flatnonzero(valid)
    if rows.size < 2:
        return 0, 0.0
    dt = np.diff(t[rows])
    step = np.linalg.norm(np.diff(cog[rows], axis=0), axis=1)
    speed = np.where(dt > 0, step / np.where(dt > 0, dt, 1.0), 0.0)
    fast = speed > MAX_BODY_SPEED_M_S
    return int(fast.sum()), float(speed.max()) if fast.any() else 0.0


SIMULATED_NO_MARKERS_FIX = (
    "the simulated OptiTrack sent these frames without markers: its world fell behind on a "
    "busy machine (the run's summary warned of stale frames), or its marker dropout hid them "
    "(markers: dropout_rate in the --world file, or sim mocap's --marker-dropout); record "
    "again on a quieter machine, at a lower --hz (run) or --fps (sim mocap), or with less "
    "dropout"
)
"""The fix for frames without module markers that came from `run --sim`'s simulated OptiTrack
(`Trial.mocap_simulated`), where Motive and its marker map are not the cause."""


def raise_no_pose(trial: Trial) -> None:
    """DataError: no mocap frame has two module markers."""
    raise DataError(
        f"{trial.path}: no mocap frame shows two or more module markers "
        f"(marker map: {trial.marker_map.source}, ids {list(trial.marker_map.modules)})",
        SIMULATED_NO_MARKERS_FIX
        if trial.mocap_simulated
        else "check the marker map (--markers ID1,...,IDn) and that Motive tracked the robot",
    )
