"""The gait generator against the paper's equations (Methods, "Gait prescription").

The reference functions below are written straight from the paper and DESIGN.md, scalar and with
`math`, independently of the vectorised generator.
"""

from __future__ import annotations

import math
from dataclasses import fields
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_ctl.gait import GaitGenerator, GaitParams

TWO_PI = 2.0 * math.pi
BOUNDARY_EPS = 1e-9  # contacts are not compared this close to a stance/swing transition


# ---------------------------------------------------------------- reference (paper, scalar) ---


def ref_contact_first_leg(tau_c: float, duty: float) -> int:
    """c_l(τ_c, 1) = 1 if mod(τ_c, 2π) < 2πD else 0."""
    return 1 if tau_c % TWO_PI < TWO_PI * duty else 0


def ref_excursion_first_leg(tau_c: float, amp: float, duty: float) -> float:
    """θ_l(τ_c, 1), the piecewise cosine applied to the wrapped phase."""
    u = tau_c % TWO_PI
    if u < TWO_PI * duty:
        return amp * math.cos(u / (2.0 * duty))
    return -amp * math.cos((u - TWO_PI * duty) / (2.0 * (1.0 - duty)))


def ref_lag(params: GaitParams, n: int) -> float:
    """The lag: explicit, else (ξ/n + 1/2)π retrograde, −(ξ/n + 1/2)π direct."""
    if params.phase_lag is not None:
        return params.phase_lag
    sign = 1.0 if params.direction == "retrograde" else -1.0
    return sign * (params.xi / n + 0.5) * math.pi


def ref_offset(params: GaitParams, n: int, i: int) -> float:
    """Spatial phase of module i (1-based): 2πξ(i−1)/n, negated for direct waves."""
    sign = 1.0 if params.direction == "retrograde" else -1.0
    return sign * TWO_PI * params.xi * (i - 1) / n


def ref_targets(params: GaitParams, n: int, tau_b: float) -> dict[str, list[float]]:
    """All joint targets and contacts at τ_b, module by module, straight from the equations."""
    tau_c = tau_b - ref_lag(params, n)
    d, leg = params.duty, params.leg_amp
    out: dict[str, list[float]] = {k: [] for k in ("body", "leg_l", "leg_r", "c_l", "c_r")}
    for i in range(2, n + 1):
        out["body"].append(params.body_amp * math.cos(tau_b - ref_offset(params, n, i)))
    for i in range(1, n + 1):
        left = tau_c - ref_offset(params, n, i)  # c_l(τ_c, i) = c_l(τ_c − φ_i, 1)
        right = left + math.pi  # c_r(τ_c, i) = c_l(τ_c + π, i)
        out["leg_l"].append(ref_excursion_first_leg(left, leg, d))
        out["leg_r"].append(ref_excursion_first_leg(right, leg, d))
        out["c_l"].append(ref_contact_first_leg(left, d))
        out["c_r"].append(ref_contact_first_leg(right, d))
    return out


def near_transition(phase: float, duty: float) -> bool:
    """True if mod(phase, 2π) is within BOUNDARY_EPS of 0 or 2πD (where rounding may flip c)."""
    u = phase % TWO_PI
    return min(u, TWO_PI - u, abs(u - TWO_PI * duty)) < BOUNDARY_EPS


def ref_contact_comparable(params: GaitParams, n: int, tau_b: float) -> np.ndarray:
    """Mask (2n,) of left+right legs whose contact is not within rounding of a transition."""
    tau_c = tau_b - ref_lag(params, n)
    left = [tau_c - ref_offset(params, n, i) for i in range(1, n + 1)]
    phases = left + [p + math.pi for p in left]
    return np.array([not near_transition(p, params.duty) for p in phases])


