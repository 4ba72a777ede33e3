"""The analysis in bounded memory gives the results of computing everything at once: the body
track fitted a few frames at a time, the smoothed foot paths computed only where sampled, the
joint angles of a few servos, the vertical axis from the markers a few frames at a time."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from robot_ctl.analysis import load_trial
from robot_ctl.analysis import track as track_mod
from robot_ctl.analysis.decode import CmdDecoder, MocapDecoder, StateDecoder
from robot_ctl.analysis.joints import choose_joints
from robot_ctl.analysis.markers import dense_markers
from robot_ctl.analysis.mcapscan import TopicPayloads, read_topics
from robot_ctl.analysis.stream import decode_topics
from robot_ctl.analysis.timeseries import symmetric_smooth
from robot_ctl.analysis.track import BodyTrack, detect_up_axis, track_body
from robot_ctl.record import open_trial
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


def _same(a: object, b: object) -> bool:
    """Arrays of the same dtype and shape, NaN at the same places and the other values bit for
    bit (signed zeros too; a NaN's sign bit, which no result shows, may differ with how numpy's
    vector loops split an array); anything else equal."""
    if not isinstance(a, np.ndarray):
        return a == b
    if not isinstance(b, np.ndarray) or a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.kind != "f":
        return a.tobytes() == b.tobytes()
    nan = np.isnan(a)
    return bool((nan == np.isnan(b)).all()) and a[~nan].tobytes() == b[~nan].tobytes()


def _assert_same_track(a: BodyTrack, b: BodyTrack) -> None:
    for f in dataclasses.fields(BodyTrack):
        if f.name != "inputs":  # what the markers and feet are made from when asked
            assert _same(getattr(a, f.name), getattr(b, f.name)), f.name
    assert _same(a.markers, b.markers)
    assert _same(a.feet, b.feet)


SPECS = {
    # Occlusions, noise, a label swap (outliers refitted), stale frames, the /state readback.
    "messy": dict(
        gait="body60",
        cycles=2.0,
        noise_m=0.0003,
        occlusions=((2, 0.5, 1.5), (5, 1.0, 1.2)),
        swaps=((2, 3, 1.0, 1.3),),
        stale=((2.0, 2.2),),
        state=True,
        up_axis="y",
    ),
    # Foot markers, an occluded foot, a mocap gap.
    "feet": dict(
        gait="body60",
        cycles=2.0,
        foot_markers="grip",
        foot_occlusions=((3, 0.5, 0.9),),
        gaps=((1.5, 1.6),),
        noise_m=0.0002,
    ),
}


@pytest.fixture(scope="module", params=sorted(SPECS))
def trial_path(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("mem") / f"{request.param}.mcap"
    write_synthetic_trial(path, SyntheticSpec(**SPECS[request.param]))  # type: ignore[arg-type]
    return path


@pytest.mark.parametrize("feet", ["auto", "kinematic"])
def test_track_in_chunks_of_frames_is_the_track_of_all_frames_at_once(
    trial_path: Path, feet: str
) -> None:
    trial = load_trial(trial_path)
    joints = choose_joints(trial, "auto")
    whole = track_body(trial, joints=joints, feet=feet, chunk_frames=None)
    if trial_path.stem == "messy":  # its stale frames and label swap are found and left out
        assert whole.frozen and whole.rejected
    for chunk in (1, 7, 500):
        _assert_same_track(whole, track_body(trial, joints=joints, feet=feet, chunk_frames=chunk))


def test_up_axis_from_subsampled_markers_is_that_of_all_markers() -> None:
    rng = np.random.default_rng(3)
    points = rng.normal(size=(50_000, 6, 3)) * np.array([1.0, 0.01, 0.5])
    points[rng.random(points.shape[:2]) < 0.1] = np.nan
    flat = points.reshape(-1, 3)
    flat = flat[np.isfinite(flat).all(axis=1)]
    flat = flat[:: flat.shape[0] // 200_000 + 1]  # the former whole-array algorithm
    for chunk in (1000, 4096, 8192):
        track_mod.CHUNK_FRAMES, saved = chunk, track_mod.CHUNK_FRAMES
        try:
            got = track_mod._finite_points(points, 200_000)
        finally:
            track_mod.CHUNK_FRAMES = saved
        assert _same(got, flat)
    assert detect_up_axis(points) == ("y", None)
    assert detect_up_axis(points[:0])[0] == "z"


@pytest.mark.parametrize("every", [1, 3, 7])
def test_smoothing_only_the_kept_samples_is_slicing_the_whole_smoothing(every: int) -> None:
    rng = np.random.default_rng(5)
    values = rng.normal(size=(9, 1 + 6 * every, 2))
    values[2, 4] = np.nan
    for half in (0, 1, 3):
        full = symmetric_smooth(values, half, axis=1)
        assert _same(symmetric_smooth(values, half, axis=1, every=every), full[:, ::every].copy())


def test_angles_of_some_servos_are_those_columns_of_all(trial_path: Path) -> None:
    trial = load_trial(trial_path)
    joints = choose_joints(trial, "auto")
    t = trial.t_mocap_s
    every = joints.at(t)
    for columns in (trial.jointmap.body_index, trial.jointmap.retract_index, np.array([0])):
        assert _same(joints.at(t, columns), every[:, columns])


def test_markers_scattered_in_chunks_of_frames_are_those_scattered_at_once(
    trial_path: Path,
) -> None:
    trial = load_trial(trial_path)
    with open_trial(trial_path) as reader:
        frames = decode_topics(reader).mocap  # the flat markers, which a Trial does not keep
    whole = dense_markers(frames, trial.marker_map, chunk_frames=None)
    assert _same(whole.modules, trial.markers.modules)
    for chunk in (1, 7, 500):
        part = dense_markers(frames, trial.marker_map, chunk_frames=chunk)
        assert _same(part.modules, whole.modules)
        assert (part.feet is None) == (whole.feet is None)
        if whole.feet is not None:
            assert part.feet is not None and _same(part.feet, whole.feet)
        assert (part.occluded, part.duplicates, part.unknown) == (
            whole.occluded,
            whole.duplicates,
            whole.unknown,
        )


def test_decoders_give_the_same_arrays_when_asked_twice(trial_path: Path) -> None:
    with open_trial(trial_path) as reader:
        topics = read_topics(reader, ["/cmd", "/state", "/mocap"])

    def halves(topic: str) -> list[TopicPayloads]:
        messages = topics.get(topic) or TopicPayloads(topic, np.empty(0, np.int64), [])
        cut = len(messages) // 2
        return [
            TopicPayloads(topic, messages.log_time_ns[a:b], messages.payloads[a:b])
            for a, b in ((0, cut), (cut, len(messages)))
        ]

    cmd, state, mocap = CmdDecoder(), StateDecoder(), MocapDecoder()
    for batch in halves("/cmd"):
        cmd.add(batch)
    for batch in halves("/state"):
        state.add(batch)
    for batch in halves("/mocap"):
        mocap.add(batch)
    pairs: list[tuple[object, object]] = [
        (cmd.result(), cmd.result()),
        (state.result(), state.result()),
        (mocap.result(), mocap.result()),
    ]
    for first, second in pairs:
        for f in dataclasses.fields(first):  # type: ignore[arg-type]
            assert _same(getattr(first, f.name), getattr(second, f.name)), f.name


@pytest.mark.parametrize("up", [1, 2])
def test_the_least_varying_axis_is_vertical_even_when_the_walk_is_narrow(up: int) -> None:
    """audit18_analysis 2: a straight leg gait in Motive's Y-up frame (lateral spread 2 cm,
    vertical noise 1 mm) was taken as z up, and every slip figure came out of the wrong plane."""
    rng = np.random.default_rng(4)
    frames = 3000
    along = np.linspace(0.0, 0.7, frames)[:, None] + np.arange(6)[None, :] * -0.17
    lateral = 0.01 * np.sin(np.linspace(0, 12 * np.pi, frames))[:, None] + np.zeros((1, 6))
    vertical = 0.05 + rng.normal(0, 0.0003, (frames, 6))
    points = np.zeros((frames, 6, 3))
    points[..., 0] = along
    points[..., up] = vertical
    points[..., 3 - up] = lateral  # the other horizontal axis
    axis, note = detect_up_axis(points)
    assert axis == "xyz"[up] and note is None
    flat = points.copy()
    flat[..., 3 - up] = vertical + 0.0005  # as flat as the vertical: ambiguous, z preferred
    axis, note = detect_up_axis(flat)
    assert axis == "z" and note is not None and "pass --up-axis" in note
    tilted = np.zeros((frames, 6, 3))  # z up on a floor tilted 1° along the walk: z varies
    tilted[..., 0] = along
    tilted[..., 1] = lateral  # 2 cm of sway, more than ...
    tilted[..., 2] = 0.05 + along * math.tan(math.radians(1.0))  # ... the tilt's 1.4 cm
    assert detect_up_axis(tilted)[0] == "z"  # review18 7: "least varying" alone took y


def test_marker_positions_are_kept_as_natnet_sends_them_and_tracked_in_float64(
    trial_path: Path,
) -> None:
    """review25L: the dense module markers (a long trial's largest array, 59 MiB at 20 min)
    were float64 copies of NatNet's float32 positions; float32 holds them exactly. The ground
    plane the fits use is float64 (a float32 array would keep the fits in float32)."""
    trial = load_trial(trial_path)
    assert trial.markers.modules.dtype == np.float32
    assert track_mod.ground_plane(trial.markers.modules, "z").dtype == np.float64


@pytest.mark.parametrize("feet", ["auto", "kinematic"])
def test_feet_and_markers_made_when_asked_are_those_of_all_frames_at_once(
    trial_path: Path, feet: str
) -> None:
    """The track no longer holds its foot tips (for 20 minutes 79 MiB) nor its ground-plane
    markers (40 MiB): made a module and a chunk of frames at a time, they are the arrays the
    whole trial's computation gives."""
    trial = load_trial(trial_path)
    joints = choose_joints(trial, "auto")
    track = track_body(trial, joints=joints, feet=feet)
    geometry = trial.robot.geometry
    if track.feet_from_markers:
        assert trial.markers.feet is not None
        ground_feet = track_mod.ground_plane(trial.markers.feet, track.up_axis)
        whole = track_mod._to_trial(ground_feet, track.origin, track.rotation)
    else:
        retract = joints.at(track.t, trial.jointmap.retract_index)
        whole = track_mod._kinematic_feet(track.centres, track.module_heading, retract, geometry)
    assert _same(track.feet, whole)
    for module in range(trial.n_modules):
        assert _same(track.module_feet(module), whole[:, module])
    ground = track_mod.ground_plane(trial.markers.modules, track.up_axis)
    ground[track.stale] = np.nan
    ground[track.outliers] = np.nan
    assert int(track.outliers.sum()) == track.rejected
    assert _same(track.markers, track_mod._to_trial(ground, track.origin, track.rotation))


def test_slip_interpolated_a_few_stances_at_a_time_is_that_of_all_at_once(
    trial_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from robot_ctl.analysis import analyze_trial
    from robot_ctl.analysis import slip as slip_mod

    trial = load_trial(trial_path)
    monkeypatch.setattr(slip_mod, "STANCE_CHUNK", 1 << 30)
    whole = analyze_trial(trial).slip
    monkeypatch.setattr(slip_mod, "STANCE_CHUNK", 1)
    part = analyze_trial(trial).slip
    for f in dataclasses.fields(whole):
        if isinstance(getattr(whole, f.name), np.ndarray):
            assert _same(getattr(whole, f.name), getattr(part, f.name)), f.name


def test_state_ids_and_ticks_are_kept_in_two_bytes_as_the_same_numbers(trial_path: Path) -> None:
    from robot_ctl.analysis.decode import _compact_ints, _decode_state_json

    trial = load_trial(trial_path)
    if len(trial.state):
        assert trial.state.ids.dtype == trial.state.ticks.dtype == np.int16
        with open_trial(trial_path) as reader:
            reference = _decode_state_json(read_topics(reader, ["/state"])["/state"])
        assert np.array_equal(trial.state.ids, reference.ids)
        assert np.array_equal(trial.state.ticks, reference.ticks)
    for values, dtype in (
        ([0, 1023, -5], np.int16),
        ([40_000], np.int32),
        ([-(2**40)], np.int64),
        ([], np.int16),
    ):
        compact = _compact_ints(np.array(values, dtype=np.int64))
        assert compact.dtype == dtype and compact.tolist() == values


def test_the_nearest_contact_change_is_the_argmin_of_the_distances() -> None:
    from robot_ctl.analysis.analyze import _nearest

    rng = np.random.default_rng(6)
    for _ in range(500):
        ascending = np.sort(np.round(rng.uniform(0.0, 10.0, rng.integers(1, 30)), 1))
        times = np.round(rng.uniform(-1.0, 11.0, rng.integers(1, 30)), 1)  # ties too
        argmin = np.abs(times[:, None] - ascending[None, :]).argmin(axis=1)
        assert np.array_equal(ascending[_nearest(ascending, times)], ascending[argmin])
