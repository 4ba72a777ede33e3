"""Safety before motion: joint limits, the self-collision envelope and speeds over a gait cycle."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.safety import (
    CHECK_NAMES,
    DISTANT_CHECKS,
    check_gait,
    clearances,
    distant_check_name,
    distant_clearances,
    distant_pairs,
    hz_at_most,
    segment_distances,
    servo_speed_warning,
)
from robot_ctl.errors import ConfigError, UnsafeGaitError
from robot_ctl.gait import GaitGenerator, GaitParams, parse_gait
from robot_ctl.gait.generator import TWO_PI

ROBOTS = {n: load_robot(default_robot_path(n)) for n in range(4, 9)}


def gait(name: str, body_deg: float, leg_deg: float, n: int, **kw: float) -> GaitGenerator:
    return GaitGenerator(GaitParams(name, math.radians(body_deg), math.radians(leg_deg), **kw), n)


# -- geometry primitives ---------------------------------------------------------------------


def test_segment_distance_known_cases() -> None:
    p = np.array
    # crossing segments
    assert segment_distances(p([0, 0]), p([2, 0]), p([1, -1]), p([0, 2])) == pytest.approx(0)
    # parallel, offset by 0.5, overlapping in x
    assert segment_distances(p([0, 0]), p([2, 0]), p([1, 0.5]), p([2, 0])) == pytest.approx(0.5)
    # end point to interior
    assert segment_distances(p([0, 0]), p([1, 0]), p([2, -1]), p([0, 2])) == pytest.approx(1)
    # end point to end point
    d = segment_distances(p([0, 0]), p([1, 0]), p([2, 1]), p([1, 1]))
    assert d == pytest.approx(math.hypot(1, 1))
    # broadcasting over a leading axis
    many = segment_distances(
        np.zeros((3, 2)), np.tile([1.0, 0.0], (3, 1)), p([[0, 1], [0, 2], [0, 3]]), p([1.0, 0.0])
    )
    np.testing.assert_allclose(many, [1, 2, 3])


def test_straight_robot_clearances_match_the_geometry() -> None:
    robot = ROBOTS[6]
    g = robot.geometry
    c = clearances(robot, np.zeros((1, 5)), np.zeros((1, 6)))
    assert c.shape == (1, 5, 6)
    legs = g.module_length_m - g.leg_width_m  # parallel legs one pitch apart
    leg_body = g.module_length_m / 2 - g.leg_width_m / 2 - g.body_width_m / 2
    np.testing.assert_allclose(c[0, :, [0, 3]], legs)
    np.testing.assert_allclose(c[0, :, [1, 2, 4, 5]], leg_body)


def test_positive_body_angle_closes_the_right_side_until_the_feet_meet() -> None:
    robot = ROBOTS[6]
    g = robot.geometry
    # Legs perpendicular to modules bent by α meet at (pitch/2)·cot(α/2) from their axes.
    alpha_touch = 2 * math.atan(g.module_length_m / (2 * g.leg_length_m))
    body = np.zeros((1, 5))
    body[0, 2] = alpha_touch  # joint 4, between modules 3 and 4
    c = clearances(robot, body, np.zeros((1, 6)))
    right_legs, left_legs = c[0, 2, 3], c[0, 2, 0]
    assert right_legs == pytest.approx(-g.leg_width_m, abs=1e-9)  # centrelines touch
    # the left legs diverge: closest at their axes, a chord L·cos(α/2) apart
    assert left_legs == pytest.approx(g.module_length_m * math.cos(alpha_touch / 2) - g.leg_width_m)
    assert CHECK_NAMES[3].format(i=3, j=4) == "right legs of modules 3 and 4"
    body[0, 2] = -alpha_touch
    mirrored = clearances(robot, body, np.zeros((1, 6)))
    assert mirrored[0, 2, 0] == pytest.approx(right_legs)


def test_leg_excursion_sign_moves_the_left_foot_toward_the_head() -> None:
    robot = ROBOTS[6]
    g = robot.geometry
    theta = np.zeros((1, 6))
    theta[0, 3] = math.radians(50)  # module 4's left foot forward → toward module 3's left leg
    c = clearances(robot, np.zeros((1, 5)), theta)
    tip_gap = g.module_length_m - g.leg_length_m * math.sin(math.radians(50))
    assert c[0, 2, 0] == pytest.approx(tip_gap - g.leg_width_m)
    assert c[0, 2, 3] > g.module_length_m - g.leg_width_m - 1e-9  # right foot went back: wider


def test_distant_modules_of_a_straight_robot_are_a_pitch_or_more_apart() -> None:
    robot = ROBOTS[6]
    g = robot.geometry
    c = distant_clearances(robot, np.zeros((1, 5)), np.zeros((1, 6)))
    pairs = distant_pairs(6)
    assert c.shape == (1, len(pairs), len(DISTANT_CHECKS)) == (1, 10, 9)
    two_apart = pairs.index((2, 4))
    assert c[0, two_apart, 0] == pytest.approx(g.module_length_m - g.body_width_m)  # end to end
    assert c[0, two_apart, 1] == pytest.approx(2 * g.module_length_m - g.leg_width_m)
    assert distant_check_name((2, 4), 0) == "bodies of modules 2 and 4"
    assert distant_check_name((1, 5), 5) == "left leg of module 1 and body of module 5"


def test_a_body_bent_into_a_square_closes_on_its_head() -> None:
    """Four modules with three 90° bends: module 4's tail end meets module 1's head end."""
    robot = ROBOTS[4]
    g = robot.geometry
    c = distant_clearances(robot, np.full((1, 3), math.pi / 2), np.zeros((1, 4)))
    pairs = distant_pairs(4)
    assert pairs == [(1, 3), (1, 4), (2, 4)]
    assert c[0, pairs.index((1, 4)), 0] == pytest.approx(-g.body_width_m, abs=1e-12)
    assert c[0, pairs.index((1, 3)), 0] == pytest.approx(g.module_length_m - g.body_width_m)


def test_a_long_slow_body_wave_that_curls_onto_itself_is_refused() -> None:
    """n = 8, xi = 0.6, 60°: every neighbour pair stays clear, but the head meets the tail."""
    robot = ROBOTS[8]
    gen = gait("curl", 60, 0, 8, xi=0.6)
    from robot_ctl.control.jointmap import JointMap

    jm = JointMap(robot)
    q = jm.to_radians(gen.sample(2 * math.pi * np.arange(360) / 360))
    near = clearances(robot, q[:, jm.body_index], q[:, jm.retract_index])
    assert near.min() > robot.safety.collision_clearance_m  # the neighbour checks alone pass it
    with pytest.raises(UnsafeGaitError) as err:
        check_gait(robot, gen)
    assert "the bodies of modules 1 and 8 cross (their centre lines meet)" in err.value.message
    assert "raise xi" in err.value.fix
    check_gait(robot, gait("wave", 60, 0, 8, xi=1.0))  # the paper's one wave is fine
    # review19: where neighbours' legs cross too, raising xi would not help: say so.
    with pytest.raises(UnsafeGaitError) as both:
        check_gait(robot, gait("curl85", 85, 0, 8))
    assert "neighbouring modules' legs collide too" in both.value.fix
    assert "raise xi" not in both.value.fix


# -- whole gaits on the shipped robots ---------------------------------------------------------


@pytest.mark.parametrize("n", [4, 5, 6, 7, 8])
@pytest.mark.parametrize(
    ("name", "body", "leg"), [("body60", 60, 0), ("leg45", 0, 45), ("hybrid45_15", 45, 15)]
)
def test_paper_gaits_pass_on_every_shipped_robot(
    n: int, name: str, body: float, leg: float
) -> None:
    params = parse_gait(name)
    assert (params.body_amp, params.leg_amp) == (math.radians(body), math.radians(leg))
    report = check_gait(ROBOTS[n], GaitGenerator(params, n))
    assert report.gait == name and report.samples == 360
    assert report.min_clearance_m >= ROBOTS[n].safety.collision_clearance_m
    assert report.min_limit_margin_ticks >= 0
    assert report.max_frequency_hz > 0.5


@pytest.mark.parametrize("n", [4, 5, 6, 7, 8])
def test_high_body_with_high_leg_amplitude_is_refused(n: int) -> None:
    with pytest.raises(UnsafeGaitError) as err:
        check_gait(ROBOTS[n], GaitGenerator(parse_gait("hybrid90_60"), n))
    message = err.value.message
    assert message.startswith(f"gait hybrid90_60 on robot centipede-n{n}: the ")
    assert "of module" in message and "at phase" in message and " deg" in message
    assert "clearance -" in message or "clearance 0.00" in message
    assert "nothing was written" in message
    assert "lower the" in err.value.fix and "it passes up to body" in err.value.fix


@pytest.mark.parametrize("n", [4, 5, 6, 7, 8])
def test_the_preset_list_is_right_that_the_shipped_robots_refuse_hybrid60_15(n: int) -> None:
    """`gait list` offers hybrid60_15 (the paper's n = 4 optimum) and says the shipped robots
    refuse it; if a geometry change lets it pass, the list must say so."""
    from robot_ctl.gait.names import list_gaits

    (preset,) = [g for g in list_gaits() if g.name == "hybrid60_15"]
    assert "shipped robots" in preset.description and "refuse it" in preset.description
    with pytest.raises(UnsafeGaitError, match="legs of modules"):
        check_gait(ROBOTS[n], GaitGenerator(preset.params, n))


@pytest.mark.parametrize(
    ("name", "shown"),
    [("body75", "--gait body63"), ("hybrid60_40", "--gait hybrid43_28.7"), ("body90", "body63")],
)
def test_a_colliding_gait_is_told_the_largest_amplitudes_that_pass_and_they_do(
    name: str, shown: str
) -> None:
    """body75 had been told to lower "high body and leg amplitudes together" (its leg
    amplitude is 0) and pointed at the source, not at what passes: users stepped down 5° a try."""
    robot = ROBOTS[6]
    with pytest.raises(UnsafeGaitError) as err:
        check_gait(robot, GaitGenerator(parse_gait(name), 6))
    fix = err.value.fix
    assert "on this robot it passes up to body " in fix and shown in fix, fix
    assert "robot_ctl.control" not in fix and "together" not in fix
    suggested = fix.rsplit("--gait ", 1)[1].rstrip(")")
    check_gait(robot, GaitGenerator(parse_gait(suggested), 6))  # passes
    asked = parse_gait(name)
    body = parse_gait(suggested).body_amp
    ratio = asked.leg_amp / asked.body_amp  # kept (review29Q 5: floored apart, it had drifted)
    assert parse_gait(suggested).leg_amp == pytest.approx(body * ratio, abs=math.radians(0.05))
    more = body + math.radians(1)
    one_more = GaitParams(name="x", body_amp=more, leg_amp=more * ratio)
    with pytest.raises(UnsafeGaitError):  # and is the largest, to the degree
        check_gait(robot, GaitGenerator(one_more, 6))
    from_file = GaitParams(name="mine", body_amp=math.radians(75), leg_amp=0.0)
    with pytest.raises(UnsafeGaitError) as err:
        check_gait(robot, GaitGenerator(from_file, 6))
    assert err.value.fix.endswith("passes up to body 63°, leg 0° (body_deg, leg_deg in its file)")


def test_refusal_names_the_modules_phase_and_clearance_of_the_worst_approach() -> None:
    robot = ROBOTS[6]
    gen = gait("hybrid60_30", 60, 30, 6)
    with pytest.raises(UnsafeGaitError) as err:
        check_gait(robot, gen, samples=720)
    # recompute the worst point independently from the same envelope
    from robot_ctl.control.jointmap import JointMap

    jm = JointMap(robot)
    tau = 2 * math.pi * np.arange(720) / 720
    q = jm.to_radians(gen.sample(tau))
    c = clearances(robot, q[:, jm.body_index], q[:, jm.retract_index])
    k, pair, check = np.unravel_index(int(np.argmin(c)), c.shape)
    assert CHECK_NAMES[check].format(i=pair + 1, j=pair + 2) in err.value.message
    assert f"at phase {360 * k / 720:.1f} deg" in err.value.message
    assert f"(clearance {c[k, pair, check]:.4f} m" in err.value.message
    # The worst legs' centre lines meet: 'overlap by 0.0120 m' was only twice the leg radius.
    assert c[k, pair, check] == pytest.approx(-robot.geometry.leg_width_m)
    assert "cross (their centre lines meet)" in err.value.message
    with pytest.raises(UnsafeGaitError) as near:  # surfaces within the clearance, not crossing
        check_gait(ROBOTS[8], gait("hybrid60_15", 60, 15, 8))
    assert "overlap by 0.0050 m" in near.value.message, near.value.message


def test_joint_limit_refusal_names_module_joint_phase_value_and_limit() -> None:
    robot = ROBOTS[6]
    with pytest.raises(UnsafeGaitError) as err:
        check_gait(robot, gait("body100", 100, 0, 6))
    message = err.value.message
    # α_i = Θ cos(τ − 2π(i−1)/6) reaches −100° at τ = 0 for module 4
    assert "module 4 body (servo 10) would go to 171 ticks (-100.0 deg) at phase 0.0 deg" in message
    assert "beyond its min_ticks 188 (-95.0 deg)" in message
    assert "modules[3].body.min_ticks" in err.value.fix


def test_a_peak_between_the_check_phases_that_rounds_past_a_limit_is_refused(
    tmp_path: Path,
) -> None:
    """Audit20 gaits 1: with retraction limits 412..612 a 29.4724 deg leg wave peaks at 612.501
    ticks, at a phase between the 360 checked ones (lag 122.4 deg). The run at 50 Hz, 0.5 Hz
    commands that phase, and rounds it to 613: `config check` passed the gait and the run
    stopped mid-trial on the limit. The check now looks between its phases near every peak."""
    source = default_robot_path(6).read_text(encoding="utf-8")
    narrowed = source.replace("min_ticks: 273, max_ticks: 751", "min_ticks: 412, max_ticks: 612")
    assert narrowed != source
    path = tmp_path / "narrow.yaml"
    path.write_text(narrowed, encoding="utf-8")
    robot = load_robot(path)
    edge = GaitGenerator(
        GaitParams("edge", 0.0, math.radians(29.4724), phase_lag=math.radians(122.4)), 6
    )
    jointmap = JointMap(robot)
    commanded = jointmap.to_ticks(
        jointmap.to_radians(edge.sample(TWO_PI * 0.5 * np.arange(100) / 50))
    )
    assert commanded.max() == 613  # what the run would send: past max_ticks 612
    on_grid = jointmap.to_ticks(jointmap.to_radians(edge.sample(TWO_PI * np.arange(360) / 360)))
    assert on_grid.max() == 612  # what the 360 phases alone see
    with pytest.raises(UnsafeGaitError, match=r"beyond its (max|min)_ticks"):
        check_gait(robot, edge)


def test_lift_angle_beyond_a_narrowed_lift_limit_is_refused(tmp_path: Path) -> None:
    data = yaml.safe_load(default_robot_path(4).read_text())
    data["lift_angle_deg"] = 34
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    robot = load_robot(path)
    check_gait(robot, gait("leg20", 0, 20, 4))  # lift ±34° fits the ±34.9° limits
    data["modules"][2]["lift"]["max_ticks"] = 620  # now +34° (628 ticks) does not
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError, match=r"modules\[2\]\.lift"):
        load_robot(path)  # caught at load time already: lift_angle must fit every lift joint


def test_a_lift_angle_at_the_limit_shown_for_its_joint_is_accepted(tmp_path: Path) -> None:
    """Limits 393..631 show as ±34.9°; lift_angle_deg 34.9 (631.007 ticks unrounded, 631 sent)
    was refused with 'needs ticks 393..631 but the limits are 393..631'."""
    data = yaml.safe_load(default_robot_path(4).read_text())
    data["lift_angle_deg"] = 34.9
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    check_gait(load_robot(path), gait("leg20", 0, 20, 4))
    data["lift_angle_deg"] = 35.1  # 632 ticks: beyond
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError, match=r"needs ticks 392\.\.632 but the limits are 393\.\.631"):
        load_robot(path)


def test_speed_check_gives_the_highest_safe_frequency() -> None:
    robot = ROBOTS[6]
    gen = gait("body60", 60, 0, 6)
    report = check_gait(robot, gen)
    # peak |dα/dτ| of Θ cos(τ − φ) is Θ (sampled on a 1° grid: within 0.01 %)
    assert report.peak_rate_rad_per_rad == pytest.approx(math.radians(60), rel=1e-4)
    expected = robot.safety.max_joint_speed_rad_s / (2 * math.pi * math.radians(60))
    assert report.max_frequency_hz == pytest.approx(expected, rel=1e-4)
    check_gait(robot, gen, freq_hz=0.9 * expected)
    with pytest.raises(UnsafeGaitError) as err:
        check_gait(robot, gen, freq_hz=1.2 * expected)
    assert f"lower --freq to at most {hz_at_most(report.max_frequency_hz)}" in err.value.fix


@pytest.mark.parametrize(("body_deg", "n"), [(57, 6), (60, 6), (45, 4), (30, 8)])
def test_the_highest_frequency_shown_is_itself_allowed(body_deg: float, n: int) -> None:
    """The fix once said 'at most 1.68 Hz' for body57 (1.6753 Hz): following it failed again."""
    gen = gait(f"body{body_deg}", body_deg, 0, n)
    report = check_gait(ROBOTS[n], gen)
    shown = float(hz_at_most(report.max_frequency_hz).split()[0])
    last_digit = 10 ** (math.floor(math.log10(shown)) - 2)  # 3 significant digits
    assert shown <= report.max_frequency_hz < shown + last_digit
    check_gait(ROBOTS[n], gen, freq_hz=shown)
    assert hz_at_most(1.6753) == "1.67 Hz" and hz_at_most(0.09549) == "0.0954 Hz"
    assert hz_at_most(0.028999999999999998) == "0.0289 Hz"  # f·scale rounds up to 290.0
    assert hz_at_most(math.inf) == "any"


def test_the_speed_check_finds_the_peak_of_a_swing_squeezed_into_a_sliver_of_the_cycle() -> None:
    """Duty 0.99: the leg swings back 2Θ in 1 % of the cycle, peak |dθ/dτ| = Θ/(2(1 − D)) (the
    piecewise cosine); on 360 phases the check saw 7 % less and let a frequency 7 % too high
    pass."""
    gen = gait("leg20_d99", 0, 20, 6, duty=0.99)
    report = check_gait(ROBOTS[6], gen)
    exact = math.radians(20) / (2 * 0.01)
    assert report.peak_rate_rad_per_rad == pytest.approx(exact, rel=2e-3)
    limit = ROBOTS[6].safety.max_joint_speed_rad_s / (2 * math.pi * exact)
    with pytest.raises(UnsafeGaitError):
        check_gait(ROBOTS[6], gen, freq_hz=1.005 * limit)


def test_a_gait_faster_than_the_servos_rated_speed_passes_with_a_warning() -> None:
    """body60 needs 2π f · 60° per second of its body joints: above 354 °/s (59 rpm, the
    e-manual's no-load speed at 12 V) the servos lag, though the 600 °/s safety limit allows it."""
    report = check_gait(ROBOTS[6], gait("body60", 60, 0, 6), freq_hz=1.5)
    keep_up = (59 / 60 * 360) / (2 * math.pi * 60)  # rated °/s over the peak °/s per Hz
    text = servo_speed_warning(report, 1.5)
    assert text is not None
    assert "566 deg/s" in text and "354 deg/s, 59 rpm" in text, text  # 565.5 rounded up
    assert "body" in text and f"at most {hz_at_most(keep_up)} keeps up" in text, text
    assert servo_speed_warning(report, 0.99 * keep_up) is None
    assert servo_speed_warning(report, 1.01 * keep_up) is not None


def test_duty_factor_and_wave_number_are_honoured() -> None:
    robot = ROBOTS[6]
    report = check_gait(robot, gait("leg30_d07", 0, 30, 6, duty=0.7, xi=1.5))
    # stance spans 0.7 of the cycle for 2Θ of excursion, swing 0.3: swing is the fast part
    assert report.peak_rate_rad_per_rad == pytest.approx(math.radians(30) / 0.6, rel=1e-3)


@pytest.mark.parametrize("duty", [0.999, 0.9999])
def test_a_swing_shorter_than_a_rate_sample_is_timed_at_its_peak(duty: float) -> None:
    """audit20_gaits 7: at D = 0.9999 the swing (1e-4 cycle) is shorter than one of the 8192
    rate samples, and the check halved its speed: it passed a frequency twice too fast."""
    report = check_gait(ROBOTS[6], gait("long_stance", 0, 30, 6, duty=duty))
    swing_peak = math.radians(30) / (2 * (1 - duty))  # Θ sin over a swing of 2π(1 − D)
    assert report.peak_rate_rad_per_rad == pytest.approx(swing_peak, rel=1e-3)


@pytest.mark.parametrize("duty", [0.3, 0.49])
def test_a_duty_factor_below_one_half_is_refused_for_the_rigid_leg_pairs(duty: float) -> None:
    """Neither foot in stance is 'both feet down' on the robot (one lift servo per pair), so
    D = 0.3 ran as D = 0.7 shifted, while the trial recorded 0.3."""
    with pytest.raises(ConfigError) as err:
        check_gait(ROBOTS[6], gait("short", 30, 20, 6, duty=duty))
    assert f"duty {duty:g} is below 0.5" in err.value.message
    assert f"each foot {1 - duty:.0%}" in err.value.message
    assert "duty 0.5 or more" in err.value.fix
    check_gait(ROBOTS[6], gait("long", 30, 20, 6, duty=0.5))
    check_gait(ROBOTS[6], gait("long", 30, 20, 6, duty=0.7))


def test_a_duty_just_below_one_half_is_shown_with_its_digits() -> None:
    """audit20_gaits 2: 0.4999999 was refused as "duty 0.5 is below 0.5 ... for 0% of the
    cycle both would stand"."""
    with pytest.raises(ConfigError) as err:
        check_gait(ROBOTS[6], gait("near", 0, 30, 6, duty=0.4999999))
    assert "duty 0.4999999 is below 0.5" in err.value.message
    assert "for 0.00002% of the cycle both would stand" in err.value.message


def test_gait_for_another_number_of_modules_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="built for 4 modules but robot centipede-n6"):
        check_gait(ROBOTS[6], gait("body30", 30, 0, 4))


def test_report_summary_is_readable() -> None:
    text = check_gait(ROBOTS[8], gait("hybrid45_15", 45, 15, 8)).summary()
    assert text.startswith("gait hybrid45_15 is safe on centipede-n8 (360 phases checked)")
    assert "closest approach" in text and "max gait frequency" in text
    # The safety limit (600 °/s) allows more than the servos do: the summary says both.
    report = check_gait(ROBOTS[6], gait("body60", 60, 0, 6))
    keep_up = (59 / 60 * 360) / (2 * math.pi * 60)
    assert f"max gait frequency {hz_at_most(report.max_frequency_hz)} within" in report.summary()
    assert f"keeps up to {hz_at_most(keep_up)}" in report.summary()


def test_a_gait_that_loads_a_servo_past_a_fifth_of_stall_is_warned_of() -> None:
    """The model's servo torques on the shipped 6-module robot (1.5 kg): body60 on μ 0.5 asks the
    middle body joint for 0.47 N·m, 31 % of the AX-12A's 1.5 N·m stall, past the e-manual's 1/5;
    on μ 0.3 the same gait asks 19 %, and leg30 on μ 0.5 20 % (its lift servos, which carry
    the weight): no warning."""
    from robot_ctl.control.safety import servo_load_warning

    robot = load_robot(default_robot_path(6))
    warning = servo_load_warning(robot, parse_gait("body60"), 0.5)
    assert warning is not None
    assert "module 4 body (servo 10) for 0.47 N·m" in warning, warning
    assert "1.5 kg (31% of an AX-12A's 1.5 N·m stall torque" in warning
    assert "a lighter robot or a slicker floor lowers it, a smaller amplitude does not" in warning
    assert f"model step --gait body60 --robot {robot.source} --mu 0.5 --json" in warning
    assert "simulated" not in warning
    assert "the simulated servos do not feel" in str(
        servo_load_warning(robot, parse_gait("body60"), 0.5, simulated=True)
    )
    assert servo_load_warning(robot, parse_gait("body60"), 0.3) is None
    assert servo_load_warning(robot, parse_gait("leg30"), 0.5) is None


def test_with_coulomb_friction_a_smaller_body_wave_does_not_ease_the_servos() -> None:
    """Every slipping foot pulls with μN however slowly it slips, so a 10° body wave loads the
    body joints at least as much as a 60° one (the warning must not advise a smaller amplitude)."""
    from robot_ctl.model.geometry import RobotGeometry
    from robot_ctl.model.quasistatic import simulate_cycles
    from robot_ctl.model.torques import torque_summary

    geometry = RobotGeometry(6)
    peaks = {
        name: max(
            torque_summary(simulate_cycles([parse_gait(name)], geometry), 0.5)["body"]["peak"]
        )
        for name in ("body10", "body60")
    }
    assert peaks["body10"] >= peaks["body60"] > 0.4, peaks


def test_a_load_past_stall_says_the_servo_cannot_hold_the_joint() -> None:
    from robot_ctl.control.safety import servo_load_warning

    warning = str(servo_load_warning(load_robot(default_robot_path(8)), parse_gait("body60"), 1.2))
    assert "for 1.58 N·m" in warning and "(105% of an AX-12A's 1.5 N·m stall torque)" in warning
    assert "cannot hold that joint, and an overload alarm will turn its torque off" in warning


def test_the_lift_servos_carry_the_weight_and_only_a_lighter_robot_eases_them(
    tmp_path: Path,
) -> None:
    """A 2 kg 6-module robot on leg30: each stance foot carries 2 × 9.81 / 6 = 3.27 N at 0.12 m
    from the module axis, 0.39 N·m on its lift servo (26 % of stall), the gait's largest load."""
    from robot_ctl.control.safety import servo_load_warning

    text = default_robot_path(6).read_text()
    heavy = tmp_path / "heavy.yaml"
    heavy.write_text(text.replace("mass_kg: 1.50", "mass_kg: 2.00"))
    warning = str(servo_load_warning(load_robot(heavy), parse_gait("leg30"), 0.5))
    assert "lift (servo" in warning and "for 0.39 N·m" in warning, warning
    assert "; a lighter robot lowers it (`" in warning  # the weight: amplitude is beside the point


def test_the_warnings_command_gives_its_figures_for_a_gait_file_and_a_robots_own_geometry(
    tmp_path: Path, capsys
) -> None:
    """Audit 16: the warning named `model step --gait <the file's name:> --modules ...`: for a
    gait file that is no preset it failed (exit 2), for one named after a preset it modelled
    the preset; and a robot's leg_mount_x_m, which model step had no flag for, was left out
    (33 % in the warning, 24 % from its command)."""
    import shlex

    from robot_ctl.cli import main
    from robot_ctl.control.safety import servo_load_warning

    gait_file = tmp_path / "fake 60.yaml"  # a path with a space (a preset's name is refused)
    gait_file.write_text("name: my_body60\nbody_deg: 10\nleg_deg: 0\nxi: 1.3\n")
    robot_file = tmp_path / "mounted.yaml"
    text = default_robot_path(6).read_text()
    robot_file.write_text(text.replace("leg_mount_x_m: 0.0 ", "leg_mount_x_m: 0.03"))
    robot = load_robot(robot_file)
    warning = servo_load_warning(robot, parse_gait(str(gait_file)), 0.5, gait_arg=str(gait_file))
    assert warning is not None
    command = warning.split("`")[1]
    argv = shlex.split(command)
    assert argv[:2] == ["robotctl", "model"] and str(robot_file) in argv and str(gait_file) in argv
    assert main(argv[1:]) == 0
    torque = json.loads(capsys.readouterr().out)["servo_torque_nm"]
    peak = max(max(torque[kind]["peak"]) for kind in ("body", "retract", "lift"))
    assert f"for {peak:.2f} N·m" in warning, (peak, warning)
    assert f"{torque['peak_fraction_of_stall']:.0%} of an AX-12A" in warning


def test_a_load_just_past_a_fifth_of_stall_never_reads_as_20_percent() -> None:
    from robot_ctl.model.torques import percent_of_stall

    assert percent_of_stall(0.2004) == "20.1%" and percent_of_stall(0.2049) == "20.5%"
    assert percent_of_stall(0.1996) == "19.9%" and percent_of_stall(0.9996) == "99.9%"
    assert percent_of_stall(0.31) == "31%" and percent_of_stall(1.0004) == "100.1%"
