"""The analysis recovers what synthetic trials were built with: step length, cycles, transient,
stance intervals, slip direction and magnitude, the model's figures for the model's motion.

Trials are real MCAP files written by the real TrialRecorder: /cmd from the real GaitGenerator
and JointMap at 200 Hz, /mocap at 360 FPS from a known body motion (sim_backend.synthetic_trial).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robot_ctl.analysis import analyze_trial, load_trial, predict
from robot_ctl.gait import GaitGenerator
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


def _write(tmp: Path, name: str, **spec: object) -> Path:
    path = tmp / f"{name}.mcap"
    write_synthetic_trial(path, SyntheticSpec(**spec))  # type: ignore[arg-type]
    return path


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("analysis-recovery")
    return {
        "body60": _write(tmp, "body60", gait="body60"),
        "leg45": _write(tmp, "leg45", gait="leg45", noise_m=0.0001),
        "transient": _write(
            tmp,
            "transient",
            gait="body60",
            motion="prescribed",
            step_length_m=0.12,
            transient=0.3,
            cycles=4.0,
        ),
        "yup": _write(
            tmp,
            "yup",
            gait="hybrid60_15",
            cycles=2.0,
            up_axis="y",
            marker_style="plain",
            world_pose=(2.0, 1.0, 2.5),
        ),
        "grip": _write(
            tmp, "grip", gait="leg45", motion="prescribed", step_length_m=0.1, foot_markers="grip"
        ),
        "side": _write(
            tmp,
            "side",
            gait="leg45",
            motion="prescribed",
            step_length_m=0.1,
            foot_markers="slide_sideways",
            foot_slide_bl_per_cycle=0.3,
        ),
        "fore": _write(
            tmp,
            "fore",
            gait="leg45",
            motion="prescribed",
            step_length_m=0.1,
            foot_markers="slide_fore_aft",
            foot_slide_bl_per_cycle=0.3,
        ),
        "sideways_body": _write(
            tmp,
            "sideways_body",
            gait="body0",
            motion="prescribed",
            step_length_m=0.0,
            sideways_m_per_cycle=0.1,
        ),
    }


def test_model_motion_gives_back_the_models_step_length_and_slip(trials) -> None:
    for gait in ("body60", "leg45"):
        result = analyze_trial(trials[gait])
        model = result.prediction
        assert model is not None
        error = abs(result.step_length_m / model.step_length_m - 1)
        assert error < 0.005, (
            f"{gait}: measured {result.step_length_m} vs model {model.step_length_m}"
        )
        assert result.step_length_bl == pytest.approx(model.step_length_bl, rel=0.005)
        model_slip = model.summary["slip"]
        for key in ("fore_aft_index", "lateral_fraction", "fore_aft_index_module"):
            got, want = result.robot_slip[key], model_slip[key]
            assert abs(got - want) < 0.03, f"{gait} {key}: measured {got:.3f}, model {want:.3f}"
        path = result.robot_slip["path_bl_per_cycle"]
        assert path == pytest.approx(model_slip["path_bl_per_cycle"], rel=0.03), gait


def test_cycles_transient_and_per_cycle_step_lengths(trials) -> None:
    report = analyze_trial(trials["transient"]).to_dict()
    steps = [row["step_length_m"] for row in report["per_cycle"]]
    assert len(steps) == 4
    # Built with progress τ − 2πc(1 − e^(−τ/2πc)), c = 0.3: cycle 1 covers ~71 % of a step.
    assert steps[0] == pytest.approx(0.12 * (1 - 0.3 * (1 - math.exp(-1 / 0.3))), rel=0.01)
    assert report["cycles"]["transient"] == [1]
    assert report["cycles"]["limit"] == [2, 3, 4]
    assert report["cycles"]["converged"] is True
    assert report["step_length_m"] == pytest.approx(0.12, rel=0.01)
    assert report["step_length_bl"] == pytest.approx(0.12 / 1.02, rel=0.01)
    assert [row["phase"] for row in report["per_cycle"]] == ["transient", "limit", "limit", "limit"]


def test_motive_y_up_plain_ids_and_a_rotated_world_change_nothing(trials) -> None:
    result = analyze_trial(trials["yup"])
    assert result.track.up_axis == "y"
    assert result.trial.marker_map.modules == (1, 2, 3, 4, 5, 6)
    assert result.trial.marker_map.source == "auto: marker id i = module i"
    assert result.step_length_m == pytest.approx(result.prediction.step_length_m, rel=0.005)
    # The trial frame starts at the CoG with the heading along x.
    assert np.allclose(result.motion.displacement[0], 0.0, atol=1e-6)
    assert abs(result.track.heading[np.searchsorted(result.track.t, 0.0)]) < 1e-3


def test_stance_intervals_follow_the_commanded_contacts(trials) -> None:
    result = analyze_trial(trials["body60"])
    stance = result.stance
    trial = result.trial
    period = 1.0 / trial.freq_hz
    complete = stance.complete
    durations = (stance.t_off - stance.t_on)[complete]
    # D = 0.5: half a cycle, less at most one command tick (5 ms) at each end.
    assert np.all(durations <= 0.5 * period + 1e-9)
    assert np.all(durations >= 0.5 * period - 2 * 0.005 - 1e-9)
    generator = GaitGenerator(trial.gait, trial.n_modules)
    for r in np.flatnonzero(complete):
        mid = 0.5 * (stance.tau_on[r] + stance.tau_off[r])
        sample = generator.at(mid)
        contacts = sample.contact_l if stance.side[r] == 0 else sample.contact_r
        assert contacts[stance.module[r] - 1], f"interval {r} is not a stance of the gait"
    # 3 cycles: every foot lands 2 or 3 times; 12 feet.
    counts = [stance.of_foot(m, s).size for m in range(1, 7) for s in (0, 1)]
    assert set(counts) <= {2, 3, 4}
    assert stance.stance_fraction == pytest.approx(np.full((6, 2), 0.5), abs=0.01)


def test_feet_that_grip_do_not_slip(trials) -> None:
    result = analyze_trial(trials["grip"])
    assert result.track.feet_from_markers
    assert result.robot_slip["stance_intervals"] > 0
    assert result.robot_slip["path_bl_per_cycle"] < 1e-4
    for foot in result.feet:
        assert foot["mean_speed_bl_per_cycle"] < 1e-3
        assert math.isnan(foot["psi_mean"])  # never slipping: no direction
    assert result.step_length_m == pytest.approx(0.10, rel=1e-3)


def test_feet_sliding_medially_give_psi_zero_and_forward_give_half_pi(trials) -> None:
    side = analyze_trial(trials["side"])
    fore = analyze_trial(trials["fore"])
    for foot in side.feet:
        assert abs(foot["psi_mean"]) < 0.01, foot
        assert foot["mean_speed_bl_per_cycle"] == pytest.approx(0.3, rel=0.01)
        assert foot["lateral_fraction"] == pytest.approx(1.0)
    for foot in fore.feet:
        assert foot["psi_mean"] == pytest.approx(math.pi / 2, abs=0.01), foot
        assert foot["fore_aft_index"] == pytest.approx(1.0, abs=1e-3)
    assert side.robot_slip["fore_aft_index"] < 0.01
    assert fore.robot_slip["lateral_fraction"] < 0.01


def test_body_sliding_sideways_slips_sideways_in_the_module_frame(trials) -> None:
    result = analyze_trial(trials["sideways_body"])
    assert abs(result.step_length_m) < 1e-6  # no progress along the heading
    for foot in result.feet:
        # The body moves to its left: left feet slip laterally (π), right feet medially (0).
        want = math.pi if foot["side"] == "left" else 0.0
        assert abs(math.remainder(foot["psi_module_mean"] - want, 2 * math.pi)) < 1e-3, foot
        # In the travel frame the same slip is along the direction of travel: Ψ = π/2.
        assert foot["psi_mean"] == pytest.approx(math.pi / 2, abs=1e-3)
    assert result.robot_slip["lateral_fraction_module"] == pytest.approx(1.0)


def test_load_trial_gives_arrays_in_the_servo_order(trials) -> None:
    trial = load_trial(trials["body60"])
    assert trial.n_modules == 6 and trial.gait.name == "body60"
    assert trial.freq_hz == pytest.approx(0.5)
    assert trial.cmd.goal_rad.shape == (len(trial.cmd), 17)
    assert trial.cmd.ids == tuple(int(i) for i in trial.jointmap.servo_ids)
    assert trial.markers.modules.shape == (len(trial.mocap), 6, 3)
    assert trial.t_cmd_s[trial.gait_mask][0] == 0.0
    assert np.all(np.diff(trial.t_mocap_s) > 0)
    assert trial.robot_source.startswith("attachment")
    assert trial.cmd.decoder == "fast" and trial.mocap.decoder == "fast"


def test_model_prediction_is_the_model_step_for_the_robot_geometry(trials) -> None:
    trial = load_trial(trials["body60"])
    model = predict(trial.gait, trial.robot, trial.freq_hz)
    # The shipped n = 6 robot has 0.17 m modules: BL = 1.02 m.
    assert model.body_length_m == pytest.approx(1.02)
    assert model.summary["step_length_bl"] == pytest.approx(model.step_length_m / 1.02)
    assert model.velocity_m_s == pytest.approx(model.step_length_m * 0.5)
    poses = model.pose_at(np.array([0.0, 2 * math.pi, 4 * math.pi]))
    assert poses[1, 0] == pytest.approx(model.step_length_m, rel=1e-6)
    assert poses[2, 0] == pytest.approx(2 * model.step_length_m, rel=1e-6)


def test_frames_timed_by_their_arrival_are_noted() -> None:
    """Frames without a server-clock mapping carry their arrival time: analyze says so (it once
    cut cycles on them silently, seconds off, and published the step length)."""
    from robot_ctl.analysis.stream import arrival_timed
    from robot_ctl.analysis.trial import _arrival_timed_note

    def frame(method: str) -> bytes:
        return b'{"frame_number":1,"time_method":"%s","t_ns":5}' % method.encode()

    payloads = [frame("echo")] * 7 + [frame("receive")] * 3 + [frame("latency")]
    note = _arrival_timed_note(arrival_timed(payloads), len(payloads))
    assert note is not None and note.startswith("3 of 11 mocap frames are timed by their arrival")
    assert _arrival_timed_note(arrival_timed(payloads[:7]), 7) is None


def test_a_trial_that_did_not_end_normally_is_noted(trials, tmp_path: Path) -> None:
    """A killed controller leaves a trial_abort record; analyze named nothing (audit19_trials 2)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from robot_ctl.record.writer import TRIAL_ABORT_METADATA

    aborted = tmp_path / "aborted.mcap"
    with open(trials["body60"], "rb") as source, open(aborted, "wb") as out:
        reader = make_reader(source)
        writer = Writer(out)
        writer.start()
        summary = reader.get_summary()
        assert summary is not None
        schemas = {
            sid: writer.register_schema(s.name, s.encoding, s.data)
            for sid, s in summary.schemas.items()
        }
        channels = {
            cid: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id])
            for cid, c in summary.channels.items()
        }
        for _, channel, message in reader.iter_messages():
            writer.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time
            )
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
        writer.add_metadata(TRIAL_ABORT_METADATA, {"reason": "the controller process ended"})
        writer.finish()
    notes = load_trial(aborted).notes
    assert "the trial did not end normally: the controller process ended" in notes, notes
    assert not any("did not end normally" in note for note in load_trial(trials["body60"]).notes)


def test_a_direct_wave_trial_is_its_own_gait_again(tmp_path: Path) -> None:
    """review19: a direct gait records its lag −(ξ/n + ½)π; rebuilt (and wrapped to 2π − x) it
    no longer matched the same gait given with --gait, which 'overrode the recorded gait'."""
    from robot_ctl.gait import GaitParams

    direct = GaitParams("dir30_15", math.radians(30), math.radians(15), direction="direct")
    path = _write(tmp_path, "direct", gait=direct, cycles=2.0)
    recorded = load_trial(path)
    assert recorded.gait.phase_lag is None  # the default lag, as it was given
    assert recorded.gait.contact_lag(6) == pytest.approx(direct.contact_lag(6))
    again = load_trial(path, gait=direct)
    assert again.gait_override is None, again.gait_override
