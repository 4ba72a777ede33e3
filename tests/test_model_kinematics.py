"""Kinematics of the model against a loop-by-loop reference written from the paper's equations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_ctl.gait import GaitGenerator, GaitParams
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.kinematics import (
    LEFT,
    RIGHT,
    body_shape,
    leg_clearance,
    module_chain,
    sample_shape,
)
from robot_ctl.model.quasistatic import contact_events, cycle_nodes

TWO_PI = 2.0 * math.pi


def reference_joints(tau_b: float, n: int, body: float, leg: float, xi: float, duty: float):
    """The paper's Eq. 1–3 (Methods) evaluated one module at a time, with τ_c = τ_b − lag."""
    lag = (xi / n + 0.5) * math.pi
    tau_c = tau_b - lag

    def theta_l(tc: float, i: int) -> float:
        u = (tc - TWO_PI * xi * (i - 1) / n) % TWO_PI
        if u < TWO_PI * duty:
            return leg * math.cos(u / (2 * duty))
        return -leg * math.cos((u - TWO_PI * duty) / (2 * (1 - duty)))

    def contact_l(tc: float, i: int) -> bool:
        return (tc - TWO_PI * xi * (i - 1) / n) % TWO_PI < TWO_PI * duty

    alphas = [body * math.cos(tau_b - TWO_PI * xi * (i - 1) / n) for i in range(2, n + 1)]
    th_l = [theta_l(tau_c, i) for i in range(1, n + 1)]
    th_r = [theta_l(tau_c + math.pi, i) for i in range(1, n + 1)]
    c_l = [contact_l(tau_c, i) for i in range(1, n + 1)]
    c_r = [contact_l(tau_c + math.pi, i) for i in range(1, n + 1)]
    return alphas, th_l, th_r, c_l, c_r


def reference_feet(alphas, th_l, th_r, pitch: float, leg: float) -> np.ndarray:
    """World feet with module 1 at the origin heading +x, chained joint by joint (DESIGN.md)."""
    n = len(th_l)
    heading = [0.0]
    for a in alphas:
        heading.append(heading[-1] + a)
    centers = [np.zeros(2)]
    for i in range(1, n):
        back = centers[-1] - 0.5 * pitch * np.array(
            [math.cos(heading[i - 1]), math.sin(heading[i - 1])]
        )
        centers.append(back - 0.5 * pitch * np.array([math.cos(heading[i]), math.sin(heading[i])]))
    feet = np.zeros((n, 2, 2))
    for i in range(n):
        c, s = math.cos(heading[i]), math.sin(heading[i])
        for side, (theta, lateral) in enumerate(((th_l[i], 1.0), (th_r[i], -1.0))):
            local = leg * np.array([math.sin(theta), lateral * math.cos(theta)])
            feet[i, side] = centers[i] + np.array(
                [c * local[0] - s * local[1], s * local[0] + c * local[1]]
            )
    return feet


def to_module1_frame(shape, k: int) -> np.ndarray:
    """Feet of sample k moved from the body frame back to module 1's frame."""
    feet = shape.feet[k]
    h0 = shape.headings[k, 0]
    c, s = math.cos(-h0), math.sin(-h0)
    rel = feet - shape.centers[k, 0]
    return np.stack((c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]), -1)


def test_straight_body_lays_modules_tailward_and_left_feet_on_plus_y():
    geo = RobotGeometry(3, 0.1, 0.12)
    centers, headings = module_chain(np.zeros(2), 0.1)
    assert np.allclose(centers, [[0, 0], [-0.1, 0], [-0.2, 0]])
    assert np.allclose(headings, 0)
    shape = body_shape(np.zeros(2), np.zeros(3), np.zeros(3), geo)
    assert np.allclose(shape.centers.mean(axis=0), 0)  # body frame origin is the CoG
    assert np.allclose(shape.feet[:, LEFT, 1], 0.12) and np.allclose(shape.feet[:, RIGHT, 1], -0.12)


def test_positive_body_angle_turns_the_rear_module_counter_clockwise():
    centers, headings = module_chain(np.array([0.3]), 0.1)
    assert headings[1] == pytest.approx(0.3)
    # module 2 hangs behind the joint at (−0.05, 0) along its own axis: its centre swings to −y.
    assert centers[1, 0] == pytest.approx(-0.05 - 0.05 * math.cos(0.3))
    assert centers[1, 1] == pytest.approx(-0.05 * math.sin(0.3))