def assert_matches_reference(gen: GaitGenerator, tau_b: float, targets) -> None:
    """The generator's targets at τ_b equal the reference within 1e-9 rad; contacts exactly."""
    ref = ref_targets(gen.params, gen.n_modules, tau_b)
    np.testing.assert_allclose(targets.body, ref["body"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(targets.leg_l, ref["leg_l"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(targets.leg_r, ref["leg_r"], rtol=0, atol=1e-9)
    mask = ref_contact_comparable(gen.params, gen.n_modules, tau_b)
    got = np.concatenate((targets.contact_l, targets.contact_r)).astype(int)
    want = np.array(ref["c_l"] + ref["c_r"])
    np.testing.assert_array_equal(got[mask], want[mask])


# ---------------------------------------------------------------------------- strategies ---

gait_params = st.builds(
    GaitParams,
    name=st.just("test"),
    body_amp=st.floats(0.0, math.pi / 2),
    leg_amp=st.floats(0.0, math.pi / 2),
    xi=st.floats(0.1, 3.0),
    duty=st.floats(0.05, 0.95),
    direction=st.sampled_from(["retrograde", "direct"]),
    phase_lag=st.none() | st.floats(-TWO_PI, TWO_PI),
)
modules = st.integers(2, 12)
phases = st.floats(-1.0e3, 1.0e3)

# Fixed parameter sets, D ≠ 0.5 and ξ ≠ 1 included.
FIXED_SETS = [
    GaitParams("body60", math.radians(60), 0.0),
    GaitParams("leg30", 0.0, math.radians(30)),
    GaitParams("hyb", math.radians(45), math.radians(15), xi=1.3),
    GaitParams("d03", math.radians(30), math.radians(25), duty=0.3),
    GaitParams("d07x2", math.radians(20), math.radians(40), xi=2.0, duty=0.7),
    GaitParams("slow", math.radians(10), math.radians(35), xi=0.5, duty=0.85),
    GaitParams("direct", math.radians(40), math.radians(20), xi=1.3, duty=0.6, direction="direct"),
    GaitParams("lag", math.radians(40), math.radians(20), phase_lag=0.3),
]


# --------------------------------------------------------------------------------- tests ---


@settings(max_examples=400, deadline=None)
@given(params=gait_params, n=modules, tau_b=phases)
def test_at_matches_paper_equations(params: GaitParams, n: int, tau_b: float) -> None:
    gen = GaitGenerator(params, n)
    assert_matches_reference(gen, tau_b, gen.at(tau_b))


@pytest.mark.parametrize("params", FIXED_SETS, ids=lambda p: p.name)
@pytest.mark.parametrize("n", [3, 6, 8])
def test_sample_matches_paper_equations_over_cycles(params: GaitParams, n: int) -> None:
    gen = GaitGenerator(params, n)
    taus = np.linspace(-TWO_PI, 2 * TWO_PI, 181)
    samples = gen.sample(taus)
    assert samples.body.shape == (181, n - 1)
    for field in ("leg_l", "leg_r", "contact_l", "contact_r"):
        assert getattr(samples, field).shape == (181, n)
    for k, tau in enumerate(taus):
        row = SimpleNamespace(**{f.name: getattr(samples, f.name)[k] for f in fields(samples)})
        assert_matches_reference(gen, float(tau), row)


@settings(max_examples=100, deadline=None)
@given(params=gait_params, n=modules, taus=st.lists(phases, min_size=1, max_size=20))
def test_sample_equals_at(params: GaitParams, n: int, taus: list[float]) -> None:
    gen = GaitGenerator(params, n)
    samples = gen.sample(np.array(taus))
    np.testing.assert_array_equal(samples.phase, taus)
    for k, tau in enumerate(taus):
        one = gen.at(tau)
        for field in ("body", "leg_l", "leg_r", "contact_l", "contact_r"):
            np.testing.assert_allclose(getattr(samples, field)[k], getattr(one, field), atol=1e-12)


def test_at_returns_shapes_types_and_unwrapped_phase() -> None:
    gen = GaitGenerator(FIXED_SETS[2], 8)
    t = gen.at(123.4)
    assert t.phase == 123.4
    assert t.body.shape == (7,) and t.leg_l.shape == t.leg_r.shape == (8,)
    assert t.contact_l.dtype == bool and t.contact_r.dtype == bool
    assert t.body.dtype == np.float64


def test_at_results_are_not_overwritten_by_the_next_tick() -> None:
    gen = GaitGenerator(FIXED_SETS[3], 6)
    first = gen.at(0.4)
    kept = {f: getattr(first, f).copy() for f in ("body", "leg_l", "leg_r", "contact_l")}
    gen.at(2.9)
    for field, value in kept.items():
        np.testing.assert_array_equal(getattr(first, field), value)


@pytest.mark.parametrize("xi", [0.5, 1.0, 1.3, 2.0])
@pytest.mark.parametrize("n", [2, 3, 6, 8])
def test_contralateral_legs_alternate_at_half_duty(xi: float, n: int) -> None:
    gen = GaitGenerator(GaitParams("g", 0.5, 0.4, xi=xi, duty=0.5), n)
    taus = np.linspace(0, TWO_PI, 2001) + 0.000123  # off the exact transition phases
    s = gen.sample(taus)
    np.testing.assert_array_equal(s.contact_l ^ s.contact_r, True)


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7, 8])
def test_exactly_one_foot_of_a_pair_stands_at_the_phases_the_robot_and_model_use(n: int) -> None:
    """On the grids `run` (200 Hz at 0.5 Hz: 400 slots per cycle) and the model (256 phases)
    sample, D = 0.5 never has both feet of a pair in stance or both in swing. Wrapped on their
    own, the right phases rounded apart from the left ones: at n = 8 a few samples a cycle had
    both (audit18_model 5), and the lift was commanded 0 in the middle of its flip."""
    gen = GaitGenerator(GaitParams("body60", math.radians(60), 0.0), n)
    for slots in (256, 400, 1000):
        taus = TWO_PI * np.arange(3 * slots) / slots  # three cycles, as a run's ticks
        s = gen.sample(taus)
        np.testing.assert_array_equal(s.contact_l ^ s.contact_r, True, err_msg=f"K={slots}")
        for k in range(0, 3 * slots, 7):
            tick = gen.at(float(taus[k]))
            np.testing.assert_array_equal(tick.contact_l ^ tick.contact_r, True)


@pytest.mark.parametrize("duty", [0.2, 0.5, 0.65, 0.9])
def test_right_leg_is_the_left_half_a_cycle_later(duty: float) -> None:
    gen = GaitGenerator(GaitParams("g", 0.5, 0.4, xi=1.3, duty=duty), 6)
    taus = np.linspace(0, TWO_PI, 501) + 0.000123
    now, later = gen.sample(taus), gen.sample(taus + math.pi)
    np.testing.assert_allclose(now.leg_r, later.leg_l, atol=1e-12)
    np.testing.assert_array_equal(now.contact_r, later.contact_l)


def test_right_excursion_is_left_negated_at_half_duty() -> None:
    """D = 0.5: one rigid leg pair on one retraction servo can follow the paper's θ_r."""
    gen = GaitGenerator(GaitParams("g", 0.7, 0.5, xi=1.3), 6)
    s = gen.sample(np.linspace(0, TWO_PI, 301))
    np.testing.assert_allclose(s.leg_r, -s.leg_l, atol=1e-12)


@pytest.mark.parametrize("params", FIXED_SETS, ids=lambda p: p.name)
@pytest.mark.parametrize("n", [3, 6, 8])
def test_neighbouring_modules_lag_by_two_pi_xi_over_n(params: GaitParams, n: int) -> None:
    gen = GaitGenerator(params, n)
    lag = TWO_PI * params.xi / n * (1 if params.direction == "retrograde" else -1)
    taus = np.linspace(0, TWO_PI, 389) + 0.000321
    now, earlier = gen.sample(taus), gen.sample(taus - lag)
    np.testing.assert_allclose(now.leg_l[:, 1:], earlier.leg_l[:, :-1], atol=1e-9)
    np.testing.assert_allclose(now.leg_r[:, 1:], earlier.leg_r[:, :-1], atol=1e-9)
    np.testing.assert_allclose(now.body[:, 1:], earlier.body[:, :-1], atol=1e-9)
    np.testing.assert_array_equal(now.contact_l[:, 1:], earlier.contact_l[:, :-1])
    np.testing.assert_array_equal(now.contact_r[:, 1:], earlier.contact_r[:, :-1])


def test_retrograde_waves_travel_head_to_tail_and_direct_tail_to_head() -> None:
    """The peak of the body wave reaches joint 3 after joint 2 (retrograde), before it (direct)."""
    n, xi = 6, 1.0
    for direction, later in (("retrograde", True), ("direct", False)):
        gen = GaitGenerator(GaitParams("g", 1.0, 0.0, xi=xi, direction=direction), n)
        taus = np.linspace(0, TWO_PI, 3600, endpoint=False)
        body = gen.sample(taus).body
        peak_2, peak_3 = taus[np.argmax(body[:, 0])], taus[np.argmax(body[:, 1])]
        delay = (peak_3 - peak_2) % TWO_PI
        expected = TWO_PI * xi / n if later else TWO_PI - TWO_PI * xi / n
        assert delay == pytest.approx(expected, abs=0.01)


@pytest.mark.parametrize("n", [2, 3, 4, 6, 8])
@pytest.mark.parametrize("xi", [0.5, 1.0, 1.3])
def test_default_lag_is_the_papers_optimum(n: int, xi: float) -> None:
    retro = GaitParams("r", 0.5, 0.3, xi=xi)
    direct = GaitParams("d", 0.5, 0.3, xi=xi, direction="direct")
    assert retro.contact_lag(n) == pytest.approx((xi / n + 0.5) * math.pi, abs=1e-15)
    assert direct.contact_lag(n) == pytest.approx(-(xi / n + 0.5) * math.pi, abs=1e-15)
    assert GaitGenerator(retro, n).lag == retro.contact_lag(n)
    assert GaitParams("x", 0.5, 0.3, xi=xi, phase_lag=0.25).contact_lag(n) == 0.25


@pytest.mark.parametrize("n", [3, 6, 8])
def test_head_left_foot_touches_down_when_contact_phase_is_zero(n: int) -> None:
    """τ_c = τ_b − lag: module 1's left foot lands at τ_b = lag, fully anterior (θ = Θ_leg)."""
    params = GaitParams("g", 0.6, 0.4, xi=1.0, duty=0.6)
    gen = GaitGenerator(params, n)
    lag = (1.0 / n + 0.5) * math.pi
    just_before, just_after = gen.at(lag - 1e-6), gen.at(lag + 1e-6)
    assert not just_before.contact_l[0] and just_after.contact_l[0]
    assert just_after.leg_l[0] == pytest.approx(0.4, abs=1e-6)
    assert gen.at(lag + TWO_PI * 0.6 - 1e-6).leg_l[0] == pytest.approx(-0.4, abs=1e-6)


@pytest.mark.parametrize("duty", [0.1, 0.3, 0.5, 0.7, 0.95])
def test_leg_excursion_is_continuous_at_both_transitions(duty: float) -> None:
    amp, n, eps = 0.5, 4, 1e-7
    gen = GaitGenerator(GaitParams("g", 0.0, amp, xi=1.0, duty=duty), n)
    lag = gen.lag
    for k in range(-2, 3):  # several cycles: wrapping must not break it
        touchdown = lag + k * TWO_PI
        liftoff = touchdown + TWO_PI * duty
        for edge, value in ((touchdown, amp), (liftoff, -amp)):
            before, after = gen.at(edge - eps).leg_l[0], gen.at(edge + eps).leg_l[0]
            assert before == pytest.approx(value, abs=1e-6)
            assert after == pytest.approx(value, abs=1e-6)


def test_stance_moves_the_foot_anterior_to_posterior_and_swing_back() -> None:
    gen = GaitGenerator(GaitParams("g", 0.0, 0.5, duty=0.7), 4)
    taus = gen.lag + np.linspace(0.001, TWO_PI - 0.001, 999)
    s = gen.sample(taus)
    stance, theta = s.contact_l[:, 0], s.leg_l[:, 0]
    steps = np.diff(theta)
    assert np.all(steps[stance[1:] & stance[:-1]] < 0)
    assert np.all(steps[~stance[1:] & ~stance[:-1]] > 0)
    assert stance.mean() == pytest.approx(0.7, abs=0.01)


def test_duty_factor_sets_the_stance_fraction() -> None:
    for duty in (0.25, 0.5, 0.8):
        gen = GaitGenerator(GaitParams("g", 0.0, 0.3, xi=1.3, duty=duty), 5)
        s = gen.sample(np.linspace(0, TWO_PI, 10000, endpoint=False))
        np.testing.assert_allclose(s.contact_l.mean(axis=0), duty, atol=2e-4)
        np.testing.assert_allclose(s.contact_r.mean(axis=0), duty, atol=2e-4)


def test_zero_amplitudes_give_zero_angles_but_keep_stepping() -> None:
    s = GaitGenerator(GaitParams("still", 0.0, 0.0), 4).sample(np.linspace(0, TWO_PI, 50))
    assert not s.body.any() and not s.leg_l.any() and not s.leg_r.any()
    assert s.contact_l.any() and s.contact_r.any()


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"duty": 0.0}, "duty"),
        ({"duty": 1.0}, "duty"),
        ({"duty": float("nan")}, "finite"),
        ({"xi": 0.0}, "xi"),
        ({"xi": -1.0}, "xi"),
        ({"body_amp": -0.1}, "amplitudes"),
        ({"leg_amp": float("inf")}, "finite"),
        ({"direction": "sideways"}, "direction"),
        ({"phase_lag": float("nan")}, "finite"),
        ({"body_amp": True}, "number"),
        ({"name": ""}, "name"),
    ],
)
def test_bad_params_are_refused_with_a_clear_message(kwargs: dict, words: str) -> None:
    base = {"name": "g", "body_amp": 0.5, "leg_amp": 0.3}
    with pytest.raises(ValueError, match=words):
        GaitParams(**{**base, **kwargs})


def test_bad_generator_inputs_are_refused() -> None:
    params = GaitParams("g", 0.5, 0.3)
    with pytest.raises(ValueError, match="n_modules"):
        GaitGenerator(params, 1)
    with pytest.raises(ValueError, match="n_modules"):
        GaitGenerator(params, 3.0)  # type: ignore[arg-type]
    gen = GaitGenerator(params, 4)
    with pytest.raises(ValueError, match="finite"):
        gen.at(float("nan"))
    with pytest.raises(ValueError, match="finite"):
        gen.sample(np.array([0.0, float("inf")]))
    with pytest.raises(ValueError, match="1-D"):
        gen.sample(np.zeros((2, 2)))
