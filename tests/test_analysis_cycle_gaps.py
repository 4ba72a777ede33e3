"""A mocap gap inside a cycle leaves its step length as the trial's (review25E).

`robot_ctl.analysis.cycles.segment_cycles` projected the cycle's CoG displacement on the circular
mean of the headings of the frames the cycle *has*. The mean module heading of body60 swings
±9° within a cycle (n = 6; ±11° at n = 8), so a cycle whose frames cover only part of it (a gap
under the 50 % coverage limit, e.g. markers lost for 0.9 s) gets a heading biased toward the
covered part, and its step shrinks by 1 − cos(bias), although the CoG at both cycle ends is
known exactly (now: the displacement's length, signed). Synthetic trial whose body follows the
quasi-static model (truth known): body60, cycle 2 with frames missing over 2.05–2.95 s: truth
45.434 cm, analyze was 45.263 cm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_ctl.analysis import analyze_trial
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


def test_gap_inside_a_cycle_does_not_change_its_step_length(tmp_path: Path) -> None:
    path = tmp_path / "gap.mcap"
    truth = write_synthetic_trial(
        path, SyntheticSpec(gait="body60", cycles=3.0, gaps=((2.05, 2.95),))
    )
    a = analyze_trial(path)
    cycles = a.cycles
    assert cycles.valid[1], cycles.reason  # 55 % coverage: a valid cycle, its ends known
    # the CoG ends are exact: the displacement is the true step
    assert float(np.hypot(*cycles.displacement[1])) == pytest.approx(
        float(truth.cycle_steps_m[1]), rel=1e-4
    )
    assert float(cycles.step_length_m[1]) == pytest.approx(float(truth.cycle_steps_m[1]), rel=1e-4)


# review25H: the first rule (coverage under 90 %) counted the lateral drift of cycles that only
# lost frames a few at a time. Prescribed motion: 10 cm/cycle along the body, 5 cm sideways.
SPEC = {"gait": "body60", "motion": "prescribed", "step_length_m": 0.10,
        "sideways_m_per_cycle": 0.05, "cycles": 3.0}  # fmt: skip


def test_short_frame_drops_in_one_cycle_do_not_add_its_sideways_drift_to_its_step(
    tmp_path: Path,
) -> None:
    # cycle 2 (2..4 s at 0.5 Hz): 20 drops of 30 ms, each far under the 50 ms --max-gap-ms
    drops = tuple((2.0 + 0.1 * i + 0.01, 2.0 + 0.1 * i + 0.04) for i in range(20))
    truth = write_synthetic_trial(tmp_path / "drops.mcap", SyntheticSpec(**SPEC, gaps=drops))
    cycles = analyze_trial(tmp_path / "drops.mcap").cycles
    assert cycles.valid.all(), cycles.reason
    assert cycles.coverage[1] < 0.9 <= cycles.coverage[0]
    steps_cm = 100 * cycles.step_length_m
    assert steps_cm == pytest.approx(100 * truth.cycle_steps_m, abs=0.05), (
        f"steps {np.round(steps_cm, 3)} cm against {np.round(100 * truth.cycle_steps_m, 3)}; "
        f"lateral {np.round(100 * cycles.lateral_m, 3)} cm; coverage {np.round(cycles.coverage, 3)}"
    )


def test_a_trial_losing_one_frame_in_seven_gives_the_same_step_as_without(tmp_path: Path) -> None:
    """One frame in seven lost all through the trial (gaps of one frame, 2.8 ms): every cycle's
    coverage is 0.86, and the trial's step length grows by its drift."""
    fps = 360.0
    lost = tuple(
        ((k + 0.5) / fps, (k + 1.5) / fps) for k in range(-200, int(7.0 * fps), 7)
    )  # one frame out of every seven, from before the gait to past its end
    full = analyze_trial(write_synthetic_trial(tmp_path / "full.mcap", SyntheticSpec(**SPEC)).path)
    thin = analyze_trial(
        write_synthetic_trial(tmp_path / "thin.mcap", SyntheticSpec(**SPEC, gaps=lost)).path
    )
    assert (thin.cycles.coverage < 0.9).all() and (full.cycles.coverage >= 0.9).all()
    assert 100 * thin.step_length_m == pytest.approx(100 * full.step_length_m, abs=0.05), (
        f"{100 * thin.step_length_m:.3f} cm/cycle with 1/7 of the frames lost, "
        f"{100 * full.step_length_m:.3f} with all"
    )