def test_positive_excursion_puts_both_feet_forward():
    geo = RobotGeometry(2, 0.1, 0.12)
    shape = body_shape(np.zeros(1), np.full(2, 0.4), np.full(2, 0.4), geo)
    assert (shape.feet[..., 0] > shape.centers[:, None, 0]).all()


@pytest.mark.parametrize(
    ("n", "body", "leg", "duty"),
    [(4, 60, 0, 0.5), (6, 45, 15, 0.5), (5, 30, 25, 0.6), (8, 0, 30, 0.5)],
)
def test_feet_and_contacts_match_the_paper_reference(n, body, leg, duty):
    """The paper's joints and contacts, with the right foot at −θ_l: one servo turns the rigid
    leg pair (for D = 0.5 that is the paper's θ_r; audit18_model 1: at D = 0.6 the model moved
    the paper's independent right leg, which the robot and the simulated world cannot)."""
    geo = RobotGeometry(n, 0.1, 0.12)
    params = GaitParams("g", math.radians(body), math.radians(leg), duty=duty)
    tau = np.linspace(0, TWO_PI, 37) + 0.0123  # off the contact switches
    samples = sample_shape(GaitGenerator(params, n), tau, geo)
    for k, t in enumerate(tau):
        alphas, th_l, th_r, c_l, c_r = reference_joints(
            t, n, math.radians(body), math.radians(leg), 1.0, duty
        )
        if duty == 0.5:
            assert np.allclose(th_r, -np.asarray(th_l), atol=1e-12)
        ref = reference_feet(alphas, th_l, [-th for th in th_l], 0.1, 0.12)
        assert np.allclose(to_module1_frame(samples.shape, k), ref, atol=1e-12)
        assert (samples.stance[k, :, LEFT] == np.array(c_l)).all()
        assert (samples.stance[k, :, RIGHT] == np.array(c_r)).all()


def test_shape_velocity_is_the_phase_derivative_of_the_shape():
    n = 5
    geo = RobotGeometry(n)
    gen = GaitGenerator(GaitParams("g", math.radians(50), math.radians(20)), n)
    tau = np.array([0.3, 1.7, 4.0])
    samples = sample_shape(gen, tau, geo)
    h = 1e-3
    plus = sample_shape(gen, tau + h, geo).shape.feet
    minus = sample_shape(gen, tau - h, geo).shape.feet
    assert np.allclose(samples.feet_vel, (plus - minus) / (2 * h), atol=1e-6)


@pytest.mark.parametrize("n", [3, 4, 6, 7])
def test_cycle_nodes_cut_at_every_contact_switch(n):
    gen = GaitGenerator(GaitParams("g", 1.0, 0.3, duty=0.55, phase_lag=0.77), n)
    nodes = cycle_nodes(gen, 16)
    events = contact_events(gen)
    assert events.size == (2 * n if n % 2 == 0 else 4 * n)  # even n: modules i, i + n/2 share
    assert np.isin(np.round(events, 9), np.round(nodes, 9)).all()
    lo, hi = nodes[:-1], nodes[1:]
    inside = np.concatenate([lo + f * (hi - lo) for f in (0.01, 0.5, 0.99)])
    s = gen.sample(inside)
    m = lo.size
    for contact in (s.contact_l, s.contact_r):
        assert (contact[:m] == contact[m : 2 * m]).all() and (contact[:m] == contact[2 * m :]).all()


def test_leg_clearance_is_the_pitch_for_a_straight_body_and_zero_when_legs_cross():
    geo = RobotGeometry(3, 0.1, 0.12)
    straight = body_shape(np.zeros(2), np.zeros(3), np.zeros(3), geo)
    assert leg_clearance(straight) == pytest.approx(0.1)
    # the front leg swept back and the next one forward by 60°: their segments cross.
    crossed = body_shape(np.zeros(2), np.array([-1.0, 1.0, 0.0]), np.array([-1.0, 1.0, 0.0]), geo)
    assert leg_clearance(crossed) == 0.0


def test_body_self_crossing_finds_modules_whose_centre_lines_meet():
    from robot_ctl.model.kinematics import body_self_crossing

    square = np.array([[0.0, 0.0, 0.0], [np.pi / 2] * 3])  # straight, then bent into a square
    assert body_self_crossing(square, 0.1) == (1, 1, 4)  # module 4's tail end meets module 1
    assert body_self_crossing(square[:1], 0.1) is None
    assert body_self_crossing(np.zeros((1, 1)), 0.1) is None  # two modules: nothing two apart
