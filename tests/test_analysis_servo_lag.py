"""The servos' lag behind their commands in the analysis (audit22 W1, M2, C1 and W2's stance
timing), on trials of the simulated world: `sim_backend.world.simulate_trial` drives the AX-12A
models and the world as `run --sim` does, and the trial file is written here from it as `run
--sim --record` writes one (a command per tick, 360 FPS module markers, the `/state` readback
at the rate asked), so the world's own history is the truth.

- W1: at 1000 Hz `run` reads one servo per 100 ms, the analysis falls back to the commanded
  joints, and the lateral fraction read 0.78 against a true 0.915 (body60, 6 modules, 1 Hz).
- W2: with the measured lift, touchdown was the first command tick past it (+3.0 ms) and
  lift-off the last one before it (−2.6 ms).
- M2: `servo_tracking.lag_ms` searched the body joints only: 0.0 for a leg gait.
- C1: `--feet markers` on a trial without foot markers was exit 8 with a fix naming the metadata.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from robot_ctl import messages
from robot_ctl.analysis import AnalysisOptions, analyze_trial
from robot_ctl.analysis.markers import rigid_id
from robot_ctl.analysis.stance import SHIFTED_LIFT
from robot_ctl.analysis.timeseries import runs
from robot_ctl.cli import main as cli_main
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.safety import SlewLimiter
from robot_ctl.control.trial import ticks_for_cycles
from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.gait import GaitGenerator, parse_gait
from robot_ctl.model import se2
from robot_ctl.model.kinematics import BodyShape
from robot_ctl.model.slip import angle_statistics
from robot_ctl.record import TrialRecorder
from sim_backend.synthetic_trial import (
    SyntheticSpec,
    _cmd,
    _mocap_message,
    state_body,
    write_synthetic_trial,
)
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


def _world_trial(
    path: Path, gait_name: str, hz: float, state_every_s: float | None, cycles: float = 3.0
) -> WorldTrial:
    """Simulate `gait_name` on 6 modules at 1 Hz and `hz` set points per second and write its
    trial file. `state_every_s`: one servo read back (round robin) that often, as `run` reads
    at 1000 Hz; None: every servo after every tick, as at 200 Hz."""
    freq = 1.0
    robot = load_robot(default_robot_path(6))
    gait = parse_gait(gait_name)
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
        body = state_body(j, ids, ticks, servos)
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
    stances = _true_stances(offline.world, history.t, history.joints)
    return WorldTrial(
        path, history.t, history.pose, history.joints, stances, freq, offline.world.shape
    )


def _true_stances(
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


def _true_slip(trial: WorldTrial, cycles: set[int]) -> tuple[float, float]:
    """The true fore–aft index and lateral fraction (paper Fig. 3, as `robot_ctl.analysis.slip`
    defines them) over the world's stance windows in `cycles` (0-based): each stance sampled at
    SAMPLES sub-intervals, Ψ against the medial direction in the frame of the cycle's travel."""

    def at(times: np.ndarray, values: np.ndarray) -> np.ndarray:
        return np.stack(
            [np.interp(times, trial.t, values[:, j]) for j in range(values.shape[1])], -1
        )

    bounds = np.arange(0, 10) / trial.freq_hz
    psi, weight = [], []
    bl = 1.02
    for module, side, on, off in trial.stances:
        cycle = math.floor(0.5 * (on + off) * trial.freq_hz)
        if cycle not in cycles:
            continue
        ends = at(bounds[[cycle, cycle + 1]], trial.pose)
        travel = ends[1, :2] - ends[0, :2]
        travel /= np.hypot(*travel)
        left = np.array([-travel[1], travel[0]])
        medial = -(1.0 if side == 0 else -1.0) * left  # head first
        ts = np.linspace(on, off, SAMPLES + 1)
        feet = trial.shape(at(ts, trial.joints)).feet[:, module - 1, side]
        world = se2.to_world(feet[:, None, :], at(ts, trial.pose))[:, 0]
        d = np.diff(world, axis=0)
        w = np.hypot(d[:, 0], d[:, 1])
        speed = w / (np.diff(ts) * trial.freq_hz * bl)  # BL per cycle
        angle = np.arctan2(d @ travel, d @ medial)
        psi.append(np.where(speed >= STICK_BL_PER_CYCLE, angle, np.nan))
        weight.append(w)
    _, fai, lat, _ = angle_statistics(np.concatenate(psi), np.concatenate(weight))
    return fai, lat


def _matched(result: object, trial: WorldTrial) -> tuple[np.ndarray, np.ndarray]:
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


@pytest.fixture(scope="module")
def sparse_1000hz(tmp_path_factory: pytest.TempPathFactory) -> WorldTrial:
    """The audit's trial: body60, 6 modules, 1 Hz, 3 cycles at 1000 Hz, one servo read back
    every 100 ms."""
    path = tmp_path_factory.mktemp("servo-lag") / "body60_hz1000.mcap"
    return _world_trial(path, "body60", 1000.0, 0.1)


def test_commanded_joints_shifted_by_the_servo_lag_give_the_true_kind_of_slip(
    sparse_1000hz: WorldTrial,
) -> None:
    result = analyze_trial(sparse_1000hz.path)
    assert result.joints is not None and result.joints.source == "commanded"  # readback sparse
    limit = {int(c) for c in result.cycles.index[result.cycles.limit]}
    fai, lat = _true_slip(sparse_1000hz, limit)
    assert lat > 0.85  # body60 on 6 modules slips sideways
    # Unshifted: lateral fraction 0.78, fore-aft index 0.50 (truth 0.915, 0.455).
    assert result.robot_slip["lateral_fraction"] == pytest.approx(lat, abs=0.02)
    assert result.robot_slip["fore_aft_index"] == pytest.approx(fai, abs=0.02)
    # The stance windows are the feet's own, not 62 ms early as the commanded contacts are.
    on, off = _matched(result, sparse_1000hz)
    assert np.abs(on).max() < 0.005 and np.abs(off).max() < 0.005, (on, off)
    lag = result.joints.lag
    assert lag is not None
    assert dict(lag.source) == {"body": "markers", "lift": "readback", "retract": "still"}
    assert 0.02 < lag.lag_s["body"] < 0.04 and 0.025 < lag.lag_s["lift"] < 0.045
    # Both kinds' commands go through the AX-12A servo model, then the lag beyond the model's.
    late = [n for n in result.notes if "made as late as the servos' estimated lag" in n]
    assert late and "body" in late[0] and "lift" in late[0] and " ms " in late[0]
    assert "the body and lift commands passed through the AX-12A servo model" in late[0]
    for note in result.notes:  # the mocap is not blamed for what the commanded joints do
        if "re-sent old positions" in note or "from the fitted shape" in note:
            assert "the joint angles are the commands" in note, note


def test_servo_lag_unknown_is_a_caveat_on_the_slip_line(tmp_path: Path) -> None:
    # No readback, no foot markers, a body that does not move: nothing measures the lag.
    path = tmp_path / "no_state.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="leg45", cycles=2.0))
    result = analyze_trial(path)
    lag = result.joints.lag if result.joints is not None else None
    assert lag is not None and lag.source["lift"] == "model" and lag.source["retract"] == "model"
    assert any(
        n.startswith("servo lag not measured for the lift and retraction") for n in result.notes
    )
    from robot_ctl.cli.analyze import format_summary

    text = format_summary(result.to_dict())
    slip_line = next(line for line in text.splitlines() if line.lstrip().startswith("slip"))
    assert "servo lag assumed, not measured" in slip_line


def test_stance_is_timed_between_the_command_ticks(tmp_path: Path) -> None:
    trial = _world_trial(tmp_path / "body60_hz200.mcap", "body60", 200.0, None, cycles=2.0)
    result = analyze_trial(trial.path)
    assert result.joints is not None and result.joints.source == "measured"
    on, off = _matched(result, trial)
    assert on.size >= 12
    # At the command ticks: +3.0 ms and -2.6 ms on average (audit22 W2), never less than 1.2.
    assert abs(on.mean()) < 0.001 and abs(off.mean()) < 0.001, (on.mean(), off.mean())
    assert np.abs(on).max() < 0.002 and np.abs(off).max() < 0.002, (on, off)


def test_servo_tracking_lag_of_a_leg_gait_is_its_legs_lag(tmp_path: Path) -> None:
    path = tmp_path / "leg30.mcap"
    write_synthetic_trial(
        path, SyntheticSpec(gait="leg30", cycles=2.0, state=True, servo_lag_s=0.03)
    )
    tracking = analyze_trial(path).to_dict()["trial"]["servo_tracking"]
    assert tracking["lag_ms"] == pytest.approx(30.0, abs=3.0)  # was 0.0: body joints only
    assert tracking["retract_lag_ms"] == pytest.approx(30.0, abs=3.0)
    assert tracking["body_lag_ms"] is None  # its body joints do not move


def test_feet_markers_without_foot_markers_is_a_usage_error_naming_kinematic(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "no_feet.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60", cycles=2.0))
    with pytest.raises(UsageError, match="no foot markers") as err:
        analyze_trial(path, AnalysisOptions(feet="markers"))
    assert "--feet kinematic" in err.value.fix
    assert cli_main(["analyze", str(path), "--feet", "markers", "--no-plots"]) == ExitCode.USAGE
    assert "--feet kinematic" in capsys.readouterr().err
    assert not (tmp_path / "no_feet.analysis").exists()  # nothing written for the bad flag
    assert cli_main(["analyze", str(path), "--no-plots"]) == ExitCode.OK
    out = capsys.readouterr().out
    assert "feet from: kinematic (module markers + commanded joint angles" in out
    # The text names the stance source in the JSON report's words (`stance_from`).
    assert f"stance from the {SHIFTED_LIFT}\n" in out


def test_a_table_with_feet_markers_lists_the_other_trials_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bare, feet = tmp_path / "bare.mcap", tmp_path / "feet.mcap"
    write_synthetic_trial(bare, SyntheticSpec(gait="leg30", cycles=2.0))
    write_synthetic_trial(feet, SyntheticSpec(gait="leg30", cycles=2.0, foot_markers="grip"))
    code = cli_main(["analyze", str(bare), str(feet), "--feet", "markers", "--table"])
    out, err = capsys.readouterr()
    assert code == ExitCode.USAGE and "--feet kinematic" in err
    assert "feet" in out and "bare" in out  # the good trial's row, and the bad one's error row


def test_without_readback_the_foot_markers_time_the_retraction_and_scale_the_lift(
    tmp_path: Path,
) -> None:
    # Servos 30 ms late, no /state, a leg gait (the body does not move): only the foot markers,
    # which follow the legs while they swing, tell the lag.
    path = tmp_path / "leg45_feet.mcap"
    write_synthetic_trial(
        path, SyntheticSpec(gait="leg45", cycles=2.0, servo_lag_s=0.03, foot_markers="kinematic")
    )
    result = analyze_trial(path)
    lag = result.joints.lag if result.joints is not None else None
    assert lag is not None and dict(lag.source) == {
        "body": "still",
        "retract": "feet",
        "lift": "scaled",
    }
    assert lag.lag_s["retract"] == pytest.approx(0.03, abs=0.003)
    assert not any(n.startswith("servo lag not measured") for n in result.notes)
